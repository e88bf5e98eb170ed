"""`ehss-rt bench controllers`: the arithmetic cost of one control period per controller
and of the state estimator, on a moving multi-sine state (one core, plain floats).

Prints one JSON object: per name the mean of timed batches (`mean_us`, the figure to
compare with the budget: proposed ~10 us, PID ~2 us) and the median / p99 of single
calls timed one by one (`median_us`, `p99_us`, these include ~0.1 us of timer overhead).
Numbers on a shared VM vary by 2x between minutes: compare names within one run.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable

from ehss_rt.config import load_config
from ehss_rt.controllers import REGISTRY, make_controller
from ehss_rt.estimator import StateEstimator
from ehss_rt.signals import RefSample, State

DT = 0.001


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--controllers", default=",".join(REGISTRY), help="comma list (default: all)"
    )


def _inputs(n: int) -> list[tuple[State, RefSample]]:
    out = []
    for k in range(n):
        t = k * DT
        xd = 0.005 * math.sin(5 * t) + 0.002 * math.sin(12.5 * t)
        xd1 = 0.025 * math.cos(5 * t) + 0.025 * math.cos(12.5 * t)
        s = State(xd - 2e-5 * math.sin(7 * t), xd1 * 0.99, 300.0 * math.sin(5 * t + 0.3))
        out.append((s, RefSample(xd, xd1)))
    return out


def _time(fn: Callable[..., object], args: list, batches: int = 5) -> dict[str, float]:
    perf = time.perf_counter_ns
    for a in args[:200]:  # warm-up
        fn(*a)
    means = []
    for _ in range(batches):
        t0 = perf()
        for a in args:
            fn(*a)
        means.append((perf() - t0) / len(args) / 1e3)
    single = []
    for a in args:
        t0 = perf()
        fn(*a)
        single.append(perf() - t0)
    single.sort()
    return {
        "mean_us": round(min(means), 3),
        "median_us": round(single[len(single) // 2] / 1e3, 3),
        "p99_us": round(single[int(0.99 * len(single))] / 1e3, 3),
        "calls": len(args) * (batches + 1),
    }


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    names = [n for n in args.controllers.split(",") if n]
    unknown = [n for n in names if n not in REGISTRY]
    if unknown:
        print(f"unknown controller(s): {unknown}; known: {list(REGISTRY)}")
        return 2
    # ~10 us per call, 6 passes per name: about --seconds in total
    n = max(1000, min(200_000, int(args.seconds * 1e5 / (len(names) + 1) / 6)))
    inputs = _inputs(n)
    res: dict[str, object] = {}
    for name in names:
        ctrl = make_controller(name, cfg, DT)
        res[name] = _time(ctrl.step, inputs)
    est = StateEstimator(cfg.nominal, DT, cfg.controller.observer_bandwidth)
    out = State()
    res["estimator"] = _time(est.update, [(s.x1, s.x3, out) for s, _ in inputs])
    report = {"bench": "controllers", "dt_s": DT, "calls_per_batch": n, "results": res}
    if args.json:
        print(json.dumps(report))
    else:
        for k, v in res.items():
            print(f"{k:10s} {v}")
        print(json.dumps(report))
    return 0
