"""The identification experiment through the service's own loop, on whatever rig the
config names (simulated, CAN, ...): the service starts with the `sysid` law, the design
is checked against the supervisor's limits from the measured start position (the valve
is still at null: a refused design never moved the axis), then the axis is activated and
the telemetry (x, p1, p2, u at the loop rate) is recorded until the excitation ends.

A fault during the experiment ends it: the supervisor has already driven the valve to
its safe state; the samples recorded until then are kept (`Recording.fault` says why).
The telemetry ring holds 16 s, so it is drained every few ms of wall time; a sample the
ring overwrote before it was read is counted in `Recording.lost` (the fit refuses gaps).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehss_rt.config import Config, config_from_dict
from ehss_rt.controllers.excitation import SysidGains
from ehss_rt.ident.design_check import check_design
from ehss_rt.telemetry import ACTIVE, CONTROLLER_INDEX, FAULT

if TYPE_CHECKING:
    from ehss_rt.rig import Rig

FIELDS = ("t", "x", "p1", "p2", "u", "ref")
ACTIVATE_AFTER_WINDOW = 10  # lock-step: periods between the timing window and activation


@dataclass
class Recording:
    """The experiment's active samples of the `sysid` law, in period order."""

    dt: float
    design: SysidGains
    t: np.ndarray  # loop time [s]
    x: np.ndarray  # measured position [m]
    p1: np.ndarray  # chamber pressures [Pa]
    p2: np.ndarray
    u: np.ndarray  # valve command written [V]
    ref: np.ndarray  # the centring loop's reference x1d [m]
    backend: str = ""
    fault: dict[str, Any] | None = None
    lost: int = 0  # samples overwritten in the ring before they were read
    rig_stats: dict[str, Any] = field(default_factory=dict)  # the backend's counters at the end
    prediction: dict[str, float] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.x)

    @property
    def complete(self) -> bool:
        return self.fault is None and self.lost == 0 and self.n >= round(
            self.design.duration_s / self.dt
        )

    def save(self, path: str | Path) -> Path:
        """CSV with a one-line JSON header (design, dt, fault): readable anywhere."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "dt": self.dt,
            "design": self.design.model_dump(),
            "backend": self.backend,
            "fault": self.fault,
            "lost": self.lost,
            "prediction": self.prediction,
            "rig_stats": self.rig_stats,
        }
        cols = np.column_stack([getattr(self, f) for f in FIELDS])
        header = "# " + json.dumps(meta) + "\n" + ",".join(FIELDS)
        np.savetxt(p, cols, delimiter=",", header=header, comments="", fmt="%.17g")
        return p

    @classmethod
    def load(cls, path: str | Path) -> Recording:
        p = Path(path)
        with p.open() as f:
            first = f.readline()
        if not first.startswith("# "):
            raise ValueError(f"{p}: not a recording of `ehss-rt identify` (no header line)")
        meta = json.loads(first[2:])
        cols = np.loadtxt(p, delimiter=",", skiprows=2, ndmin=2)
        data = {f: cols[:, i] for i, f in enumerate(FIELDS)}
        return cls(
            dt=float(meta["dt"]),
            design=SysidGains.model_validate(meta["design"]),
            backend=meta.get("backend", ""),
            fault=meta.get("fault"),
            lost=int(meta.get("lost", 0)),
            prediction=meta.get("prediction", {}),
            rig_stats=meta.get("rig_stats", {}),
            **data,
        )


class ExperimentError(RuntimeError):
    """The experiment could not run (rig did not start, no measurement, refused)."""


def experiment_config(config: Config, design: SysidGains) -> Config:
    """The rig's config with the `sysid` law and the design in [controller.sysid]."""
    data = config.model_dump()
    data["controller"]["name"] = "sysid"
    data["controller"]["sysid"] = design.model_dump()
    return config_from_dict(data, "identify")


def run_experiment(
    config: Config,
    design: SysidGains,
    log: Callable[[str], None] | None = None,
    poll_s: float = 0.005,
    rig: Rig | None = None,
) -> Recording:
    """Start a Service on the config's rig (or on `rig`), check the design, run and
    record it."""
    from ehss_rt.service import Service, ServiceError  # the service only when running one

    say = log or (lambda _m: None)
    cfg = experiment_config(config, design)
    svc = Service(cfg, rig)
    dt = svc.period
    if cfg.loop.mode == "lockstep":
        # the activation at a fixed period, just after the timing window: the same
        # excitation then meets the same plant noise, and a lock-step experiment is
        # repeatable (else the period follows this thread's wall-clock waits)
        svc.wait_at(svc.sup.timing.window + ACTIVATE_AFTER_WINDOW)
    try:
        svc.start()
    except ServiceError as exc:
        raise ExperimentError(f"the rig did not start: {exc}") from None
    try:
        if not svc.wait_periods(5, timeout=5.0):
            raise ExperimentError("the loop did not run 5 periods within 5 s")
        st = svc.status()
        if st["state"] != "inactive":
            raise ExperimentError(f"the service is {st['state']} before the experiment: {st}")
        x0 = float(st["x"])
        pred = check_design(design, cfg.nominal, cfg.supervisor, x0, dt, cfg.controller.u_max)
        say(
            f"design ok from x = {x0 * 1e3:.3f} mm: peak |u| {pred['u_peak_V']:.2f} V, "
            f"|v| {pred['v_peak_mps'] * 1e3:.1f} mm/s, x in [{pred['x_min_m'] * 1e3:.2f}, "
            f"{pred['x_max_m'] * 1e3:.2f}] mm (flow x{pred['flow_margin']:g}), crest "
            f"{pred['crest_factor']:.2f}"
        )
        ring = svc.telemetry
        # the loop must have kept time for one window (a cold process's first periods
        # are late): activation is refused until then
        svc.wait_keeping_time(10.0 + svc.sup.timing.window * dt)
        # read from here: the periods of that wait are not the experiment's, and a window
        # longer than the ring (e.g. max_consecutive_overruns = 100000, a lock-step
        # harness's) would otherwise count every one it overwrote as lost
        seq = ring.head
        try:
            svc.call("activate", timeout=5.0)
        except ServiceError as exc:  # e.g. a fault latched while the valve was at null
            raise ExperimentError(f"activate refused: {exc}") from None
        n_total = round(design.duration_s / dt)
        idx = CONTROLLER_INDEX["sysid"]
        cols: dict[str, list[float]] = {f: [] for f in FIELDS}
        lost = 0
        fault = None
        started = False
        wall_end = time.monotonic() + 3.0 * design.duration_s + 30.0
        while len(cols["x"]) < n_total:
            out, nxt = ring.read(seq, ring.capacity)
            got = out["seq"]
            if got and got[0] != seq:
                lost += got[0] - seq
            seq = nxt
            for i, state in enumerate(out["state"]):
                if state == ACTIVE and out["controller"][i] == idx:
                    started = True
                    for f in FIELDS:
                        cols[f].append(out[f][i])
                elif state == FAULT:
                    fault = svc.status()["fault"]
                    break
                elif started:  # left active without a fault (e.g. a host deactivated)
                    fault = {"code": "left_active", "message": f"state {state} mid-run"}
                    break
            if fault is not None or not svc.running:
                fault = fault or {"code": "loop_stopped", "message": str(svc.loop_error)}
                break
            if time.monotonic() > wall_end:
                fault = {"code": "timeout", "message": "the experiment took 3x its length"}
                break
            time.sleep(poll_s)
        for f in FIELDS:
            del cols[f][n_total:]
        if fault is None:
            svc.call("deactivate", timeout=5.0)  # valve null, the axis rests where it is
        else:
            say(f"experiment stopped by a fault: {fault}")
    finally:
        final = svc.stop()
    arr = {f: np.asarray(v, float) for f, v in cols.items()}
    # e.g. a CAN rig's stale_periods: samples within the freshness limit repeat the last value
    stats = final.get("health", {}).get("rig", {})
    return Recording(dt, design, backend=cfg.rig.backend, fault=fault, lost=lost,
                     prediction=pred, rig_stats=stats, **arr)  # fmt: skip
