"""`ehss-rt gain-bounds` (arguments in ehss_rt.cli.gain_bounds): gain bounds from measured
stability, so that a gain the service accepts does not make the law diverge. The study
writes the package's data/gain_bounds.json (or checks it, `--check`); the service reads it
through ehss_rt.controllers.bounds.

For each law (pid, dsc, nn, proposed) and each of its float gains, with the other gains
at a known-good set (the paper's, and the tuned set of tuned_gains.json: `bases`), the
gain is raised from its value in steps of 2x until a run diverges or the schema's own
limit is reached. A run diverges (the robustness study's criterion, ehss_sim.robustness,
plus the supervisor's) when it has a non-finite command, the true piston reaches an end
stop, M_e > 5 mm, or max |W_hat| at its end exceeds the supervisor's `weight_max` (10,
beyond which the service latches `controller_diverged`). Every run of the comparison is
checked: both scenarios (nominal, uncertain) x the five references, at the comparison's
durations.

A gain's measured maximum is the smallest over the bases of the last value at which no
run diverged (so it is at most one 2x step below a diverging value for every base), but
never below a base's own value (the known-good sets stay accepted; the table says when
that happened). Only upper bounds are measured: a lower gain tracks worse but does not
diverge (the lower limits stay the schema's: k_i > 0, gamma_i >= 0, ...). The runs are
deterministic (seeded noise), so `ehss-rt gain-bounds` reproduces
ehss_rt/data/gain_bounds.json exactly.

What this does not measure: gains changed together. A maximum holds with the other gains
at one of the bases; the supervisor's divergence check stays the runtime guard for a
combination, and `--pairs N` measures how often random vectors inside the box diverge
(README, "Gain bounds").
"""

from __future__ import annotations

import argparse
import json
import math
import random
import shlex
import sys
from collections import Counter
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from ehss_sim.robustness import DIVERGED_MM, Task, map_tasks, run_task
from ehss_sim.study import SUITES

from ehss_rt.apps.study import _clean
from ehss_rt.controllers.bounds import BOUNDS_FILE
from ehss_rt.controllers.gains import ROBUST_OPTIONS, TUNED, gains_model, load_tuned_gains

LAWS: tuple[str, ...] = ("pid", "dsc", "nn", "proposed")
SCENARIOS: tuple[str, ...] = ("nominal", "uncertain")
WEIGHT_MAX = 10.0  # the supervisor's default weight_max
STEP = 2.0  # each step of the walk
MAX_STEPS = 24  # 2^24 ~ 1.7e7: beyond any schema range here


def float_gains(law: str) -> dict[str, tuple[float, float, bool]]:
    """{gain: (schema lower limit, schema upper limit, lower limit inclusive)} of the
    law's float gains, read from its pydantic model (the robust-adaptive options of the
    NN laws are not gains: they bound the adaptation, off by default)."""
    out = {}
    for name, f in gains_model(law).model_fields.items():
        if f.annotation is not float or name in ROBUST_OPTIONS:
            continue
        lo, hi, incl = 0.0, math.inf, True
        for m in f.metadata:
            if getattr(m, "gt", None) is not None:
                lo, incl = float(m.gt), False
            if getattr(m, "ge", None) is not None:
                lo, incl = float(m.ge), True
            if getattr(m, "le", None) is not None:
                hi = float(m.le)
        out[name] = (lo, hi, incl)
    return out


def bases(law: str) -> dict[str, dict[str, float]]:
    """The known-good gain sets of `law`: {"paper": defaults, "tuned": tuned_gains.json}."""
    model = gains_model(law)
    paper = model().model_dump()
    out = {"paper": paper}
    key, fields = TUNED[f"{law}-tuned"]  # the NN laws: the tuned DSC backbone only
    tuned, _ = load_tuned_gains(key)
    if tuned is not None:
        take = fields if fields is not None else tuple(tuned)
        out["tuned"] = {**paper, **{f: float(tuned[f]) for f in take if f in tuned}}
    return out


@dataclass(frozen=True)
class Point:
    """One law with one gain set, on every run of the comparison; picklable."""

    law: str
    gains: tuple[tuple[str, float], ...]

    def overlay(self) -> dict[str, Any]:
        return {"controller": {self.law: dict(self.gains)}}


def check_point(p: Point) -> dict[str, Any]:
    """Every run of `p` (scenario x reference, in order, stopping at the first that
    diverges): {"stable": bool, "why": the first divergence, "kind": nonfinite | end_stop
    | Me | W, "runs": how many ran}."""
    runs = 0
    for sc in SCENARIOS:
        for ref in SUITES["all"]:
            r = run_task(Task(0, p.overlay(), sc, ref, p.law))
            runs += 1
            kind, why = "", ""
            if r["nonfinite"]:
                kind, why = "nonfinite", "non-finite"
            elif r["end_stop"]:
                kind, why = "end_stop", "end stop"
            elif r["Me_mm"] > DIVERGED_MM:
                kind, why = "Me", f"M_e {r['Me_mm']:.3g} mm > {DIVERGED_MM:g} mm"
            elif not r["W_end"] <= WEIGHT_MAX:
                kind, why = "W", f"|W_hat| {r['W_end']:.3g} > weight_max {WEIGHT_MAX:g}"
            if why:
                return {"stable": False, "why": f"{sc} {ref}: {why}", "kind": kind,
                        "runs": runs}
    return {"stable": True, "why": "", "kind": "", "runs": runs}


@dataclass
class Walk:
    """The walk of one gain up from one base: base x 2, x 4, ... then the schema's limit."""

    law: str
    base: str
    gain: str
    start: float
    limit: float  # the schema's upper limit
    values: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        v = self.start
        for _ in range(MAX_STEPS):
            v *= STEP
            if v >= self.limit:
                self.values.append(self.limit)
                return
            self.values.append(v)


def _walk_all(walks: Sequence[Walk], gains: dict[str, dict[str, dict[str, float]]],
              executor: Executor | None, progress: bool) -> list[dict[str, Any]]:
    """Run the walks level by level: step j of every walk still going, in one batch
    (an executor gets a whole level at once; a walk stops at its first unstable value)."""
    state = [{"last_stable": w.start, "first_unstable": None, "why": ""} for w in walks]
    alive = [i for i, w in enumerate(walks) if w.values]
    j = 0
    while alive:
        pts = []
        for i in alive:
            w = walks[i]
            g = dict(gains[w.law][w.base])
            g[w.gain] = w.values[j]
            pts.append(Point(w.law, tuple(sorted(g.items()))))
        res = map_tasks(check_point, pts, executor, progress, desc=f"gain bounds step {j + 1}")
        nxt = []
        for i, r in zip(alive, res, strict=True):
            w, s = walks[i], state[i]
            if r["stable"]:
                s["last_stable"] = w.values[j]
                if j + 1 < len(w.values):
                    nxt.append(i)
            else:
                s["first_unstable"], s["why"] = w.values[j], r["why"]
        alive, j = nxt, j + 1
    return state


def measure_bounds(laws: Sequence[str] = LAWS, executor: Executor | None = None,
                   progress: bool = False) -> dict[str, Any]:  # fmt: skip
    """The study: {law: {gain: {"max": measured maximum, "bases": {base: {"value",
    "last_stable", "first_unstable", "why"}}}}}."""
    gains = {law: bases(law) for law in laws}
    # the bases themselves must not diverge, else a walk from them means nothing
    base_pts = [Point(law, tuple(sorted(v.items()))) for law in laws for v in gains[law].values()]
    base_res = map_tasks(check_point, base_pts, executor, False)
    bad = [f"{p.law} {dict(p.gains)}: {r['why']}"
           for p, r in zip(base_pts, base_res, strict=True) if not r["stable"]]
    if bad:
        raise RuntimeError(f"a base gain set diverges: {bad}")
    walks = [Walk(law, b, g, float(vals[g]), hi)
             for law in laws for g, (_, hi, _) in float_gains(law).items()
             for b, vals in gains[law].items()]  # fmt: skip
    state = _walk_all(walks, gains, executor, progress)
    out: dict[str, Any] = {}
    for w, s in zip(walks, state, strict=True):
        entry = out.setdefault(w.law, {}).setdefault(w.gain, {"bases": {}})
        entry["bases"][w.base] = {"value": w.start, **s}
    for per in out.values():
        for entry in per.values():
            b = entry["bases"].values()
            entry["max"] = _floor4(max(min(x["last_stable"] for x in b),
                                       max(x["value"] for x in b)))
    return out


def _floor4(v: float) -> float:
    """4 significant digits, rounded down (a bound never admits an unmeasured value)."""
    if v <= 0.0 or not math.isfinite(v):
        return v
    e = math.floor(math.log10(v)) - 3
    return float(f"{math.floor(v / 10.0**e) * 10.0**e:.4g}")


def sample_box(bounds: dict[str, Any], law: str, n: int, seed: int) -> list[Point]:
    """n gain vectors of `law`, each float gain drawn log-uniformly between the paper's
    value and its measured maximum (several gains raised together), for `--pairs`."""
    rng = random.Random(seed)
    paper = gains_model(law)().model_dump()
    schema = float_gains(law)
    pts = []
    for _ in range(n):
        g = dict(paper)
        for name, e in bounds[law].items():
            lo, hi = max(paper[name], schema[name][0] * 1.01), e["max"]
            if lo > 0.0:
                g[name] = math.exp(rng.uniform(math.log(lo), math.log(hi)))
        pts.append(Point(law, tuple(sorted(g.items()))))
    return pts


def run(args: argparse.Namespace) -> int:
    from ehss_sim.executor import make_executor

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
           "(ehss_rt.apps.gain_bounds)", "bounds": bounds}  # fmt: skip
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
    for law, per in bounds.items():
        schema = float_gains(law)
        for g, e in per.items():
            b = list(e["bases"].values())
            vals = " / ".join(f"{x['value']:g}" for x in b)
            first = " / ".join("none" if x["first_unstable"] is None
                               else f"{x['first_unstable']:g} ({x['why']})" for x in b)
            rows.append(f"| {law} | {g} | {vals} | {schema[g][1]:g} | {e['max']:g} | {first} |")
    return "\n".join(rows)
