"""The run behind `ehss-rt gain-bounds` (arguments in ehss_rt.cli.gain_bounds): the study
of ehss_sim.gain_bounds, written as the package's data/gain_bounds.json or checked
against it."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import Counter
from importlib import resources
from pathlib import Path
from typing import Any

from ehss_rt.apps.study import _clean
from ehss_rt.controllers.bounds import BOUNDS_FILE


def run_gain_bounds(args: argparse.Namespace) -> int:
    from ehss_sim.executor import make_executor
    from ehss_sim.gain_bounds import LAWS, check_point, measure_bounds, sample_box
    from ehss_sim.robustness import map_tasks

    laws = [s.strip() for s in args.laws.split(",")] if args.laws else list(LAWS)
    bad = sorted(set(laws) - set(LAWS))
    if bad or args.pairs < 0:
        raise SystemExit(f"ehss-rt: --laws: unknown {bad}; known: {list(LAWS)}" if bad
                         else "ehss-rt: --pairs: must be >= 0")
    executor = make_executor(args.jobs, None, None) if args.jobs > 1 else None
    try:
        bounds = measure_bounds(laws, executor, progress=not args.no_progress)
        pairs: dict[str, Any] = {}
        for law in laws if args.pairs else []:
            pts = sample_box(bounds, law, args.pairs, seed=0)
            res = map_tasks(check_point, pts, executor, not args.no_progress, f"box {law}")
            bad_pts = [(dict(p.gains), r) for p, r in zip(pts, res, strict=True)
                       if not r["stable"]]
            kinds = Counter(r["kind"] for _, r in bad_pts)
            pairs[law] = {"drawn": len(pts), "unstable": len(bad_pts), "by_kind": dict(kinds),
                          "examples": [{"gains": g, "why": r["why"]} for g, r in bad_pts[:3]]}
    finally:
        if executor is not None:
            executor.shutdown()
    out = {"command": "ehss-rt " + shlex.join(sys.argv[1:]) if sys.argv else "ehss-rt gain-bounds",
           "criterion": "every run of the comparison (nominal, uncertain x 5 references) "
           "finite, off the end stops, M_e <= 5 mm and max |W_hat| at its end <= 10 "
           "(ehss_sim.gain_bounds)", "bounds": bounds}  # fmt: skip
    if pairs:
        out["box_samples"] = pairs
    if args.check:
        return _check(bounds)
    text = json.dumps(_clean(out), indent=1, sort_keys=True)
    if args.out:
        Path(args.out).write_text(text + "\n")
    if args.json or not args.out:
        print(text if args.json else format_table(bounds))
    return 0


def _check(bounds: dict[str, Any]) -> int:
    """Exit 0 if the package's gain_bounds.json holds these bounds, else 1 and why."""
    pkg = json.loads(resources.files("ehss_rt").joinpath("data", BOUNDS_FILE).read_text())
    diff = [f"{law}.{g}: package {pkg['bounds'].get(law, {}).get(g, {}).get('max')}, "
            f"measured {e['max']}"
            for law, per in bounds.items() for g, e in per.items()
            if pkg["bounds"].get(law, {}).get(g, {}).get("max") != e["max"]]
    print("\n".join(diff) or f"the package's {BOUNDS_FILE} holds the measured bounds")
    return 1 if diff else 0


def format_table(bounds: dict[str, Any]) -> str:
    rows = ["| law | gain | paper / tuned value | schema max | measured max | "
            "first diverging step from paper / tuned (the first run that diverged) |",
            "|---|---|---|---|---|---|"]
    from ehss_sim.gain_bounds import float_gains

    for law, per in bounds.items():
        schema = float_gains(law)
        for g, e in per.items():
            b = list(e["bases"].values())
            vals = " / ".join(f"{x['value']:g}" for x in b)
            first = " / ".join("none" if x["first_unstable"] is None
                               else f"{x['first_unstable']:g} ({x['why']})" for x in b)
            rows.append(f"| {law} | {g} | {vals} | {schema[g][1]:g} | {e['max']:g} | {first} |")
    return "\n".join(rows)
