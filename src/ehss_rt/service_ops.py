"""Command handling of the service: `call()` (any thread), `_prepare` (the caller's
thread: validation and every build that may be slow or fail), `_drain`/`_apply` (the loop
thread, at the end of a period: small, bounded swaps). Mixed into ehss_rt.service.Service,
whose attributes (config, sup, telemetry, _s, _r, _m, _ctrl, _loaded, ...) it uses.

Every request gets exactly one answer: its result, or a ServiceError with a code and a
message that says what was wrong; a refused request changes nothing on the rig.
"""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING, Any

from pydantic import BaseModel, ValidationError

from ehss_rt.controllers import gains_model, make_controller
from ehss_rt.reference import build_reference
from ehss_rt.reference.base import Reference
from ehss_rt.reference.stream import StreamError
from ehss_rt.service_approach import plan_approach
from ehss_rt.signals import RefSample
from ehss_rt.telemetry import ACTIVE, CONTROLLER_INDEX, FAULT, INACTIVE, STATE_NAMES

if TYPE_CHECKING:
    import collections

    from ehss_rt.config import Config
    from ehss_rt.controllers.base import Controller
    from ehss_rt.reference.stream import StreamReference
    from ehss_rt.rig import Rig
    from ehss_rt.signals import State
    from ehss_rt.supervisor import Supervisor
    from ehss_rt.telemetry import TelemetryRing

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

    __slots__ = (
        "approach",
        "approach_s",
        "base",
        "bounds",
        "duration",
        "name",
        "ref",
        "spec",
        "x0",
    )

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


class ServiceCommands:
    """The command half of Service (see the module docstring)."""

    # set by Service.__init__
    config: Config
    period: float
    rig: Rig
    sup: Supervisor
    telemetry: TelemetryRing
    _s: State
    _r: RefSample
    _ctrl: Controller
    _ctrl_name: str
    _ctrl_idx: int
    _old: Controller | None
    _bump_arm: bool
    _bump_decay: float
    _gains: dict[str, BaseModel]
    _est_ready: bool
    _ref_mode: int
    _hold_x: float
    _traj: _Trajectory | None
    _loaded: _Trajectory | None
    _traj_t0: float
    _stream: StreamReference
    _stream_t0: float
    _queue: collections.deque[_Request]
    _lock: threading.Lock
    _t: float
    commands_applied: int
    commands_refused: int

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
            ref,
            None if duration is None else float(duration),
            spec,
            (lo, hi, vmax, amax),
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
                    raise ServiceError(
                        "bad_args",
                        "start: another trajectory was loaded "
                        "while the approach was planned; send start again",
                    )
                traj = prep
                self._check_start("start (approach planned from here)", prep.x0, s.x1)
            if self._ref_mode == REF_STREAM:
                self._stream.clear()
            self._traj = traj
            self._traj_t0 = self._t
            self._ref_mode = REF_TRAJ
            return {
                "name": traj.name,
                "t0": self._t,
                "duration": traj.duration,
                "approach_s": traj.approach_s,
            }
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
