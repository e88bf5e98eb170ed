"""`ehss-rt bench plausibility [--suite all] [--json]`: the frozen-sensor check
(ehss_rt.plausibility) on every run of the paper's comparison, through the service
itself (a lock-step Service on the simulated rig, every controller x reference x
scenario), and on a frozen sensor injected mid-run.

Per run: faults latched (target: none), and `closest_mm`, the largest implied motion of
a window whose measured path length was below the ratio: the check trips only above
`frozen_min_motion_m`, so min_motion / closest is the safety margin. Per frozen run:
periods from the freeze to the trip, the freeze injected at the first moment after
`--freeze-at` when the reference moves at half its top speed or more (the valve open;
target <= 50 periods, the window of 30 periods being the detection time itself).
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

from ehss_sim.drill import FaultDrill
from ehss_sim.sim_rig import SimRig
from ehss_sim.study import CONTROLLERS, SUITES

from ehss_rt.config import config_from_dict
from ehss_rt.scenario import SCENARIO_NAMES, deep_merge, scenario_sections
from ehss_rt.service import Service
from ehss_rt.telemetry import FAULT_CODES


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--suite", default="all", choices=sorted(SUITES), help="compare suite")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), help="comma list")
    p.add_argument("--freeze-at", type=float, default=2.0,
                   help="frozen runs: freeze the position this long into the trajectory [s]")


def _moving_after(reference: str, t: float) -> float:
    """The first time >= t at which the reference moves at half its top speed or more
    (a frozen sensor is observable only while the valve is open)."""
    from ehss_rt.reference import build_reference
    from ehss_rt.signals import RefSample

    ref, r = build_reference({"name": reference}), RefSample()
    ts = [i * 1e-3 for i in range(20000)]
    v = []
    for ti in ts:
        ref.sample(ti, r)
        v.append(abs(r.xd1))
    top = max(v)
    return next((ti for ti, vi in zip(ts, v, strict=True) if ti >= t and vi >= 0.5 * top), t)


class _FreezeAt(FaultDrill):
    """Arms a frozen position sensor in the rig's read of period `k` (SimRig polls its
    drill once per read, before the sample is taken); first_read: that period."""

    def __init__(self, rig: SimRig, k: int) -> None:
        super().__init__("", check_every=1)
        self.rig, self.k = rig, k
        self.first_read = -1

    def poll(self) -> tuple[str, float, int] | None:
        n = self.rig.reads  # the period being read
        if self.first_read >= 0 or n < self.k:
            return None
        self.first_read = n
        return ("freeze", 0.0, 0)  # until cleared, as SimRig.inject("freeze")


def _start(svc: Service) -> dict[str, Any]:
    """start with an approach move, once the axis is at rest: an approach is planned from
    rest (reference/approach.py) in the caller's thread and checked by the loop against
    start_tolerance_m; in lock-step a sagging axis moves on meanwhile. Rest: moved less
    than a tenth of the tolerance over 50 periods, waited for up to 20,000 periods (20 s
    of loop time at 1 kHz; in vain the start is refused, a finding)."""
    tol = 0.1 * svc.config.supervisor.start_tolerance_m
    for _ in range(400):
        svc.wait_periods(50, timeout=60.0)
        cols, _ = svc.telemetry.read(svc.telemetry.head - 50, 50)
        if len(cols["x"]) == 50 and max(cols["x"]) - min(cols["x"]) < tol:
            break
    return svc.call("start", {"approach": True})


def lockstep_run(scenario: str, controller: str, reference: str, duration: float,
                 freeze_at: float | None = None, overlay: dict | None = None) -> dict[str, Any]:
    """One run through a lock-step Service; optionally freeze the position sensor."""
    data = deep_merge(scenario_sections(scenario), overlay or {})
    # lock-step: virtual time, so a late period on a loaded machine must not latch
    # `overruns` (timing is not what this benchmark measures)
    data = deep_merge(data, {"loop": {"mode": "lockstep", "max_consecutive_overruns": 100000},
                             "controller": {"name": controller}})
    cfg = config_from_dict(data)
    rig = SimRig.from_config(cfg)
    svc = Service(cfg, rig)
    svc.start()
    try:
        svc.call("load_trajectory", {"spec": {"name": reference}, "duration": duration})
        svc.call("activate")
        st = _start(svc)  # once the hold has settled (the load sags the axis)
        k0 = round((st["t0"] + float(st.get("approach_s") or 0.0)) / svc.period)
        k_end = k0 + round(duration / svc.period)
        freeze: _FreezeAt | None = None
        if freeze_at is not None:
            out_t = _moving_after(reference, freeze_at)
            # armed by the rig's own read of period k_target (the loop's thread): this
            # thread polling svc.k injected it late when descheduled (a lock-step loop
            # runs on), where the valve was closing: 62 periods to trip, measured
            freeze = _FreezeAt(rig, k0 + round(out_t / svc.period))
            rig.drill = freeze
        while svc.k < k_end and svc.sup.fault_code == 0 and svc.running:
            time.sleep(0.002)
        sup = svc.sup
        out: dict[str, Any] = {
            "scenario": scenario, "controller": controller, "reference": reference,
            "fault": FAULT_CODES[sup.fault_code] if sup.fault_code else None,
            "closest_mm": round(sup.motion.closest * 1e3, 4) if sup.motion else None,
        }
        if freeze is not None:
            out["freeze_t_s"] = round(out_t, 3)
            seen = sup.fault_code and freeze.first_read >= 0
            out["periods_to_trip"] = sup.fault_period - freeze.first_read if seen else None
        return out
    finally:
        svc.stop()


def run(args: argparse.Namespace) -> int:
    ctrls = [c for c in args.controllers.split(",") if c]
    unknown = sorted(set(ctrls) - set(CONTROLLERS))
    if unknown:
        raise SystemExit(f"ehss-rt bench plausibility: unknown controllers {unknown}")
    t0 = time.perf_counter()
    healthy, frozen = [], []
    for sc in SCENARIO_NAMES:
        for ref, (dur, _) in SUITES[args.suite].items():
            for c in ctrls:
                healthy.append(lockstep_run(sc, c, ref, dur))
                t_freeze = _moving_after(ref, args.freeze_at)
                frozen.append(lockstep_run(sc, c, ref, t_freeze + 1.0, freeze_at=args.freeze_at))
    from ehss_rt.supervisor import SupervisorConfig

    d = SupervisorConfig()
    lat = [r["periods_to_trip"] for r in frozen if r["periods_to_trip"] is not None]
    out = {
        "window_s": d.frozen_window_s, "min_motion_mm": d.frozen_min_motion_m * 1e3,
        "ratio": d.frozen_ratio, "model_factor": d.frozen_model_factor,
        "spool_tau_s": d.frozen_spool_tau_s,
        "healthy_runs": len(healthy),
        "false_trips": sum(1 for r in healthy if r["fault"] is not None),
        "closest_mm_max": max(r["closest_mm"] for r in healthy),
        "frozen_runs": len(frozen),
        "frozen_detected": sum(1 for r in frozen if r["fault"] == "frozen_sensor"),
        "periods_to_trip_p50": sorted(lat)[len(lat) // 2] if lat else None,
        "periods_to_trip_max": max(lat) if lat else None,
        "healthy": healthy, "frozen": frozen,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    print(json.dumps(out) if args.json else json.dumps(out, indent=1))
    return 0
