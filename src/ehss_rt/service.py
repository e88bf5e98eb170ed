"""The controller service: config -> rig + estimator + controller + reference +
supervisor + loop, the loop on its own thread, everything else off it.

Commands (ehss_rt.service_ops, mixed in) come in through `call()`, which validates and
builds anything heavy (a controller, a trajectory, gains, setpoints) on the CALLER's
thread, then puts a small request on a deque that the loop drains without blocking at
the end of each period; the loop applies it (a swap) and answers through the request's
event. Telemetry goes out through the preallocated TelemetryRing. Nothing raises out of
the loop: every period is wrapped, and an exception there is a latched fault with the
safe output applied.

One period (DESIGN.md "One period, as the data flows"):
  lateness stamp (loop) -> rig.read -> supervisor check -> estimator (x2; x3 = (p1-p2) A)
  -> reference -> controller -> supervisor limit / safe output -> rig.write
  -> one telemetry sample -> poll the command queue.
"""

from __future__ import annotations

import collections
import math
import threading
import time
from typing import Any

from pydantic import BaseModel, ValidationError

from ehss_rt.config import Config, ConfigError
from ehss_rt.controllers import make_controller
from ehss_rt.controllers.base import Controller
from ehss_rt.estimator import StateEstimator
from ehss_rt.loop import FixedRateLoop, Histogram
from ehss_rt.reference.stream import StreamReference
from ehss_rt.rig import Command, Measurement, Rig, load_backend
from ehss_rt.service_ops import (
    OPS,
    REF_HOLD,
    REF_MODE_NAMES,
    REF_STREAM,
    REF_TRAJ,
    ServiceCommands,
    ServiceError,
    _Request,
    _Trajectory,
)
from ehss_rt.signals import RefSample, State
from ehss_rt.supervisor import (
    F_CONTROLLER,
    F_HEARTBEAT,
    F_INTERNAL,
    F_OVERRUNS,
    F_RIG_READ,
    F_RIG_WRITE,
    F_VELOCITY,
    Supervisor,
)
from ehss_rt.telemetry import (
    ACTIVE,
    CONTROLLER_INDEX,
    FAULT,
    FAULT_CODES,
    INACTIVE,
    SHUTDOWN,
    STATE_NAMES,
    UNCONFIGURED,
    TelemetryRing,
)


class Service(ServiceCommands):
    """The 1 kHz service (module docstring); commands: ehss_rt.service_ops."""

    def __init__(self, config: Config, rig: Rig | None = None) -> None:
        self.config = config
        self.period = dt = config.loop.period
        if rig is None:
            try:
                cls = load_backend(config.rig.backend)
            except ValueError as exc:
                raise ConfigError(str(exc)) from None
            rig = cls.from_config(config)
        self.rig = rig
        self._A = config.nominal.A  # x3 = (p1 - p2) A, nominal piston area
        self.sup = Supervisor(config.supervisor, dt)
        self.telemetry = TelemetryRing()
        self.estimator = StateEstimator(config.nominal, dt, config.controller.observer_bandwidth)
        name = config.controller.name
        try:
            self._ctrl: Controller = make_controller(name, config, dt)
        except (ValueError, ValidationError) as exc:
            raise ConfigError(f"controller.name: {exc}") from None
        self._ctrl_name = name
        self._ctrl_idx = CONTROLLER_INDEX.get(name, -1)
        self._hold_idx = CONTROLLER_INDEX["hold"]
        self._gains: dict[str, BaseModel] = {}  # set_gains for controllers not active
        # per-period records, reused every period (no allocation on the hot path)
        self._m = Measurement()
        self._s = State()
        self._r = RefSample()
        self._cmd = Command()
        self._x_good = 0.0  # last good measured position (hold target)
        # bumpless transfer: after a switch the previous controller keeps running for a
        # while and the command fades from its output to the new one's,
        # u = w u_old + (1 - w) u_new, w = exp(-t / bumpless_tau_s) (see _pipeline)
        tau = config.supervisor.bumpless_tau_s
        self._old: Controller | None = None
        self._fade = 0.0  # w, the old controller's weight
        self._bump_arm = False
        self._bump_decay = math.exp(-dt / tau) if tau > 0.0 else 0.0
        self._est_ready = False
        self._v_meas = 0.0  # dx/dt from consecutive samples and their rig timestamps
        self._t_prev = 0.0
        # reference state (loop thread)
        self._ref_mode = REF_HOLD
        self._hold_x = 0.0
        self._traj: _Trajectory | None = None  # the running trajectory
        self._loaded: _Trajectory | None = None  # loaded, not started
        self._traj_t0 = 0.0
        self._stream = StreamReference()
        self._stream_t0 = 0.0
        # loop and command queue
        self._loop = FixedRateLoop(config.loop, self._period, self._on_overruns)
        self._queue: collections.deque[_Request] = collections.deque()
        self._lock = threading.Lock()  # serialises callers (stream producer, builds)
        self._thread: threading.Thread | None = None
        self._started = False
        self._stopped = False
        self._k = 0
        self._t = 0.0
        self.plant_us = Histogram()
        self._plant_attr = hasattr(rig, "plant_s")
        self.commands_applied = 0
        self.commands_refused = 0
        self.rig_errors = 0  # rig I/O errors after the fault already latched
        self.loop_error: str | None = None
        self._final: dict | None = None
        if config.supervisor.host_heartbeat_timeout_s > 0.0:
            self.sup.hb_timeout = config.supervisor.host_heartbeat_timeout_s

    # ================================================================ lifecycle ====
    def start(self) -> None:
        """rig.open(), loop thread started; returns once the loop runs (state inactive)."""
        if self._started:
            raise ServiceError("already_started", "the service is already running")
        try:
            self.rig.open()
        except Exception as exc:
            raise ServiceError("rig_open", f"{type(exc).__name__}: {exc}") from None
        self._started = True
        self.sup.state = INACTIVE
        self._thread = threading.Thread(target=self._thread_main, name="ehss-rt-loop", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 5.0
        while self._k == 0 and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.001)

    def _thread_main(self) -> None:
        try:
            self._loop.run()
        except BaseException as exc:  # the loop itself failed: leave the valve safe
            self.loop_error = f"{type(exc).__name__}: {exc}"
        finally:
            try:
                self.rig.safe_output()
            except Exception as exc:
                self.loop_error = self.loop_error or f"safe_output: {exc}"

    def stop(self) -> dict:
        """Valve null, loop joined, rig closed; returns the final statistics."""
        if self._final is not None:
            return self._final
        self._stopped = True
        self._loop.stop()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        try:
            self.rig.safe_output()
        except Exception as exc:
            self.loop_error = self.loop_error or f"safe_output: {exc}"
        try:
            self.rig.close()
        except Exception as exc:
            self.loop_error = self.loop_error or f"close: {exc}"
        self.sup.state = SHUTDOWN
        # answer whatever is still queued
        while self._queue:
            req = self._queue.popleft()
            req.error = ServiceError("not_running", "the service stopped")
            req.event.set()
        self._final = {"status": self.status(), "health": self.health()}
        return self._final

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive() and self._loop.running

    def wait_periods(self, n: int, timeout: float = 10.0) -> bool:
        """Block until the loop has run n more periods (tests, CLI)."""
        target = self._k + n
        deadline = time.monotonic() + timeout
        while self._k < target:
            if not self.running or time.monotonic() > deadline:
                return False
            time.sleep(0.0005)
        return True

    # ================================================================ the period ===
    def _on_overruns(self, k: int, n: int) -> None:
        self._trip(
            F_OVERRUNS,
            f"{n} consecutive overruns (max_consecutive_overruns="
            f"{self.config.loop.max_consecutive_overruns}, period {self.period * 1e3:g} ms)",
            k,
        )

    def _trip(self, code: int, message: str, k: int) -> None:
        sup = self.sup
        if sup.trip(code, message, k, self._t, self._x_good) and not sup.holding:
            try:
                self.rig.safe_output()
            except Exception:
                self.rig_errors += 1

    def _period(self, k: int, t: float, lat_us: float) -> float:
        wake = time.perf_counter()
        self._k = k
        self._t = t
        try:
            comp = self._pipeline(k, t, wake)
        except Exception as exc:  # nothing raises out of the loop
            self._trip(F_INTERNAL, f"{type(exc).__name__}: {exc}", k)
            comp = (time.perf_counter() - wake) * 1e6
            try:
                self._cmd.u = 0.0
                self._cmd.enable = False
                self.rig.write(self._cmd)
            except Exception:
                self.rig_errors += 1
        try:
            self._publish(t, lat_us, comp)
            if self._queue:
                self._drain()
        except Exception as exc:
            self._trip(F_INTERNAL, f"{type(exc).__name__}: {exc}", k)
        self._k = k + 1
        return comp

    def _pipeline(self, k: int, t: float, wake: float) -> float:
        sup, rig, s, r, m = self.sup, self.rig, self._s, self._r, self._m
        # --- read and check
        ok = True
        try:
            m.copy_from(rig.read())
        except Exception as exc:
            ok = False
            self._trip(F_RIG_READ, f"rig.read raised {type(exc).__name__}: {exc}", k)
        if ok:
            code = sup.check(m)
            if code:
                ok = False
                self._trip(code, sup.describe(code, m), k)
        # --- estimator: x1 measured, x2 estimated, x3 = (p1 - p2) A
        if ok:
            x3 = (m.p1 - m.p2) * self._A
            if self._est_ready:
                self.estimator.update(m.x, x3, s)
                # measured velocity over the rig's own timestamps, for the velocity trip:
                # unlike the estimate (fixed dt), it stays right across a late period
                dtm = m.t - self._t_prev
                if dtm > 0.0:
                    self._v_meas = (m.x - self._x_good) / dtm
                    self._t_prev = m.t
            else:
                self.estimator.reset(m.x, x3)
                self.estimator.update(m.x, x3, s)
                self._est_ready = True
                self._v_meas = 0.0
                self._t_prev = m.t
            self._x_good = m.x
        else:
            self._est_ready = False  # restart the estimator from the next good sample
        state = sup.state
        # --- host watchdog
        if state == ACTIVE and sup.hb_timeout > 0.0 and sup.heartbeat_expired(t):
            self._trip(
                F_HEARTBEAT,
                f"no host heartbeat for {t - sup.hb_last:.3f} s (timeout {sup.hb_timeout} s)",
                k,
            )
            state = sup.state
        if state == ACTIVE and ok and abs(self._v_meas) > sup.cfg.velocity_trip:
            self._trip(
                F_VELOCITY,
                f"measured velocity {self._v_meas:.4g} m/s beyond velocity_trip "
                f"{sup.cfg.velocity_trip} m/s",
                k,
            )
            state = sup.state
        # --- reference and controller
        enable = False
        u = 0.0
        if state == ACTIVE:
            self._sample_reference(t, r)
            if self._bump_arm:  # first period of a newly selected controller
                # reset on THIS period's state and reference, so that its initial
                # conditions (x2c(0) = x2d(0), x_hat(0) = x, ...) hold at its first step
                self._bump_arm = False
                self._ctrl.reset(s, r, sup.u_last)
                self._fade = 1.0 if self._old is not None else 0.0
            u = self._ctrl.step(s, r)
            old = self._old
            if old is not None:
                # Fade from the old law: a new law's own first periods are not smooth
                # (its DSC filters start from x2c(0) = x2d(0), x3c(0) = x3d(0) with zero
                # derivative, and reach the moving x2d', x3d' only after a few alpha;
                # /alpha3 makes that a volts-large step at its second period), so a
                # fixed offset taken at its first period cannot hide it; a fade can.
                uo = old.step(s, r)
                if old.nonfinite or uo - uo != 0.0:
                    self._old = None  # the old law failed: hand over at once
                else:
                    w = self._fade
                    u += w * (uo - u)
                    w *= self._bump_decay
                    self._fade = w
                    if w < 1e-4:
                        self._old = None
            if self._ctrl.nonfinite or u - u != 0.0:
                self._trip(
                    F_CONTROLLER,
                    f"controller {self._ctrl_name!r} produced a non-finite command "
                    f"(x1={s.x1:.6g}, x2={s.x2:.6g}, x3={s.x3:.6g}, xd={r.xd:.6g})",
                    k,
                )
                state = sup.state
            else:
                enable = True
        if state == FAULT:
            if sup.holding and ok:
                r.xd, r.xd1, r.xd2, r.xd3 = sup.x_hold, 0.0, 0.0, 0.0
                u = sup.hold_u(s.x1, s.x2)
                enable = True
            elif sup.holding:  # a hold needs a good measurement: degrade to null
                sup.holding = False
                try:
                    rig.safe_output()
                except Exception:
                    self.rig_errors += 1
        # --- limit and write
        cmd = self._cmd
        if enable:
            u = sup.limit(u)
        else:
            u = 0.0
            sup.u_last = 0.0
        cmd.u = u
        cmd.enable = enable
        cmd.seq = k
        try:
            rig.write(cmd)
        except Exception as exc:
            if sup.state == FAULT:
                self.rig_errors += 1
            self._trip(F_RIG_WRITE, f"rig.write raised {type(exc).__name__}: {exc}", k)
            cmd.u = 0.0
            cmd.enable = False
            sup.u_last = 0.0
        end = time.perf_counter()
        if self._plant_attr:
            plant_us = rig.plant_s * 1e6  # type: ignore[attr-defined]
            self.plant_us.add(plant_us)
            return (end - wake) * 1e6 - plant_us
        return (end - wake) * 1e6

    def _sample_reference(self, t: float, r: RefSample) -> None:
        mode = self._ref_mode
        if mode == REF_TRAJ:
            tr = self._traj
            tt = t - self._traj_t0
            if tr.duration is not None and tt >= tr.duration:  # type: ignore[union-attr]
                tr.ref.sample(tr.duration, r)  # type: ignore[union-attr]
                self._to_hold(r.xd)
            else:
                tr.ref.sample(tt, r)  # type: ignore[union-attr]
                return
        elif mode == REF_STREAM:
            self._stream.sample(t - self._stream_t0, r)
            return
        r.xd = self._hold_x
        r.xd1 = r.xd2 = r.xd3 = 0.0

    def _to_hold(self, x: float) -> None:
        if self._ref_mode == REF_STREAM:
            self._stream.clear()
        self._ref_mode = REF_HOLD
        self._hold_x = x
        self._traj = None

    def _publish(self, t: float, lat_us: float, comp_us: float) -> None:
        sup, m, cmd = self.sup, self._m, self._cmd
        state = sup.state
        if cmd.enable:
            ref = self._r.xd
            e = m.x - ref
        else:
            ref = m.x
            e = 0.0
        self.telemetry.write(
            t,
            state,
            ref,
            m.x,
            m.p1,
            m.p2,
            cmd.u,
            e,
            self._hold_idx if state == FAULT and sup.holding else self._ctrl_idx,
            lat_us,
            comp_us,
            sup.fault_code,
        )

    # ================================================================ read-outs ====
    def _fault_text(self) -> str:
        f = self.sup.fault_dict()
        return "none" if f is None else f"{f['code']} at period {f['period']}: {f['message']}"

    def status(self) -> dict:
        sup = self.sup
        mode = self._ref_mode
        traj = self._traj
        ref: dict[str, Any] = {"mode": REF_MODE_NAMES[mode]}
        if mode == REF_HOLD:
            ref["hold_x"] = self._hold_x
        elif mode == REF_TRAJ and traj is not None:
            ref.update(name=traj.name, t=self._t - self._traj_t0, duration=traj.duration)
        elif mode == REF_STREAM:
            st = self._stream
            ref.update(
                t=self._t - self._stream_t0,
                buffered=st.buffered,
                t_end=st.t_end,
                underruns=st.underruns,
                underrun=st.in_underrun,
            )
        loaded = self._loaded
        return {
            "state": STATE_NAMES[sup.state],
            "fault": sup.fault_dict(),
            "controller": self._ctrl_name,
            "reference": ref,
            "trajectory": None
            if loaded is None
            else {
                "name": loaded.name,
                "duration": loaded.duration,
                "active": mode == REF_TRAJ and traj is not None and traj.base is loaded,
            },
            "t": self._t,
            "seq": self.telemetry.head,
            "x": self._m.x,
            "u": self._cmd.u,
            "host_watchdog": {
                "timeout_s": sup.hb_timeout or None,
                "last_heartbeat_age_s": (self._t - sup.hb_last) if sup.hb_timeout else None,
            },
        }

    def health(self) -> dict:
        sup, lp = self.sup, self._loop
        stats = lp.stats()
        try:
            rig_stats = self.rig.stats()
        except Exception as exc:
            rig_stats = {"error": str(exc)}
        return {
            "loop": stats,
            "overruns": lp.overruns,
            "faults": sup.faults,
            "fault_counts": {FAULT_CODES[i]: n for i, n in enumerate(sup.fault_counts) if n and i},
            "suppressed_faults": sup.suppressed,
            "plant_us": self.plant_us.summary((50.0, 99.0)) if self._plant_attr else None,
            "commands": {"applied": self.commands_applied, "refused": self.commands_refused},
            "rig_errors": self.rig_errors,
            "loop_error": self.loop_error,
            "stream": {"underruns": self._stream.underruns, "played": self._stream.played},
            "rig": rig_stats,
            "state": STATE_NAMES[sup.state]
            if self._started or sup.state != UNCONFIGURED
            else "unconfigured",
        }


__all__ = ["OPS", "Service", "ServiceError"]
