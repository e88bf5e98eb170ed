"""`ehss-rt commission check` (arguments in ehss_rt.cli.commission): the numbered checks
a rig passes before its first closed loop, each with pass/fail, what was measured and,
when it fails, the config line to change. It stops at the first failed step (the later
ones are "not run"), as a machine controller's configuration checks do: a step is only
meaningful on a rig that passed the ones before it.

1. config: valid and complete (ehss_rt.apps.config_check: no REQUIRED key left at the
   simulator's default on a real rig).
2. sensors, valve at null, once they have settled (10 fresh samples in a row within
   supervisor.startup_grace_s of start): every sample read, no stale run longer than
   supervisor.max_stale_periods (what would latch a fault in operation), the sample
   counter moving;
   plausible at rest: x inside the stroke, p1, p2 inside [pressure_min, pressure_max],
   p1 + p2 within SUPPLY_TOL of [nominal] Ps (a symmetric valve at null holds each
   chamber near half the supply), the axis still (drift below REST_DRIFT_M).
3. loop timing: the service's own loop for `timing_s` with the valve at null; fails when
   the configured overrun limit latched a fault (lateness and overruns reported).
   A lock-step config has no wall-clock deadlines: skipped.
4. valve polarity, 5. valve scale, 6. valve null: a small bounded open-loop pulse, a
   staircase of levels (`run_pulse`) positive then negative, the valve nulled between
   and after, stopped at the second level that moves or as soon as it has moved
   `travel_m`, and cut short (valve null) beyond 2 travel_m or velocity_trip.
   Polarity: a positive command must move +x and raise p1 - p2 (its mean over the
   pulse: m v = integral of P_L A - B v - K x, so its sign is the sign of the velocity
   reached; the mismatch names position_sign, valve_polarity or chambers_swapped).
   Scale: the measured dv/du between
   the two highest levels within [1/FLOW_MARGIN, FLOW_MARGIN] of the model's (eq. (2) at
   Ps, no load; the identification experiment's safety margin relies on it); the slope,
   not v/u, so that friction and leakage, which stall a small opening, do not read as a
   small valve. Null: after the pulse the axis stops (drift below NULL_DRIFT_SHARE of
   the pulse's travel).
7. fault reaction: the service active on the configured law holding the measured
   position, then a commanded trip (the host watchdog, armed and never fed) must latch
   a fault whose reaction (supervisor.fault_reaction) nulls the valve (or holds the
   position), and reset must clear it.

The rig is driven directly (steps 2, 4-6: the Rig interface with its frame, paced at the
loop period) or through the Service (3, 7); the valve is nulled and the rig closed after
each step, whatever happened.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehss_rt.config import Config, config_from_dict
from ehss_rt.ident.design_check import FLOW_MARGIN
from ehss_rt.model import velocity_max
from ehss_rt.rig import Command, Measurement, Rig, RigError, load_backend

SUPPLY_TOL = 0.25  # |p1 + p2 - Ps| at rest, share of Ps
REST_DRIFT_M = 0.5e-3  # largest drift of the axis at rest over the sensor window [m]
NULL_DRIFT_SHARE = 0.25  # after the pulse: drift within this share of the pulse travel

PASS, FAIL, SKIP, NOT_RUN = "PASS", "FAIL", "SKIP", "NOT RUN"


@dataclass
class Step:
    n: int
    name: str
    status: str = NOT_RUN
    summary: str = ""
    measured: dict[str, Any] = field(default_factory=dict)
    fix: str = ""  # the config line to change (or what to do) when it failed

    def as_dict(self) -> dict[str, Any]:
        return {"n": self.n, "name": self.name, "status": self.status, "summary": self.summary,
                "measured": self.measured, "fix": self.fix}  # fmt: skip


@dataclass
class Options:
    sensor_s: float = 0.5  # rest window [s]
    timing_s: float = 2.0  # loop timing window [s]
    travel_m: float = 5e-3  # the staircase stops once it has moved this far [m]
    pulse_s: float = 0.4  # each level [s]: its last 60 % spans 2-3 hydraulic periods
    rest_s: float = 0.2  # valve null between and after the staircases [s]
    u_pulse_max: float = 3.0  # highest level [V]


STEPS = ("config", "sensors", "loop timing", "valve polarity", "valve scale", "valve null",
         "fault reaction")  # fmt: skip


class _Fail(Exception):
    """A step's failure: summary, fix, measured."""

    def __init__(self, summary: str, fix: str, measured: dict[str, Any] | None = None) -> None:
        super().__init__(summary)
        self.summary, self.fix, self.measured = summary, fix, measured or {}


class _Driver:
    """The rig read and written at the loop period (lock-step: as fast as it goes)."""

    def __init__(self, rig: Rig, dt: float, realtime: bool) -> None:
        self.rig, self.dt, self.realtime = rig, dt, realtime
        self.seq = 0
        self.next = time.monotonic()
        self.cmd = Command()

    def settle(self, grace_s: float, n: int = 10) -> int:
        """Valve null until `n` fresh samples in a row (a bus and devices coming up, as
        the supervisor's start-up grace); the periods it took. Raises _Fail after
        `grace_s`."""
        run, k = 0, 0
        limit = max(n, round(grace_s / self.dt))
        while run < n:
            if k >= limit:
                raise _Fail(f"the sensors did not send {n} fresh samples in a row within "
                            f"{grace_s:g} s of start", "the bus, the sensors' transmission "
                            "(SYNC / TPDO mapping), [rig.options]")  # fmt: skip
            run = run + 1 if self.period(0.0, False).fresh else 0
            k += 1
        return k

    def period(self, u: float, enable: bool) -> Measurement:
        """This period's sample (a copy), then u written."""
        if self.realtime:
            self.next += self.dt
            delay = self.next - time.monotonic()
            if delay > 0.0:
                time.sleep(delay)
            else:
                self.next = time.monotonic()
        m = Measurement()
        m.copy_from(self.rig.read())
        self.seq += 1
        self.cmd.u, self.cmd.enable, self.cmd.seq = u, enable, self.seq
        self.rig.write(self.cmd)
        return m


def _open_rig(cfg: Config) -> Rig:
    try:
        cls = load_backend(cfg.rig.backend)
    except ValueError as exc:
        raise _Fail(str(exc), "[rig] backend: an installed backend") from None
    rig = cls.from_config(cfg)
    rig.set_frame(cfg.rig)
    try:
        rig.open()
    except RigError as exc:
        raise _Fail(f"the rig did not open: {exc}", "the bus, the devices and [rig.options] "
                    "(deploy/README.md)") from None  # fmt: skip
    return rig


def _realtime(cfg: Config) -> bool:
    return cfg.loop.mode != "lockstep"


# --- 1 ---------------------------------------------------------------------------
def step_config(cfg: Config, user: dict[str, Any] | None) -> tuple[str, dict[str, Any]]:
    from pydantic import ValidationError

    from ehss_rt.apps.config_check import check
    from ehss_rt.config import ConfigError
    from ehss_rt.controllers import make_controller
    from ehss_rt.service import check_gain_bounds

    try:  # what the service builds at start: the law at this loop period, its bounds
        check_gain_bounds(cfg)
        make_controller(cfg.controller.name, cfg, cfg.loop.period)
    except (ConfigError, ValueError, ValidationError) as exc:
        raise _Fail(f"[controller] {cfg.controller.name!r} cannot run at "
                    f"{cfg.loop.rate_hz:g} Hz: {exc}", "[controller] name or its gains "
                    "section, or [loop] rate_hz") from None  # fmt: skip
    rep = check(cfg, user or {})
    if rep.missing:
        raise _Fail(f"{len(rep.missing)} REQUIRED key(s) at the simulator's defaults",
                    "set " + ", ".join(rep.missing) + " (`ehss-rt config check FILE` says how "
                    "to size each)", {"missing": rep.missing})  # fmt: skip
    return f"valid; {len(rep.defaults)} value(s) from defaults", {"defaults": len(rep.defaults)}


# --- 2 ---------------------------------------------------------------------------
def step_sensors(cfg: Config, opt: Options) -> tuple[str, dict[str, Any]]:
    sup, nom = cfg.supervisor, cfg.nominal
    dt = cfg.loop.period
    n = max(20, round(opt.sensor_s / dt))
    rig = _open_rig(cfg)
    rows: list[tuple[float, float, float, int, bool]] = []
    try:
        drv = _Driver(rig, dt, _realtime(cfg))
        warmup = drv.settle(max(sup.startup_grace_s, 20 * dt))
        for _ in range(n):
            try:
                m = drv.period(0.0, False)
            except RigError as exc:
                raise _Fail(f"read failed after {len(rows)} samples: {exc}",
                            "the sensors' bus and [rig.options]") from None  # fmt: skip
            rows.append((m.x, m.p1, m.p2, m.seq, m.fresh))
    finally:
        rig.close()
    x, p1, p2 = (np.array([r[i] for r in rows]) for i in range(3))
    seqs = len({r[3] for r in rows})
    fresh = sum(r[4] for r in rows)
    meas = {
        "samples": n, "fresh": fresh, "distinct_seq": seqs, "warmup_periods": warmup,
        "x_m": float(np.mean(x)), "x_noise_m": float(np.std(x)),
        "drift_m": float(x[-1] - x[0]) if np.all(np.isfinite(x)) else math.nan,
        "p1_Pa": float(np.mean(p1)), "p2_Pa": float(np.mean(p2)),
    }  # fmt: skip
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(p1)) and np.all(np.isfinite(p2))):
        raise _Fail("non-finite samples", "the sensors' decoding ([rig.options])", meas)
    longest = run = 0
    for r in rows:
        run = 0 if r[4] else run + 1
        longest = max(longest, run)
    meas["longest_stale_run"] = longest
    if longest > sup.max_stale_periods or seqs < n // 2:
        raise _Fail(f"{fresh} of {n} samples fresh, {seqs} distinct sample counters, "
                    f"{longest} stale in a row (max_stale_periods {sup.max_stale_periods}): "
                    "the sensors do not send every period", "the sensors' transmission rate "
                    "(SYNC / TPDO mapping) or [rig.options] response_timeout", meas)  # fmt: skip
    xm = meas["x_m"]
    if not sup.stroke_min <= xm <= sup.stroke_max:
        frame = cfg.rig
        raw = xm / frame.position_sign + frame.position_offset
        raise _Fail(
            f"x = {xm:.5g} m is outside the stroke [{sup.stroke_min:g}, {sup.stroke_max:g}] m",
            f"with the piston at mid-stroke: [rig] position_offset = {raw:.6g}; else "
            "[supervisor] stroke_min / stroke_max", meas)  # fmt: skip
    for name, p in (("p1", meas["p1_Pa"]), ("p2", meas["p2_Pa"])):
        if not sup.pressure_min <= p <= sup.pressure_max:
            raise _Fail(f"{name} = {p / 1e6:.4g} MPa outside [{sup.pressure_min / 1e6:g}, "
                        f"{sup.pressure_max / 1e6:g}] MPa", "the transducer's scale in "
                        "[rig.options] (e.g. pressure_unit_pa), else [supervisor] "
                        "pressure_min / pressure_max", meas)  # fmt: skip
    total = meas["p1_Pa"] + meas["p2_Pa"]
    meas["p1_plus_p2_Pa"] = total
    if abs(total - nom.Ps) > SUPPLY_TOL * nom.Ps:
        raise _Fail(f"p1 + p2 = {total / 1e6:.4g} MPa at rest, [nominal] Ps = {nom.Ps / 1e6:.4g} "
                    f"MPa (a symmetric valve at null holds about Ps / 2 in each chamber)",
                    f"[nominal] Ps = {total:.4g} if that is the supply; else the pressure "
                    "transducers' scale or wiring", meas)  # fmt: skip
    if abs(meas["drift_m"]) > REST_DRIFT_M:
        raise _Fail(f"the axis moved {meas['drift_m'] * 1e3:.3g} mm in {n * dt:g} s with the "
                    "valve at null", "the valve's null (its null adjustment, [rig.options] "
                    "hold_setpoint_pct), or a load driving the axis", meas)  # fmt: skip
    return (f"x = {xm * 1e3:.3f} mm (noise {meas['x_noise_m'] * 1e6:.2g} um), p1 "
            f"{meas['p1_Pa'] / 1e6:.3f} MPa, p2 {meas['p2_Pa'] / 1e6:.3f} MPa, fresh {fresh}/{n}",
            meas)  # fmt: skip


# --- 3 ---------------------------------------------------------------------------
def _service_config(cfg: Config, **supervisor: Any) -> Config:
    data = cfg.model_dump()
    data["channel"]["enabled"] = False  # the checks need no host link
    data["blackbox"]["dir"] = ""
    data["supervisor"].update(supervisor)
    return config_from_dict(data, "commission check")


def step_timing(cfg: Config, opt: Options) -> tuple[str, dict[str, Any]]:
    from ehss_rt.service import Service, ServiceError

    if not _realtime(cfg):
        return "lock-step config: virtual time, no deadlines to keep (skipped)", {"skipped": True}
    svc = Service(_service_config(cfg))
    try:
        svc.start()
    except ServiceError as exc:
        raise _Fail(f"the service did not start: {exc}", "see the message") from None
    try:
        n = max(10, round(opt.timing_s / svc.period))
        ran = svc.wait_periods(n, timeout=3.0 * opt.timing_s + 5.0)
        h = svc.health()
        st = svc.status()
    finally:
        svc.stop()
    lp = h["loop"]
    meas = {"periods": lp.get("periods"), "rate_hz": lp.get("rate_hz"),
            "lateness_us": lp.get("lateness_us"), "compute_us": lp.get("compute_us"),
            "overruns": lp.get("overruns"),
            "max_consecutive_overruns": lp.get("max_consecutive_overruns"),
            "rt": lp.get("rt"), "state": st["state"]}  # fmt: skip
    late = lp.get("lateness_us", {})
    if not ran or st["state"] == "fault":
        why = (st.get("fault") or {}).get("message", "")
        raise _Fail(f"the loop did not keep {cfg.loop.rate_hz:g} Hz: state {st['state']} "
                    f"({why}), {lp.get('overruns')} overruns, lateness p99 "
                    f"{late.get('p99', math.nan):.0f} us", "[loop] rate_hz lower, or sched_fifo "
                    "/ cpu_affinity / mlockall (deploy/README.md)", meas)  # fmt: skip
    return (f"{lp.get('periods')} periods at {cfg.loop.rate_hz:g} Hz: lateness p50 "
            f"{late.get('p50', math.nan):.0f} us, p99 {late.get('p99', math.nan):.0f} us, "
            f"{lp.get('overruns')} overruns (limit {cfg.loop.max_consecutive_overruns} in a row)",
            meas)  # fmt: skip


# --- 4, 5, 6 ---------------------------------------------------------------------
@dataclass
class Pulse:
    levels: list[float]  # the staircase's commands [V], positive
    kv_model: float  # the model's velocity per volt [m/s/V]
    x0: float
    dx: dict[str, float] = field(default_factory=dict)  # "+", "-" travel [m]
    v: dict[str, list[float]] = field(default_factory=dict)  # velocity per level [m/s]
    pl: dict[str, float] = field(default_factory=dict)  # mean P_L over the staircase [Pa]
    slope: dict[str, float] = field(default_factory=dict)  # d v / d u, moving levels [m/s/V]
    null_drift: float = math.nan  # [m] over the last rest
    cut: str = ""  # why the staircase was cut short ("" = it was not)

    @property
    def u_p(self) -> float:
        return self.levels[-1] if self.levels else 0.0

    def as_dict(self) -> dict[str, Any]:
        return {"levels_V": self.levels, "velocity_per_volt_model": self.kv_model,
                "x0_m": self.x0, "travel_m": self.dx, "velocity_mps": self.v,
                "mean_PL_Pa": self.pl, "slope_mps_per_V": self.slope,
                "null_drift_m": self.null_drift, "cut_short": self.cut}  # fmt: skip


LEVEL_RATIO = 1.5  # each level of the staircase this much above the one before
V_FIRST = 2.5e-3  # the model's velocity at the first level [m/s]
# A level moves when its velocity is above MOVING of the model's and above V_MOVING:
# slower is a friction's creep (or stick-slip) near a stalled opening, not the valve's flow
MOVING = 0.3
V_MOVING = 3e-3  # [m/s]


def run_pulse(cfg: Config, opt: Options) -> Pulse:
    """The bounded open-loop pulse (module docstring, steps 4-6), as a staircase: levels
    u_k = u_0 LEVEL_RATIO^k of `pulse_s` each, up to the second level that moves (a
    friction or leakage dead zone of unknown width comes first on some axes), then null;
    the same levels negative. The flow gain is the slope dv/du between the two highest
    levels: what a dead zone adds to each level cancels. The valve is nulled and the rig
    closed however it ends."""
    sup, dt = cfg.supervisor, cfg.loop.period
    kv = velocity_max(cfg.nominal, 1.0)
    rig = _open_rig(cfg)
    try:
        drv = _Driver(rig, dt, _realtime(cfg))
        drv.settle(max(sup.startup_grace_s, 20 * dt))
        x0 = float(np.mean([drv.period(0.0, False).x for _ in range(20)]))
        room = min(sup.stroke_max - x0, x0 - sup.stroke_min)
        travel = min(opt.travel_m, 0.5 * room)
        if travel < 0.1e-3:
            raise _Fail(f"x = {x0:.4g} m leaves {room * 1e3:.3g} mm to the stroke's end",
                        "move the axis towards mid-stroke (or [rig] position_offset)")  # fmt: skip
        u_top = min(opt.u_pulse_max, sup.u_max)
        u0 = min(u_top, V_FIRST / kv)
        ladder = [u0 * LEVEL_RATIO**k for k in range(12) if u0 * LEVEL_RATIO**k <= u_top + 1e-12]
        res = Pulse([], kv, x0)
        n_l, n_r = max(6, round(opt.pulse_s / dt)), max(4, round(opt.rest_s / dt))
        rig.on_activate()
        try:
            for sign, key in ((1.0, "+"), (-1.0, "-")):
                levels = ladder if key == "+" else res.levels
                start = drv.period(0.0, False).x
                vs, pls, used = [], [], []
                x_prev, stale, spent = start, 0, False
                k_prev = -1
                for u in levels:
                    ks, xs = [], []  # fresh samples only: a stale one repeats old data
                    for k in range(n_l):
                        m = drv.period(sign * u, True)
                        stale = 0 if m.fresh else stale + 1
                        if stale > sup.max_stale_periods:
                            raise _Fail(f"{stale} stale samples in a row during the pulse",
                                        "the sensors' bus ([rig.options]), then run again")
                        if not m.fresh:
                            continue
                        ks.append(k)
                        xs.append(m.x)
                        pls.append(m.p1 - m.p2)
                        gap = k - k_prev  # periods since the last fresh sample
                        if abs(m.x - x0) > 2.0 * travel:
                            res.cut = (f"moved {abs(m.x - x0) * 1e3:.3g} mm, budget "
                                       f"{2e3 * travel:.3g} mm")  # fmt: skip
                        elif abs(m.x - x_prev) / (gap * dt) > sup.velocity_trip:
                            res.cut = (f"faster than velocity_trip {sup.velocity_trip:g} m/s: "
                                       f"x {x_prev:.6g} -> {m.x:.6g} m in {gap} period(s)")
                        x_prev, k_prev = m.x, k
                        spent = abs(m.x - start) > travel  # stop here: what moved decides
                        if res.cut or spent:
                            break
                    k_prev -= n_l  # in the next level's clock
                    tail = [(kk, xx) for kk, xx in zip(ks, xs, strict=True)
                            if kk >= (2 * n_l) // 5]  # the level's last 60 %  # fmt: skip
                    v = float(np.polyfit([kk * dt for kk, _ in tail], [xx for _, xx in tail],
                                         1)[0]) if len(tail) >= 3 else math.nan  # fmt: skip
                    if math.isfinite(v) or not spent:  # a level cut before its tail: dropped
                        vs.append(v)
                        used.append(u)
                    moving = [abs(w) > max(MOVING * kv * uu, V_MOVING)
                              for w, uu in zip(vs, used, strict=True)]  # fmt: skip
                    if res.cut or spent or (key == "+" and len(moving) >= 2 and all(moving[-2:])):
                        break
                end = drv.period(0.0, False).x  # null
                if key == "+":
                    res.levels = used
                res.v[key] = vs
                res.dx[key] = float(end - start)
                res.pl[key] = float(np.mean(pls)) if pls else math.nan
                # the slope between the two highest levels (the negative staircase's only
                # when it reached the positive's: lower ones may still be in a dead zone)
                same = key == "+" or len(used) == len(res.levels)
                if same and len(vs) >= 2 and math.isfinite(vs[-1] - vs[-2]):
                    res.slope[key] = (vs[-1] - vs[-2]) / (sign * (used[-1] - used[-2]))
                rest = [drv.period(0.0, False).x for _ in range(n_r)]
                res.null_drift = float(rest[-1] - rest[0])
                if res.cut:
                    break
        finally:
            rig.safe_output()
            rig.on_deactivate()
    finally:
        rig.close()
    return res


def check_polarity(cfg: Config, p: Pulse) -> tuple[str, dict[str, Any]]:
    fr = cfg.rig
    meas = p.as_dict()
    dx, pl = p.dx.get("+", math.nan), p.pl.get("+", math.nan)
    text = (f"+{p.u_p:.3g} V (staircase) moved x by {dx * 1e3:+.3f} mm "
            f"(p1 - p2 {pl / 1e6:+.3f} MPa)")  # fmt: skip
    if not (math.isfinite(dx) and math.isfinite(pl)) or abs(dx) < 5e-6:
        raise _Fail(text + ": no motion", "the valve's enable and wiring; [rig.options] "
                    "u_full_scale", meas)  # fmt: skip
    moved_plus, chamber1 = dx > 0.0, pl > 0.0
    if moved_plus and chamber1:
        back = p.dx.get("-", math.nan)
        if not back < 0.0:
            raise _Fail(text + f", but -{p.u_p:.3g} V did not move -x ({back * 1e3:+.3f} mm)",
                        "the valve's null / overlap (one direction does not open)",
                        meas)  # fmt: skip
        return text + f", -{p.u_p:.3g} V {back * 1e3:+.3f} mm: +x, chamber 1 fills", meas
    if not moved_plus and chamber1:
        fix = (f"[rig] position_sign = {-fr.position_sign}  (chamber 1 fills but the reading "
               "falls: the sensor counts the other way)")  # fmt: skip
    elif not moved_plus and not chamber1:
        fix = (f"[rig] valve_polarity = {-fr.valve_polarity}  (a positive command fills "
               "chamber 2: the valve is driven the other way)")  # fmt: skip
    else:
        fix = (f"[rig] chambers_swapped = {'false' if fr.chambers_swapped else 'true'}  (the "
               "axis moved +x but p2 rose: the transducers' channels are exchanged; or both "
               "position_sign and valve_polarity are reversed)")  # fmt: skip
    raise _Fail(text + ": a positive command must move +x and fill chamber 1", fix, meas)


def check_scale(cfg: Config, p: Pulse) -> tuple[str, dict[str, Any]]:
    meas = p.as_dict()
    slopes = [p.slope[k] for k in ("+", "-") if k in p.slope]
    slope = float(np.mean(slopes)) if slopes else math.nan
    ratio = slope / p.kv_model
    meas["ratio_to_model"] = ratio
    text = (f"dv/du {slope * 1e3:.4g} mm/s per V over {len(p.levels)} levels up to "
            f"{p.u_p:.3g} V: {ratio:.3g} x the model's {p.kv_model * 1e3:.4g}")  # fmt: skip
    if p.cut or not (1.0 / FLOW_MARGIN <= ratio <= FLOW_MARGIN):
        why = f" (cut short: {p.cut})" if p.cut else ""
        if not math.isfinite(ratio):
            why += " (fewer than two moving levels)"
        opts = cfg.rig.options
        scale = f"[rig.options] u_full_scale (now {opts['u_full_scale']:g} V) must be the " \
            "valve's full-scale input; " if "u_full_scale" in opts else ""
        ksv = (f"[nominal] Ksv = {cfg.nominal.Ksv * ratio:.4g} (now {cfg.nominal.Ksv:.4g})"
               if math.isfinite(ratio) else "[nominal] Ksv")  # fmt: skip
        raise _Fail(text + why + f", outside [{1 / FLOW_MARGIN:.3g}, {FLOW_MARGIN:g}]",
                    scale + f"if the scale is right: {ksv}, or Ps, A", meas)  # fmt: skip
    return text, meas


def check_null(cfg: Config, p: Pulse) -> tuple[str, dict[str, Any]]:
    meas = p.as_dict()
    travel = max(abs(p.dx.get("+", 0.0)), abs(p.dx.get("-", 0.0)))
    text = f"{p.null_drift * 1e3:+.3f} mm in the rest after the pulse (pulse {travel * 1e3:.3f} mm)"
    if not abs(p.null_drift) <= NULL_DRIFT_SHARE * travel:
        raise _Fail(text + ": the axis kept moving with the valve at null",
                    "the valve's null adjustment (or [rig.options] hold_setpoint_pct)", meas)
    return text, meas


# --- 7 ---------------------------------------------------------------------------
def step_fault(cfg: Config, opt: Options) -> tuple[str, dict[str, Any]]:
    from ehss_rt.service import Service, ServiceError
    from ehss_rt.telemetry import FAULT

    reaction = cfg.supervisor.fault_reaction
    svc = Service(_service_config(cfg, heartbeat_reaction=reaction))
    dt = svc.period
    try:
        svc.start()
    except ServiceError as exc:
        raise _Fail(f"the service did not start: {exc}", "see the message") from None
    meas: dict[str, Any] = {"reaction": reaction}
    try:
        if not svc.wait_periods(20, timeout=10.0):
            raise _Fail("the loop did not run", "step 3")
        try:
            svc.call("activate", timeout=5.0)
        except ServiceError as exc:
            raise _Fail(f"activate refused: {exc}", "see the message") from None
        svc.wait_periods(max(5, round(0.05 / dt)), timeout=10.0)
        seq = svc.telemetry.last()["seq"] + 1  # type: ignore[index]
        svc.call("set_host_watchdog", {"timeout_s": max(0.02, 5 * dt)}, timeout=5.0)
        deadline = time.monotonic() + 10.0
        while svc.status()["state"] != "fault" and time.monotonic() < deadline:
            time.sleep(0.002)
        st = svc.status()
        if st["state"] != "fault":
            raise _Fail(f"no fault latched: state {st['state']}", "the supervisor", meas)
        meas["fault"] = st["fault"]
        svc.wait_periods(max(10, round(0.1 / dt)), timeout=10.0)
        out, _ = svc.telemetry.read(seq, svc.telemetry.capacity)
        after = [i for i, s in enumerate(out["state"]) if s == FAULT]
        u = [out["u"][i] for i in after]
        x = [out["x"][i] for i in after]
        meas.update(periods_in_fault=len(after), u_max_after_V=max(map(abs, u), default=math.nan),
                    x_moved_after_m=(x[-1] - x[0]) if x else math.nan)  # fmt: skip
        try:
            cleared = svc.call("reset", timeout=5.0)
        except ServiceError as exc:
            raise _Fail(f"reset refused: {exc}", "see the message", meas) from None
        meas["reset"] = cleared
    finally:
        svc.stop()
    if not after:
        raise _Fail("no period in fault recorded", "the supervisor", meas)
    u_after, x_after = meas["u_max_after_V"], meas["x_moved_after_m"]
    if reaction == "null" and u_after != 0.0:
        raise _Fail(f"the valve was not null after the trip: |u| up to {u_after:.3g} V",
                    "[supervisor] fault_reaction", meas)  # fmt: skip
    if abs(x_after) > 1e-3:
        raise _Fail(f"the axis moved {x_after * 1e3:.3g} mm after the trip",
                    "the valve's fail-safe / null ([rig.options] fault_reaction)",
                    meas)  # fmt: skip
    if meas["reset"].get("state") != "inactive":
        raise _Fail(f"reset left the service {meas['reset']}", "see the message", meas)
    code = (meas["fault"] or {}).get("code", "?")
    return (f"trip ({code}) latched; valve {reaction} for {len(after)} periods "
            f"(|u| <= {u_after:.3g} V, axis {x_after * 1e3:+.3f} mm); reset cleared it",
            meas)  # fmt: skip


# --- the procedure ---------------------------------------------------------------
def run_checks(cfg: Config, user: dict[str, Any] | None = None, opt: Options | None = None,
               log: Callable[[Step], None] | None = None) -> list[Step]:  # fmt: skip
    """Every step in order; the first failure stops the procedure (module docstring)."""
    opt = opt or Options()
    steps = [Step(i + 1, name) for i, name in enumerate(STEPS)]
    pulse: list[Pulse] = []

    def pulse_once() -> Pulse:
        if not pulse:
            pulse.append(run_pulse(cfg, opt))
        return pulse[0]

    runners: list[Callable[[], tuple[str, dict[str, Any]]]] = [
        lambda: step_config(cfg, user),
        lambda: step_sensors(cfg, opt),
        lambda: step_timing(cfg, opt),
        lambda: check_polarity(cfg, pulse_once()),
        lambda: check_scale(cfg, pulse_once()),
        lambda: check_null(cfg, pulse_once()),
        lambda: step_fault(cfg, opt),
    ]
    for step, runner in zip(steps, runners, strict=True):
        try:
            step.summary, step.measured = runner()
            step.status = SKIP if step.measured.get("skipped") else PASS
        except _Fail as f:
            step.status, step.summary, step.fix = FAIL, f.summary, f.fix
            step.measured = f.measured
        except RigError as exc:
            step.status, step.summary = FAIL, f"rig error: {exc}"
            step.fix = "the bus, the devices and [rig.options]"
        if log:
            log(step)
        if step.status == FAIL:
            break
    return steps


def format_step(s: Step) -> str:
    head = f"{s.n}. {s.name} ".ljust(22, ".") + f" {s.status}"
    lines = [head + (f"  {s.summary}" if s.summary else "")]
    if s.fix:
        lines.append(f"   fix: {s.fix}")
    return "\n".join(lines)


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


def run(args: argparse.Namespace) -> int:
    from ehss_rt.config import load_config, read_toml
    from ehss_rt.controllers.tuned import merge_fragment

    path = Path(args.config)
    cfg = load_config(path)  # ConfigError: exit 2 naming the key (cli.main)
    user = merge_fragment(read_toml(path), path)
    opt = Options(travel_m=args.travel_mm * 1e-3, pulse_s=args.pulse_s, timing_s=args.timing_s,
                  u_pulse_max=args.pulse_max_v)

    def show(s: Step) -> None:
        print(format_step(s), file=sys.stderr if args.json else sys.stdout, flush=True)

    steps = run_checks(cfg, user, opt, log=show)
    for s in steps:
        if s.status == "NOT RUN":
            show(s)
    failed = [s for s in steps if s.status == FAIL]
    verdict = (f"step {failed[0].n} ({failed[0].name}) failed: fix it and run the check again"
               if failed else "every step passed: the rig may close the loop")  # fmt: skip
    if args.json:
        print(json.dumps(_clean({"config": str(path), "passed": not failed,
                                 "steps": [s.as_dict() for s in steps]})))  # fmt: skip
    print(f"ehss-rt commission check: {verdict}", file=sys.stderr)
    return 1 if failed else 0
