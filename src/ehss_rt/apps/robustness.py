"""The run behind `ehss-rt robustness` (arguments in ehss_rt.cli.robustness): the study
of ehss_sim.robustness, its JSON, table, figures and the worst samples' TOML."""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path
from typing import Any

from ehss_rt.apps.study import _clean, _controller_list


def run_robustness(args: argparse.Namespace) -> int:
    from ehss_sim.executor import make_executor
    from ehss_sim.robustness import REFERENCES, load_box, run_study, write_sample_files

    from ehss_rt.config import read_toml

    box = load_box(args.box)
    refs = [r.strip() for r in args.references.split(",")] if args.references else REFERENCES
    controllers = _controller_list(args.controllers)
    if args.samples < 1:
        raise SystemExit("ehss-rt: --samples: must be >= 1")
    executor = make_executor(args.jobs, args.executor, args.dask) if (
        args.dask or args.executor or (args.jobs or 1) > 1) else None  # fmt: skip
    try:
        overlay = read_toml(Path(args.config)) if getattr(args, "config", None) else None
        study = run_study(args.samples, box, args.seed, refs, controllers, executor,
                          progress=not args.no_progress, duration=args.duration or 0.0,
                          overlay=overlay)  # fmt: skip
    except ValueError as exc:
        raise SystemExit(f"ehss-rt: {exc}") from None
    finally:
        if executor is not None:
            executor.shutdown()
    out_dir = Path(args.out) if args.out else None
    sample_dir = str(out_dir / "samples") if out_dir else "SAMPLE_DIR"
    out = study.as_dict(sample_dir)
    out["command"] = "ehss-rt " + shlex.join(sys.argv[1:]) if sys.argv else "ehss-rt robustness"
    out["jobs"] = args.jobs or 1
    if out_dir is not None:
        from ehss_sim.robustness_plots import plot_study

        write_sample_files(study, out_dir / "samples")
        out["figures"] = plot_study(study, out_dir)
        (out_dir / "robustness.json").write_text(json.dumps(_clean(out), indent=1))
        (out_dir / "runs.json").write_text(json.dumps(_clean(study.rows)))
    if args.json:
        print(json.dumps(_clean(out)))
    else:
        print(format_summary(out))
    return 0


def _f(x: Any, nd: int = 3) -> str:
    return "  --  " if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def _pc(x: Any) -> str:
    return "  --" if x is None or not math.isfinite(x) else f"{100 * x:.1f}%"


def format_summary(out: dict[str, Any]) -> str:
    rf = out.get("realtime_factor_per_core")
    lines = [
        f"{out['samples']} plants x {len(out['references'])} references x "
        f"{len(out['controllers'])} controllers, seed {out['seed']}, box {out['box']['file']}",
        f"{out['simulated_s']:.0f} s simulated in {out['wall_s']:.1f} s "
        f"(x{rf:.0f} real time per core)" if rf else "",
        "",
        f"{'reference':14s} {'controller':15s} {'M_e med':>8s} {'p95':>8s} {'max':>8s} "
        f"{'mu p95':>8s} {'diverge':>8s} {'ring':>6s}",
    ]
    for s in out["summary"]:
        me = s["Me_mm"]
        lines.append(
            f"{s['reference']:14s} {s['controller']:15s} {_f(me['median']):>8s} "
            f"{_f(me['p95']):>8s} {_f(me['max']):>8s} {_f(s['mu_mm']['p95']):>8s} "
            f"{100 * s['diverged_frac']:7.1f}% {100 * s['ringing_frac']:5.1f}%"
        )
    lines += ["", "feasible runs (ehss_sim.feasibility: the valve can deliver the demand) / "
              "infeasible runs; recovery: infeasible runs whose error is back under "
              "2x the feasible median 0.5 s after each infeasible stretch", "",
              f"{'reference':14s} {'controller':15s} {'feas':>4s} {'M_e med':>8s} "
              f"{'p95':>8s} {'diverge':>8s} {'ring':>6s} | {'infeas':>6s} {'M_e med':>8s} "
              f"{'diverge':>8s} {'ring':>6s} {'recov':>6s}"]
    for s in out["summary"]:
        f, i, rec = s.get("feasible"), s.get("infeasible"), s.get("recovery")
        if not f or not i or not rec:
            continue
        lines.append(
            f"{s['reference']:14s} {s['controller']:15s} {f['runs']:4d} "
            f"{_f(f['Me_mm']['median']):>8s} {_f(f['Me_mm']['p95']):>8s} "
            f"{_pc(f['diverged_frac']):>8s} {_pc(f['ringing_frac']):>6s} | {i['runs']:6d} "
            f"{_f(i['Me_mm']['median']):>8s} {_pc(i['diverged_frac']):>8s} "
            f"{_pc(i['ringing_frac']):>6s} {_pc(rec['recovered_frac']):>6s}"
        )
    lines.append("")
    for t in out["targets"]:
        lines.append(f"[{'met' if t['met'] else 'MISSED'}] {t['reference']}: {t['target']}")
    worst = max(out["summary"], key=lambda s: s["Me_mm"]["max"] or 0.0, default=None)
    if worst and worst["worst"]:
        lines += ["", "replay the worst run:", "  " + worst["worst"][0]["command"]]
    return "\n".join(lines)




class RowLog:
    """Appends each row as one JSON line (picklable: a worker process opens the file)."""

    def __init__(self, path: str) -> None:
        self.path = path

    def __call__(self, row: dict[str, Any]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(_clean(row)) + "\n")


def run_commissioned(args: argparse.Namespace) -> int:
    """`ehss-rt commissioned-vs-robust` (ehss_sim.commission_study)."""
    from ehss_sim.commission_study import run_commission_study
    from ehss_sim.executor import make_executor
    from ehss_sim.robustness import REFERENCES, SUITES, load_box

    refs = [r.strip() for r in args.references.split(",")] if args.references else REFERENCES
    bad = [r for r in refs if r not in SUITES["all"]]
    if bad:
        raise SystemExit(f"ehss-rt: --references: unknown {bad}; known: {list(REFERENCES)}")
    if args.plants < 1:
        raise SystemExit("ehss-rt: --plants: must be >= 1")
    budget = None
    if args.budget:
        try:
            n_init, rounds, batch = (int(x) for x in args.budget.split(","))
        except ValueError:
            raise SystemExit("ehss-rt: --budget: expected N_INIT,ROUNDS,BATCH") from None
        budget = (n_init, rounds, batch)
    box = load_box(args.box)
    on_row = None
    if args.out:  # rows.jsonl: one line per plant as it is done
        Path(args.out).mkdir(parents=True, exist_ok=True)
        on_row = RowLog(str(Path(args.out) / "rows.jsonl"))
        Path(on_row.path).write_text("")
    executor = make_executor(args.jobs, None, None) if (args.jobs or 1) > 1 else None
    try:
        out = run_commission_study(args.plants, args.seed, box, refs, executor,
                                   progress=not args.no_progress, ident_s=args.ident_s,
                                   budget=budget, on_row=on_row)  # fmt: skip
    finally:
        if executor is not None:
            executor.shutdown()
    out["command"] = "ehss-rt " + shlex.join(sys.argv[1:]) if sys.argv else ""
    if args.out:
        d = Path(args.out)
        d.mkdir(parents=True, exist_ok=True)
        (d / "commissioned.json").write_text(json.dumps(_clean(out), indent=1))
    print(json.dumps(_clean(out)) if args.json else format_commissioned(out))
    return 0


def format_commissioned(out: dict[str, Any]) -> str:
    """What the run compared, then the study's tables (the results page's, as Markdown)."""
    from ehss_sim.robustness_report import commissioned_tables

    head = (f"{out['plants']} plants (seed {out['seed']}), law {out['law']}: commissioned "
            "(identified [nominal] + gains tuned on the identified model) vs family "
            "(proposed-robust as shipped) vs family-identified (its gains, identified "
            "[nominal]); M_e [mm]")  # fmt: skip
    return f"{head}\n\n{commissioned_tables(out)}"
