"""The identified model as configuration (TOML written with tomli-w).

`identify --out FILE` writes the rig's own config file (the keys the user wrote, so the
presets of `tune`/`simulate` are not overridden by defaults) with

- ``[nominal]`` replaced by the identified eq. (1)-(5) parameters and the Coulomb
  friction of eq. (4): what `serve`, `tune` and `robustness` give the model-based laws
  (Ksv for the given Cd, w, rho; beta_e for the given Vt; Fc in f2 of eq. (7): see
  ehss_rt.ident.fit for what is identifiable, and what is fixed when it is not);
- ``[plant]`` set to the same model plus the identified spool lag:
  the identified rig as a simulated plant, so that `tune --config FILE` and `simulate
  --config FILE` run on it. A CAN rig ignores ``[plant]``; on the simulated rig it
  replaces the simulated plant by the identified one.

The intervals, the fit and the validation go in the file's leading comment.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import tomli_w

from ehss_rt.controllers.tuned import TUNED_SUFFIX
from ehss_rt.ident.fit import FitResult
from ehss_rt.model import HydraulicParams
from ehss_rt.scenario import deep_merge


def nominal_section(res: FitResult, given: HydraulicParams) -> dict[str, float]:
    """[nominal]: the given geometry with the identified groups."""
    p = res.params
    out = given.model_dump()
    out.update(
        beta_e=res.derived["beta_e"]["value"],
        Ksv=res.derived["Ksv"]["value"],
        Ctl=p["Ctl"],
        m=p["m"],
        B=p["B"],
        K=max(0.0, p["K"]),
        Ps=res.Ps,
        Fc=max(0.0, p["Fc"]),  # eq. (4)'s Coulomb friction: f2 of eq. (7) (model.f2_nominal)
        v_s=res.geometry["v_s"],
    )
    return HydraulicParams.model_validate(out).model_dump()


def plant_section(res: FitResult, given: HydraulicParams) -> dict[str, float]:
    """[plant]: [nominal] (with its friction) plus the identified spool lag."""
    return {**nominal_section(res, given), "tau_v": res.params["tau"]}


def _fmt(v: float, h: float) -> str:
    rel = f" ({h / abs(v):.1%})" if v else ""
    return f"{v:.6g} +- {h:.3g}{rel}"


def header(res: FitResult, command: str) -> str:
    lines = [f"made by: {command}", "95 % intervals of the fitted groups (ehss_rt.ident.fit):"]
    for k, v in res.params.items():
        if k in res.fixed:
            f = res.fixed[k]
            lines.append(f"  {k:4s} = {v:.6g} fixed: not resolved ({f['reason']}); "
                         f"95 % bound {f['bound']:.3g}")  # fmt: skip
            continue
        flag = "" if res.identifiable[k] else "   (weakly identifiable)"
        lines.append(f"  {k:4s} = {_fmt(v, res.half_width[k])}{flag}")
    for k, d in res.derived.items():
        lines.append(f"  {k:6s} = {_fmt(d['value'], d['half_width'])}  (derived)")
    lines.append(f"  Ps     = {res.Ps:.6g} (mean of p1 + p2)")
    lines.append(f"  F0     = {res.params['F0']:.4g} N static load seen, not in [plant]")
    q = res.validation
    lines.append(
        f"validation (held-out, 1 - NRMSE): x {q['x']:.4f}, p1 {q['p1']:.4f}, p2 {q['p2']:.4f}"
    )
    f = res.fit
    lines.append(f"fit part (1 - NRMSE): x {f['x']:.4f}, p1 {f['p1']:.4f}, p2 {f['p2']:.4f}")
    return "".join(f"# {ln}\n" for ln in lines)


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    for k, v in d.items():
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"{k} is not finite: nothing written")
    return d


def identified_config(
    res: FitResult, given: HydraulicParams, user_data: dict[str, Any]
) -> dict[str, Any]:
    """The user's TOML data with [nominal] and [plant] from the fit (module docstring)."""
    data = deep_merge(user_data, {"plant": _finite(plant_section(res, given))})
    data["nominal"] = _finite(nominal_section(res, given))
    return data


def name_tuned_fragment(data: dict[str, Any], path: Path) -> dict[str, Any]:
    """The config to write at `path`, naming its tuned-gains fragment (`<stem>.tuned.toml`,
    which `tune --config` writes and serve reads) unless it names one already."""
    ctrl = data.setdefault("controller", {})
    ctrl.setdefault("tuned_gains", path.stem + TUNED_SUFFIX)
    return data


def write_identified(
    path: str | Path,
    res: FitResult,
    given: HydraulicParams,
    user_data: dict[str, Any],
    command: str,
) -> Path:
    """Validate the whole file as a Config, then write it (header comment + TOML)."""
    from ehss_rt.config import config_from_dict

    p = Path(path)
    data = name_tuned_fragment(identified_config(res, given, user_data), p)
    config_from_dict(data, "identified config")  # never write a file serve would refuse
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(header(res, command) + tomli_w.dumps(data))
    return p
