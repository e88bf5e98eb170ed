"""`python -m ehss_rt.bench.weights [--json]`: the RBF laws' adaptive weight peaks on the
paper's references in both scenarios, against the divergence check's `weight_max`.

Each run is the service's own period (ehss_rt.period.Period, with the supervisor's
limit) on the simulated plant, started as the service starts (inactive, activate,
start). Per period: the law's `adaptive_peak()` (max |W_hat|) and the supervisor's
`diverged` verdict. The healthy runs give the margin of `weight_max`; the run with an
absurd adaptation rate (gamma_i = 1e4, in the gains' bounds) shows the trip: the period
the weights pass weight_max, and whether the law had gone non-finite by then.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from ehss_sim.plant import Plant
from ehss_sim.study import SUITES, build_config

from ehss_rt.period import Period
from ehss_rt.reference import build_reference
from ehss_rt.reference.selector import Trajectory
from ehss_rt.rig import Measurement
from ehss_rt.signals import RefSample
from ehss_rt.supervisor import Supervisor

DT = 1e-3
ABSURD = {"gamma1": 1e4, "gamma2": 1e4, "gamma3": 1e4}


def closed_loop(controller: str, scenario: str, reference: str, seconds: float,
                gains: dict[str, float] | None = None) -> tuple[list[float], list[str], bool]:
    """Per period: the law's adaptive peak and the supervisor's divergence verdict (''
    or why); and whether the law went non-finite (the run stops there)."""
    cfg = build_config(scenario)
    ref = build_reference({"name": reference})
    plant = Plant(cfg.plant, cfg.disturbance, cfg.sensor, seed=0)
    r0 = RefSample()
    ref.sample(0.0, r0)
    plant.reset(r0.xd)
    sup = Supervisor(cfg.supervisor, DT)
    core = Period(cfg, DT, sup, controller)
    ctrl = core.slot.ctrl
    if gains:
        ctrl.set_gains(gains)
    m = Measurement()
    sup.transition("start")
    plant.measure(m)
    core.observe(m)
    plant.step(0.0, DT)
    core.activate(0.0)
    sup.transition("activate")
    core.start(Trajectory(ref, None, {"name": reference}, (0.0, 0.0, 0.0, 0.0)), DT)
    peaks, verdicts = [], []
    for k in range(round(seconds / DT)):
        plant.measure(m)
        core.observe(m)
        u = sup.limit(core.control((k + 2) * DT))
        peaks.append(ctrl.adaptive_peak())
        verdicts.append(sup.diverged(ctrl))
        if ctrl.nonfinite:
            break
        plant.step(u, DT)
    return peaks, verdicts, ctrl.nonfinite


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m ehss_rt.bench.weights")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    wmax = build_config("nominal").supervisor.weight_max
    rows: list[dict[str, Any]] = []
    for scenario in ("nominal", "uncertain"):
        for ref, (seconds, _) in SUITES["all"].items():
            for law in ("proposed", "nn"):
                peaks, verdicts, nonfinite = closed_loop(law, scenario, ref, seconds)
                rows.append({"scenario": scenario, "reference": ref, "controller": law,
                             "peak": round(max(peaks), 4), "trips": sum(map(bool, verdicts)),
                             "nonfinite": nonfinite})
    peaks, verdicts, nonfinite = closed_loop("proposed", "nominal", "exp-sine", 2.0, ABSURD)
    first = next((i for i, v in enumerate(verdicts) if v), None)
    out = {"weight_max": wmax, "healthy": rows,
           "healthy_peak_max": max(r["peak"] for r in rows),
           "healthy_trips": sum(r["trips"] for r in rows),
           "absurd_gamma": {"gains": ABSURD, "trip_period": first,
                            "peak_at_trip": None if first is None else peaks[first],
                            "nonfinite_period": len(peaks) - 1 if nonfinite else None}}
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
