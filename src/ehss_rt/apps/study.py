"""The runs behind `ehss-rt simulate | compare | tune` (ehss_rt.cli.study parses their
arguments): offline studies on the simulated plant, their tables, CSV and figures.

    ehss-rt simulate --controller proposed --reference sim-multisine [--scenario uncertain]
    ehss-rt compare --suite all --json --out out/compare
    ehss-rt tune --config rig/identified.toml --jobs 2   # -> rig/identified.tuned.toml

A ``--config FILE`` (TOML: [plant], [nominal], [disturbance], [sensor], [controller.*],
[reference]) is laid key by key over the chosen scenario's preset.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shlex
import sys
import time
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

from ehss_sim.study import (
    CONTROLLERS,
    EXTRA_CONTROLLERS,
    SUITES,
    RunCase,
    RunResult,
    build_config,
    compare,
    run_case,
)

from ehss_rt.config import ConfigError
from ehss_rt.controllers.tuned import fragment_path, merge_fragment, write_fragment
from ehss_rt.scenario import SCENARIO_NAMES


def _read_overlay(path: str | None) -> tuple[dict[str, Any], str]:
    if path is None:
        return {}, ""
    p = Path(path)
    try:  # with the rig's tuned gains (controllers/tuned.py), as serve reads them
        return merge_fragment(tomllib.loads(p.read_text()), p), str(p)
    except FileNotFoundError:
        raise ConfigError(f"{p}: no such file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None


def _clean(x: Any) -> Any:
    """JSON has no inf/NaN: a diverged run's indices become null."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_clean(v) for v in x]
    return x


def _fmt(x: Any, nd: int = 4) -> str:
    return (
        "   --   "
        if x is None or (isinstance(x, float) and not math.isfinite(x))
        else (f"{x:.{nd}f}")
    )


# --- simulate ---------------------------------------------------------------------
def run_simulate(args: argparse.Namespace) -> int:
    overlay, source = _read_overlay(args.config)
    cfg = build_config(args.scenario, overlay, source)
    if args.reference is not None:
        ref: str | dict[str, Any] = args.reference
    else:
        ref = cfg.reference.model_dump(exclude_none=True)
    name = ref if isinstance(ref, str) else ref["name"]
    duration, t_start = SUITES["all"].get(name, (10.0, 0.0))
    duration = args.duration or duration
    t_start = args.t_start if args.t_start is not None else min(t_start, 0.5 * duration)
    case = RunCase(args.scenario, ref, args.controller, duration, overlay, source,
                   seed=args.seed, t_start=t_start, record_extra=True)  # fmt: skip
    t0 = time.perf_counter()
    res = run_case(case, config=cfg)
    wall = time.perf_counter() - t0
    out = {
        "scenario": args.scenario,
        "reference": name,
        "controller": args.controller,
        **{k: v for k, v in res.indices.items() if k != "n"},
        "samples": res.steps,
        "simulated_s": duration,
        "wall_s": wall,
        "realtime_factor": duration / wall if wall > 0 else None,
        "gains_source": res.gains_source,
    }
    if args.csv:
        _write_csv(Path(args.csv), res)
        out["csv"] = args.csv
    if args.plot:
        from ehss_rt.plots import Series, plot_tracking  # matplotlib only when asked

        title = f"{args.controller} on {name} ({args.scenario})"
        plot_tracking(args.plot, title, [Series(args.controller, res.t, res.xd, res.y, res.u)])
        out["plot"] = args.plot
    if args.json:
        print(json.dumps(_clean(out)))
    else:
        i = res.indices
        print(f"{args.controller} on {name}, scenario {args.scenario}, {duration:g} s"
              f" ({res.gains_source})")  # fmt: skip
        print(f"  M_e = {_fmt(i['Me_mm'])} mm   mu = {_fmt(i['mu_mm'])} mm   "
              f"sigma = {_fmt(i['sigma_mm'])} mm   max|u| = {_fmt(i['u_max_V'], 2)} V")  # fmt: skip
        if i.get("Me_norm") is not None:
            print(f"  normalised (/ step height): M_e = {i['Me_norm']:.5f}  "
                  f"mu = {i['mu_norm']:.5f}  sigma = {i['sigma_norm']:.5f}")  # fmt: skip
        print(f"  {res.steps} periods of 1 ms in {wall:.2f} s (x{duration / wall:.0f} real time)")
    return 0


def _write_csv(path: Path, res: RunResult) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "xd_m", "y_m", "x_meas_m", "e_m", "x2_hat_mps", "u_V", "F_L_N"])
        for k in range(len(res.t)):
            y, xd = res.y[k], res.xd[k]
            w.writerow([f"{res.t[k]:.3f}", f"{xd:.9g}", f"{y:.9g}", f"{res.x_meas[k]:.9g}",
                        f"{y - xd:.6g}", f"{res.x2_hat[k]:.6g}", f"{res.u[k]:.6g}",
                        f"{res.F_L[k]:.6g}"])  # fmt: skip


# --- compare ----------------------------------------------------------------------
def run_compare(args: argparse.Namespace) -> int:
    from ehss_sim.executor import make_executor

    overlay, source = _read_overlay(args.config)
    controllers = _controller_list(args.controllers)
    executor = make_executor(args.jobs) if args.jobs and args.jobs > 1 else None
    try:
        out, results = compare(args.suite, overlay, source, executor, args.duration, controllers)
    finally:
        if executor is not None:
            executor.shutdown()
    out["jobs"] = args.jobs or 1
    out["command"] = "ehss-rt " + shlex.join(sys.argv[1:]) if sys.argv else "ehss-rt compare"
    if args.out:
        t0 = time.perf_counter()
        out["figures"] = _figures(Path(args.out), results)
        out["plot_s"] = time.perf_counter() - t0
        (Path(args.out) / "compare.json").write_text(json.dumps(_clean(out), indent=1))
    if args.json:
        print(json.dumps(_clean(out)))
    else:
        print(format_table(out))
    return 0


def _controller_list(text: str | None) -> list[str]:
    if not text:
        return list(CONTROLLERS)
    names = [c.strip() for c in text.split(",") if c.strip()]
    known = (*CONTROLLERS, *EXTRA_CONTROLLERS)
    bad = [c for c in names if c not in known]
    if bad:
        raise SystemExit(f"ehss-rt: --controllers: unknown {bad}; known: {list(known)}")
    return names


def _figures(out_dir: Path, results: list[RunResult]) -> list[str]:
    from ehss_rt.plots import Series, plot_tracking  # matplotlib only when asked

    groups: dict[tuple[str, str], list[RunResult]] = {}
    for r in results:
        groups.setdefault((r.case.scenario, r.case.reference_name), []).append(r)
    paths = []
    for (sc, ref), runs in groups.items():
        series = [Series(r.case.controller, r.t, r.xd, r.y, r.u) for r in runs]
        p = plot_tracking(out_dir / f"{sc}_{ref}.png", f"{ref}, {sc} scenario", series)
        paths.append(str(p))
    return paths


def format_table(out: dict[str, Any]) -> str:
    lines = [
        f"suite {out['suite']}: {len(out['rows'])} runs, {out['simulated_s']:.0f} s simulated "
        f"in {out['wall_s']:.1f} s (realtime factor {out['realtime_factor']:.0f})",
        "",
        f"{'scenario':10s} {'reference':14s} {'controller':10s} {'M_e mm':>9s} {'mu mm':>9s} "
        f"{'sigma mm':>9s} {'max|u| V':>9s} {'M_e norm':>9s}",
    ]
    for r in out["rows"]:
        lines.append(
            f"{r['scenario']:10s} {r['reference']:14s} {r['controller']:10s} "
            f"{_fmt(r['Me_mm']):>9s} {_fmt(r['mu_mm']):>9s} {_fmt(r['sigma_mm']):>9s} "
            f"{_fmt(r['u_max_V'], 2):>9s} "
            f"{_fmt(r['Me_norm'], 5) if r['Me_norm'] is not None else '':>9s}"
        )
    return "\n".join(lines)


# --- tune -------------------------------------------------------------------------
def tuned_gains_path() -> Path:
    """The package's stored gains (tuned on the paper's plant): `tune` never writes it."""
    return Path(str(resources.files("ehss_rt").joinpath("data", "tuned_gains.json")))


def tune_out_path(args: argparse.Namespace, overlay: dict[str, Any]) -> Path:
    """--out, else the fragment the config names ([controller] tuned_gains) or
    `<config stem>.tuned.toml` beside it, else ./tuned.toml; never the package's data."""
    if args.out:
        out = Path(args.out)
        if out.resolve() == tuned_gains_path().resolve():
            raise ConfigError(f"--out {out}: the package's stored gains are the defaults for "
                              "the paper's plant; write the rig's gains beside its config")
        return out
    if args.config:
        return fragment_path(args.config, overlay.get("controller", {}).get("tuned_gains", ""))
    return Path("tuned.toml")


def _robust_plants(args: argparse.Namespace) -> tuple[tuple[dict[str, Any], ...], str]:
    """(plant overlays, kind) for `tune --robust N` (none and "single-scenario" without)."""
    if not args.robust:
        return (), "single-scenario (nominal + uncertain)"
    from ehss_sim.robustness import draw_samples, load_box

    box = load_box(args.box)
    plants = tuple(s.overlay for s in draw_samples(box, args.robust, args.robust_seed))
    return plants, (f"robust: {args.robust} plants of {Path(box.source).name} "
                    f"(seed {args.robust_seed}) over {box.base_scenario!r}")  # fmt: skip


ROBUST_OBJECTIVE = ("90th percentile of M_e over plants x references [mm] (diverged = "
                    "100 mm) + 0.2 mm/(V/period) x mean |du| (ehss_sim.tuning.evaluate_robust)")


def run_tune(args: argparse.Namespace) -> int:
    from ehss_sim.executor import make_executor
    from ehss_sim.tuning import RING_MM, SEARCH_BOX, TUNE_AS, TUNE_REFERENCES, tune_controller

    overlay, source = _read_overlay(args.config)
    for sc in SCENARIO_NAMES:
        build_config(sc, overlay, source)  # one clear error before any work
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in names if c not in SEARCH_BOX]
    if bad:
        raise SystemExit(f"ehss-rt: --controllers: cannot tune {bad}; tunable: {list(SEARCH_BOX)}")
    log = (lambda msg: print(msg, file=sys.stderr)) if not args.quiet else None
    plants, kind = _robust_plants(args)
    out_path = tune_out_path(args, overlay)
    as_json = out_path.suffix.lower() == ".json"  # the full search record (bench use)
    whole = [n for n in names if n in TUNE_AS]
    if whole and not as_json:  # a fragment holds [controller.tuned.pid/dsc] only
        raise SystemExit(f"ehss-rt: --controllers {','.join(whole)}: a whole gain set, not a "
                         "[controller.tuned] fragment: give --out FILE.json")  # fmt: skip
    executor = make_executor(args.jobs, args.executor, args.dask)
    record: dict[str, Any] = {}
    if as_json and out_path.exists():
        try:
            record = json.loads(out_path.read_text())
        except ValueError:
            record = {}
    record["command"] = "ehss-rt " + shlex.join(sys.argv[1:])
    record.setdefault("objective_mm", {})
    record.setdefault("search", {})
    try:
        for name in names:
            res = tune_controller(
                name, executor, overlay, source, n_init=args.n_init, rounds=args.rounds,
                batch=args.batch, seed=args.seed, duration_scale=args.duration_scale, log=log,
                plants=plants, progress=not args.quiet,
            )  # fmt: skip
            record[name] = res["gains"]
            record["objective_mm"][name] = res["objective_mm"]
            record["search"][name] = {
                "start_objective_mm": res["start_objective_mm"],
                "evaluations": res["evaluations"],
                "wall_s": round(res["wall_s"], 1),
                "command": record["command"],
                "box": {k: list(v) for k, v in SEARCH_BOX[name].items()},  # searched in log10
                "kind": kind,
            }
            if plants and name in TUNE_AS:  # the ringing term (ehss_sim.tuning.RING_MM)
                record["search"][name]["objective"] = (
                    f"{ROBUST_OBJECTIVE} + {RING_MM:g} mm x the fraction of ringing runs "
                    "(ehss_sim.tuning.RING_MM)")  # fmt: skip
    finally:
        if executor is not None and hasattr(executor, "shutdown"):
            executor.shutdown()
    record["kind"] = kind  # which gains these are: single-scenario or robust
    record["objective"] = (
        "mean over cases of M_e + mu + sigma [mm] + 0.2 mm/(V/period) x mean |du| "
        "(ehss_sim.tuning)" if not plants else
        ROBUST_OBJECTIVE
    )  # fmt: skip
    record["cases"] = {
        "scenarios": list(SCENARIO_NAMES) if not plants else [],
        "plants": len(plants),
        "references_s": {
            k: round(v[0] * args.duration_scale, 3) for k, v in TUNE_REFERENCES.items()
        },
    }
    record["params"] = {"n_init": args.n_init, "rounds": args.rounds, "batch": args.batch,
                        "seed": args.seed, "config": source or None,
                        "robust": args.robust or None, "box": args.box,
                        "robust_seed": args.robust_seed}  # fmt: skip
    if as_json:
        out_path.parent.mkdir(parents=True, exist_ok=True)
        out_path.write_text(json.dumps(record, indent=2, sort_keys=True) + "\n")
    else:  # the rig's [controller.tuned] fragment, read by serve (controllers/tuned.py)
        comment = [f"made by: {record['command']}", f"cases: {kind}",
                   f"objective: {record['objective']}"]  # fmt: skip
        comment += [f"{n}: J = {record['objective_mm'][n]:.4f} mm (start "
                    f"{record['search'][n]['start_objective_mm']:.4f} mm), "
                    f"{record['search'][n]['evaluations']} evaluations" for n in names]
        comment.append("read by the -tuned laws of a config whose [controller] tuned_gains "
                       "names this file")  # fmt: skip
        write_fragment(out_path, {n: record[n] for n in names}, record["command"], comment)
        record["out"] = str(out_path)
    if args.json:
        print(json.dumps(record))
    else:
        for name in names:
            print(f"{name}: {record[name]}  J = {record['objective_mm'][name]:.4f} mm "
                  f"(start {record['search'][name]['start_objective_mm']:.4f})")  # fmt: skip
        print(f"written: {out_path}")
        if not as_json and args.config:
            named = overlay.get("controller", {}).get("tuned_gains", "")
            if fragment_path(args.config, named).resolve() == out_path.resolve() and named:
                print(f"{args.config} names it ([controller] tuned_gains): serve reads it")
            else:
                rel = out_path.resolve().relative_to(Path(args.config).resolve().parent) \
                    if out_path.resolve().is_relative_to(Path(args.config).resolve().parent) \
                    else out_path.resolve()
                print(f"to use it: [controller] tuned_gains = \"{rel}\" in {args.config}")
    return 0


# --- registration -----------------------------------------------------------------
