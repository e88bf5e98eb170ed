"""The controller service: config -> rig + estimator + controller + reference +
supervisor + loop, the loop on its own thread, everything else off it.

Commands come in through `call()`, which validates and builds anything heavy (a
controller, a trajectory, gains, setpoints) on the CALLER's thread, then puts a small
request on a deque that the loop drains without blocking at the end of each period; the
loop applies it (a swap) and answers through the request's event. Telemetry goes out
through the preallocated TelemetryRing. Nothing raises out of the loop: every period is
wrapped, and an exception there is a latched fault with the safe output applied.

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
from ehss_rt.controllers import gains_model, make_controller
from ehss_rt.controllers.base import Controller
from ehss_rt.estimator import StateEstimator
from ehss_rt.loop import FixedRateLoop, Histogram
from ehss_rt.reference import build_reference
from ehss_rt.reference.base import Reference
from ehss_rt.reference.stream import StreamError, StreamReference
from ehss_rt.rig import Command, Measurement, Rig, load_backend
from ehss_rt.service_approach import plan_approach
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

OPS = (
    "activate",
    "deactivate",
    "select_controller",
    "set_gains",
    "load_trajectory",
    "start",
    "stop",
    "hold",
    "stream_setpoints",
    "reset",
    "heartbeat",
    "set_host_watchdog",
    "status",
    "health",
)

# reference modes
REF_HOLD, REF_TRAJ, REF_STREAM = 0, 1, 2
REF_MODE_NAMES = ("hold", "trajectory", "stream")

# horizon over which a trajectory without a duration is checked against the limits
CHECK_HORIZON_S = 30.0
COMMANDS_PER_PERIOD = 4


class ServiceError(Exception):
    """A refused call: `code` (machine-readable) and `message` (what was wrong)."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


class _Request:
    __slots__ = ("args", "cancelled", "done", "error", "event", "op", "prepared", "result")

    def __init__(self, op: str, args: dict, prepared: Any) -> None:
        self.op = op
        self.args = args
        self.prepared = prepared
        self.result: dict | None = None
        self.error: ServiceError | None = None
        self.event = threading.Event()
        self.cancelled = False
        self.done = False


class _Trajectory:
    """A validated trajectory waiting to be started (built on the caller's thread).
    x0: its x1d(0); approach: the load asked for an approach move; base: the loaded
    trajectory an approach was prepended to (else itself); approach_s: that move's length."""

    __slots__ = ("approach", "approach_s", "base", "bounds", "duration", "name", "ref", "spec",
                 "x0")

    def __init__(
        self,
        ref: Reference,
        duration: float | None,
        spec: dict,
        bounds: tuple,
        approach: bool = False,
        base: _Trajectory | None = None,
        approach_s: float = 0.0,
    ) -> None:
        self.ref = ref
        self.duration = duration
        self.spec = spec
        self.name = str(spec.get("name", getattr(ref, "name", "?")))
        self.bounds = bounds
        self.approach = approach
        self.base = self if base is None else base
        self.approach_s = approach_s
        r0 = RefSample()
        ref.sample(0.0, r0)
        self.x0 = r0.xd


class Service:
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

    # ================================================================ commands =====
    def call(self, op: str, args: dict | None = None, timeout: float = 1.0) -> dict:
        """Thread-safe; validation and builds here, the swap on the loop thread."""
        if op not in OPS:
            raise ServiceError("unknown_op", f"unknown operation {op!r}; known: {list(OPS)}")
        if args is None:
            args = {}
        if not isinstance(args, dict):
            raise ServiceError("bad_args", f"{op}: args must be a mapping")
        if op == "status":
            return self.status()
        if op == "health":
            return self.health()
        if not self.running:
            raise ServiceError("not_running", "the service loop is not running")
        with self._lock:
            prepared = self._prepare(op, args)
            req = _Request(op, args, prepared)
            self._queue.append(req)
        if not req.event.wait(timeout):
            req.cancelled = True
            if not req.done:
                raise ServiceError("timeout", f"{op}: the loop did not answer within {timeout} s")
        if req.error is not None:
            raise req.error
        return req.result or {}

    def _prepare(self, op: str, a: dict) -> Any:
        """Caller's thread: everything that may be slow or may fail on bad input."""
        cfg = self.config
        sc = cfg.supervisor
        if op == "select_controller":
            name = a.get("name")
            if not isinstance(name, str):
                raise ServiceError("bad_args", "select_controller: 'name' (str) is required")
            try:
                ctrl = make_controller(name, cfg, self.period)
            except (ValueError, ValidationError) as exc:
                raise ServiceError("unknown_controller", str(exc)) from None
            if name in self._gains and hasattr(ctrl, "set_gains"):
                ctrl.set_gains(self._gains[name])
            return (name, ctrl)
        if op == "set_gains":
            name = a.get("controller", self._ctrl_name)
            gains = a.get("gains")
            if not isinstance(name, str) or not isinstance(gains, dict):
                raise ServiceError(
                    "bad_args", "set_gains: 'controller' (str) and 'gains' (mapping) required"
                )
            try:
                model = gains_model(name)
            except ValueError as exc:
                raise ServiceError("unknown_controller", str(exc)) from None
            base = self._gains.get(name)
            if base is None:
                base = self._ctrl.gains if name == self._ctrl_name else None  # type: ignore[attr-defined]
            try:
                merged = model.model_validate({**(base.model_dump() if base else {}), **gains})
            except ValidationError as exc:
                err = exc.errors()[0]
                key = ".".join(str(p) for p in err["loc"])
                raise ServiceError("bad_gains", f"{name}.{key}: {err['msg']}") from None
            return (name, merged)
        if op == "load_trajectory":
            return self._prepare_trajectory(a)
        if op == "start":
            return self._prepare_approach(a)
        if op == "stream_setpoints":
            x_from = None
            if self._ref_mode != REF_STREAM:
                last = self.telemetry.last()
                x_from = self._hold_x if last is None else last["ref"]
            try:
                pts = self._stream.validate(
                    a.get("points"), sc.stroke_min, sc.stroke_max, sc.velocity_max, x_from
                )
            except StreamError as exc:
                code = "stream_full" if str(exc).startswith("stream_full") else "trajectory_limits"
                if "not after" in str(exc) or "expected" in str(exc) or "not numbers" in str(exc):
                    code = "bad_args"
                raise ServiceError(code, str(exc)) from None
            if self.sup.state != ACTIVE:
                raise ServiceError("not_active", "stream_setpoints: activate first")
            self._stream.append(pts)  # published to the loop (SPSC ring)
            return len(pts)
        if op == "set_host_watchdog":
            to = a.get("timeout_s")
            if to is not None and (
                not isinstance(to, int | float) or not math.isfinite(to) or not 0 < to <= 3600
            ):
                raise ServiceError("bad_args", "set_host_watchdog: timeout_s in (0, 3600] or None")
            return None if to is None else float(to)
        return None

    def _prepare_approach(self, a: dict) -> _Trajectory | None:
        """start: the approach move, if asked for (here or at load_trajectory), planned
        from the measured position now; the loop re-checks that the axis is still there."""
        approach = a.get("approach", False)
        if not isinstance(approach, bool):
            raise ServiceError("bad_args", "start: 'approach' must be true or false")
        base = self._loaded
        if base is None or not (approach or base.approach):
            return None
        sc = self.config.supervisor
        x_a = self._s.x1
        try:
            ap = plan_approach(base.ref, x_a, sc.velocity_max, sc.accel_max)
        except ValueError as exc:
            raise ServiceError("trajectory_limits", str(exc)) from None
        lo, hi, vmax, amax = ap.approach_bounds()
        if lo < sc.stroke_min or hi > sc.stroke_max:
            raise ServiceError(
                "trajectory_limits",
                f"stroke: the approach from {x_a:.6g} m spans [{lo:.6g}, {hi:.6g}] m, limits "
                f"[{sc.stroke_min}, {sc.stroke_max}] m (supervisor.stroke_min/stroke_max)",
            )
        blo, bhi, bv, ba = base.bounds
        return _Trajectory(
            ap,
            None if base.duration is None else base.duration + ap.T,
            base.spec,
            (min(lo, blo), max(hi, bhi), max(vmax, bv), max(amax, ba)),
            base=base,
            approach_s=ap.T,
        )

    def _check_start(self, op: str, x0: float, x1: float) -> None:
        """Refuse a trajectory whose x1d(0) is farther than start_tolerance_m from the axis:
        started as is, it would be a position step limited only by |u| and slew."""
        tol = self.config.supervisor.start_tolerance_m
        d = abs(x0 - x1)
        if not d <= tol:
            raise ServiceError(
                "trajectory_start",
                f"{op}: the trajectory starts at x1d(0) = {x0:.6g} m, {d * 1e3:.3f} mm from "
                f"the axis at {x1:.6g} m; tolerance {tol * 1e3:g} mm "
                "(supervisor.start_tolerance_m): move there first or ask for an approach "
                "move (approach: true)",
            )

    def _prepare_trajectory(self, a: dict) -> _Trajectory:
        sc = self.config.supervisor
        approach = a.get("approach", False)
        if not isinstance(approach, bool):
            raise ServiceError("bad_args", "load_trajectory: 'approach' must be true or false")
        spec = a.get("spec")
        if not isinstance(spec, dict):
            raise ServiceError("bad_trajectory", "load_trajectory: 'spec' (mapping) is required")
        try:
            ref = build_reference(spec)
        except (ValueError, TypeError, ValidationError) as exc:
            raise ServiceError("bad_trajectory", str(exc)) from None
        duration = a.get("duration")
        if duration is not None and (
            not isinstance(duration, int | float) or not math.isfinite(duration) or duration <= 0
        ):
            raise ServiceError("bad_trajectory", "load_trajectory: duration must be > 0 s")
        if duration is None and getattr(ref, "duration", None) is not None:
            # a finite trajectory (waypoints) ends after its start offset plus its length
            duration = float(getattr(ref, "t0", 0.0)) + float(ref.duration)  # type: ignore[attr-defined]
        horizon = float(duration) if duration is not None else CHECK_HORIZON_S
        try:
            lo, hi, vmax, amax = ref.bounds(horizon)
        except Exception as exc:
            raise ServiceError("bad_trajectory", f"bounds: {exc}") from None
        if not all(math.isfinite(v) for v in (lo, hi, vmax, amax)):
            raise ServiceError("trajectory_limits", "trajectory is not finite")
        if lo < sc.stroke_min or hi > sc.stroke_max:
            raise ServiceError(
                "trajectory_limits",
                f"stroke: trajectory spans [{lo:.6g}, {hi:.6g}] m, limits "
                f"[{sc.stroke_min}, {sc.stroke_max}] m (supervisor.stroke_min/stroke_max)",
            )
        if vmax > sc.velocity_max:
            raise ServiceError(
                "trajectory_limits",
                f"velocity: trajectory reaches {vmax:.4g} m/s, limit {sc.velocity_max} m/s "
                "(supervisor.velocity_max)",
            )
        if amax > sc.accel_max:
            raise ServiceError(
                "trajectory_limits",
                f"acceleration: trajectory reaches {amax:.4g} m/s^2, limit {sc.accel_max} "
                "m/s^2 (supervisor.accel_max)",
            )
        return _Trajectory(
            ref, None if duration is None else float(duration), spec, (lo, hi, vmax, amax),
            approach=approach,
        )

    def _drain(self) -> None:
        q = self._queue
        for _ in range(COMMANDS_PER_PERIOD):
            if not q:
                return
            req = q.popleft()
            if req.cancelled:
                continue
            try:
                req.result = self._apply(req.op, req.args, req.prepared)
                self.commands_applied += 1
            except ServiceError as exc:
                req.error = exc
                self.commands_refused += 1
            except Exception as exc:
                req.error = ServiceError("internal", f"{type(exc).__name__}: {exc}")
                self.commands_refused += 1
            req.done = True
            req.event.set()

    def _apply(self, op: str, a: dict, prep: Any) -> dict:
        """Loop thread: apply a prepared request (small, bounded work)."""
        sup = self.sup
        state = sup.state
        s, r = self._s, self._r
        if op == "activate":
            if state == FAULT:
                raise ServiceError("faulted", f"latched fault {self._fault_text()}: reset first")
            if state == ACTIVE:
                return {"state": "active"}
            if not self._est_ready:
                raise ServiceError("no_measurement", "no good measurement to start from")
            self._to_hold(s.x1)
            self._sample_reference(self._t, r)
            self._ctrl.reset(s, r, 0.0)  # bumpless from the valve at null
            sup.u_last = 0.0
            self._old, self._bump_arm = None, False
            sup.hb_last = self._t
            sup.state = ACTIVE
            return {"state": "active", "hold_x": self._hold_x}
        if op == "deactivate":
            if state == ACTIVE:
                sup.state = INACTIVE
                self._old = None
                self._to_hold(s.x1)
                sup.u_last = 0.0
                self.rig.safe_output()  # valve null now, never the last command
            return {"state": STATE_NAMES[sup.state]}
        if op == "reset":
            if state == FAULT:
                was = self._fault_text()
                sup.clear()
                self._to_hold(s.x1)
                return {"state": "inactive", "cleared": was}
            return {"state": STATE_NAMES[state]}
        if op == "select_controller":
            name, ctrl = prep
            # bumpless: reset from the state and the command applied, in the next period
            # (the one it first steps in), then fade from the current law (see _pipeline)
            fade = state == ACTIVE and self._bump_decay > 0.0
            self._old = self._ctrl if fade else None
            self._ctrl, self._ctrl_name = ctrl, name
            self._ctrl_idx = CONTROLLER_INDEX.get(name, -1)
            self._bump_arm = state == ACTIVE
            return {"controller": name}
        if op == "set_gains":
            name, gains = prep
            self._gains[name] = gains
            if name == self._ctrl_name:
                self._ctrl.set_gains(gains)  # type: ignore[attr-defined]
            return {
                "controller": name,
                "gains": gains.model_dump(),
                "applied": name == self._ctrl_name,
            }
        if op == "load_trajectory":
            if state == ACTIVE and not prep.approach:
                self._check_start("load_trajectory", prep.x0, s.x1)
            self._loaded = prep
            lo, hi, vmax, amax = prep.bounds
            return {
                "name": prep.name,
                "duration": prep.duration,
                "bounds": {"x_min": lo, "x_max": hi, "v_max": vmax, "a_max": amax},
            }
        if op == "start":
            if state != ACTIVE:
                raise ServiceError("not_active", f"start: state is {STATE_NAMES[state]}")
            loaded = self._loaded
            if loaded is None:
                raise ServiceError("no_trajectory", "start: load a trajectory first")
            if prep is None:
                traj = loaded
                self._check_start("start", loaded.x0, s.x1)
            else:
                if prep.base is not loaded:
                    raise ServiceError("bad_args", "start: another trajectory was loaded "
                                       "while the approach was planned; send start again")
                traj = prep
                self._check_start("start (approach planned from here)", prep.x0, s.x1)
            if self._ref_mode == REF_STREAM:
                self._stream.clear()
            self._traj = traj
            self._traj_t0 = self._t
            self._ref_mode = REF_TRAJ
            return {"name": traj.name, "t0": self._t, "duration": traj.duration,
                    "approach_s": traj.approach_s}
        if op == "stop":
            if self._ref_mode != REF_HOLD:
                self._sample_reference(self._t, r)
                self._to_hold(r.xd)
            return {"hold_x": self._hold_x}
        if op == "hold":
            if state != ACTIVE:
                raise ServiceError("not_active", f"hold: state is {STATE_NAMES[state]}")
            self._to_hold(s.x1)
            return {"hold_x": self._hold_x}
        if op == "stream_setpoints":
            if state != ACTIVE:
                self._stream.clear()
                raise ServiceError("not_active", f"stream_setpoints: state is {STATE_NAMES[state]}")
            if self._ref_mode != REF_STREAM:
                self._sample_reference(self._t, r)
                self._stream.start(r.xd)
                self._stream_t0 = self._t
                self._ref_mode = REF_STREAM
                self._traj = None
            st = self._stream
            return {
                "accepted": prep,
                "buffered": st.buffered,
                "t_end": st.t_end,
                "t": self._t - self._stream_t0,
            }
        if op == "heartbeat":
            sup.hb_last = self._t
            return {"t": self._t}
        if op == "set_host_watchdog":
            sup.hb_timeout = 0.0 if prep is None else prep
            sup.hb_last = self._t
            return {"timeout_s": prep}
        raise ServiceError("unknown_op", op)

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
