"""`ehss-rt identify --config RIG.toml [--duration S] [--excitation K=V,...] [--out FILE]
[--recording FILE] [--from-recording FILE] [--json] [--plot FILE]`: commission a rig by
identification. Runs the `sysid` experiment through the service's loop on the config's
rig (see ehss_rt.ident), records it, fits eq. (1)-(5) and writes the config with the
identified ``[nominal]`` (and ``[plant]``) to --out.

Exit status: 0 identified; 3 the experiment was refused before start (the limit is
named) or could not run; 4 a fault stopped it (the recording is kept); 5 the fit did not
converge or the model is not identifiable from the data (nothing written).
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from ehss_rt.config import ConfigError, load_config


def _say(msg: str) -> None:
    print(f"ehss-rt identify: {msg}", file=sys.stderr, flush=True)


def _design(args: argparse.Namespace, base: Any) -> Any:
    from ehss_rt.controllers.excitation import SysidGains

    over: dict[str, Any] = {}
    for item in filter(None, (s.strip() for s in args.excitation.split(","))):
        key, sep, val = item.partition("=")
        if not sep:
            raise ConfigError(f"--excitation: expected KEY=VALUE, got {item!r}")
        over[key.strip()] = val.strip()
    if args.duration is not None:
        over["duration_s"] = args.duration
    try:
        return SysidGains.model_validate({**base.model_dump(), **over})
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(x) for x in err["loc"]) or "design"
        raise ConfigError(f"--excitation {key}: {err['msg']}") from None


IDENTIFIED_NAME = "identified.toml"  # what `--out DIR` writes in DIR


def out_file(out: str | None) -> str | None:
    """--out as a file: a directory (existing, or named with a trailing slash) gets
    IDENTIFIED_NAME inside it; any other path is the file itself."""
    if out is None:
        return None
    p = Path(out)
    if p.is_dir() or out.endswith(("/", "\\")):
        return str(p / IDENTIFIED_NAME)
    if p.suffix.lower() != ".toml":
        raise ConfigError(f"--out {out}: expected a .toml file or a directory")
    return out


def _user_data(path: str | None) -> dict[str, Any]:
    return {} if path is None else tomllib.loads(Path(path).read_text())


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    return x


def run(args: argparse.Namespace) -> int:
    from ehss_rt.ident.design_check import ExcitationRefused
    from ehss_rt.ident.experiment import ExperimentError, Recording, run_experiment

    cfg = load_config(args.config)
    out: dict[str, Any] = {"config": args.config, "backend": cfg.rig.backend}
    args.out = out_file(args.out)
    rec_path = args.recording or (str(Path(args.out).with_suffix(".csv")) if args.out else None)
    if args.from_recording:
        rec = Recording.load(args.from_recording)
        out["recording"] = args.from_recording
    else:
        design = _design(args, cfg.controller.sysid)
        out["design"] = design.model_dump()
        try:
            rec = run_experiment(cfg, design, log=None if args.json else _say)
        except ExcitationRefused as exc:
            return _fail(args, out, 3, "refused", f"refused before start: {exc}")
        except ExperimentError as exc:
            return _fail(args, out, 3, "experiment", str(exc))
        if rec_path:
            out["recording"] = str(rec.save(rec_path))
    out.update(samples=rec.n, period_s=rec.dt, prediction=rec.prediction, fault=rec.fault,
               lost=rec.lost, rig_stats=rec.rig_stats)  # fmt: skip
    if rec.fault is not None:
        kept = f"; recording kept in {out['recording']}" if "recording" in out else ""
        return _fail(args, out, 4, "fault", f"a fault stopped the experiment: {rec.fault}{kept}")
    try:
        from ehss_rt.ident.fit import FitError, fit
        from ehss_rt.ident.output import nominal_section, write_identified
    except ModuleNotFoundError as exc:  # scipy / tomli-w: the commission extra
        hint = f"{exc.name} is needed for the fit: pip install 'ehss-rt[commission]'"
        return _fail(args, out, 5, "missing", hint)
    try:
        res = fit(rec, cfg.nominal)
    except FitError as exc:
        return _fail(args, out, 5, "fit", f"{exc}; nothing written")
    out["params"] = {
        k: {"value": v, "half_width": res.half_width[k], "identifiable": res.identifiable[k],
            "start": res.start[k]}
        for k, v in res.params.items()
    }
    out["fixed"] = res.fixed
    out.update(derived=res.derived, Ps=res.Ps, fit=res.fit, validation=res.validation,
               delay_periods=res.delay_periods,
               correlation_max=res.correlation_max, nfev=res.nfev,
               nominal=nominal_section(res, cfg.nominal))  # fmt: skip
    if args.out:
        command = "ehss-rt " + shlex.join(sys.argv[1:]) if sys.argv else "ehss-rt identify"
        out["out"] = str(write_identified(args.out, res, cfg.nominal, _user_data(args.config),
                                          command))  # fmt: skip
    if args.plot:
        out["plot"] = str(_plot(Path(args.plot), rec, res))
    if args.json:
        print(json.dumps(_clean(out)))
    else:
        _print(out)
    return 0


def _fail(args: argparse.Namespace, out: dict[str, Any], code: int, kind: str, msg: str) -> int:
    out["error"] = {"kind": kind, "message": msg}
    if args.json:
        print(json.dumps(_clean(out)))
    _say(msg)
    return code


def _print(out: dict[str, Any]) -> None:
    print(f"identified from {out['samples']} samples at {1.0 / out['period_s']:g} Hz "
          f"({out['backend']} rig), 95 % intervals:")  # fmt: skip
    for k, p in out["params"].items():
        v, h = p["value"], p["half_width"]
        if k in out["fixed"]:
            f = out["fixed"][k]
            print(f"  {k:4s} {v:12.5g} fixed: not resolved ({f['reason']}), "
                  f"95 % bound {f['bound']:.3g}")  # fmt: skip
            continue
        flag = "" if p["identifiable"] else "  weakly identifiable"
        print(f"  {k:4s} {v:12.5g} +- {h:10.3g} ({h / abs(v) if v else math.inf:6.1%}){flag}")
    for k, d in out["derived"].items():
        print(f"  {k:6s} {d['value']:10.5g} +- {d['half_width']:10.3g} (derived)")
    q, f = out["validation"], out["fit"]
    print(f"  fit (1 - NRMSE): x {f['x']:.4f} p1 {f['p1']:.4f} p2 {f['p2']:.4f}; held out: "
          f"x {q['x']:.4f} p1 {q['p1']:.4f} p2 {q['p2']:.4f}")  # fmt: skip
    if "out" in out:
        print(f"written: {out['out']}")
    if "recording" in out:
        print(f"recording: {out['recording']}")


def _plot(path: Path, rec: Any, res: Any) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k0 = res.validation_from
    t = rec.t[k0:] - rec.t[0]
    fig, ax = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    ax[0].plot(t, rec.x[k0:] * 1e3, label="measured")
    ax[0].plot(t, res.validation_sim["x"] * 1e3, "--", label="identified model")
    ax[0].set_ylabel("x [mm]")
    ax[0].legend(loc="upper right")
    ax[1].plot(t, (rec.p1[k0:] - rec.p2[k0:]) * 1e-6)
    ax[1].plot(t, res.validation_sim["PL"] * 1e-6, "--")
    ax[1].set_ylabel("P_L [MPa]")
    ax[2].plot(t, rec.u[k0:])
    ax[2].set_ylabel("u [V]")
    ax[2].set_xlabel("t [s] (held-out part)")
    q = res.validation
    ax[0].set_title(f"held-out validation: 1 - NRMSE x {q['x']:.3f}, p1 {q['p1']:.3f}")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
