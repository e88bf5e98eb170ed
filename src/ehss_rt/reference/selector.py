"""The reference selector: which reference the controller follows (hold, trajectory or
stream), the loaded trajectory, the approach move, and the checks a trajectory passes
before it is accepted (stroke, velocity, acceleration, start tolerance).

Validation and builds (`load`, `plan_start`) run on the caller's thread; `sample` and
the mode changes (`hold`, `start`, `start_stream`) on the loop thread, small and bounded.
The selector owns its state: nothing else sets the mode.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import ValidationError

from ehss_rt.errors import ServiceError
from ehss_rt.reference import build_reference
from ehss_rt.reference.approach import plan_approach
from ehss_rt.reference.base import Reference
from ehss_rt.reference.stream import StreamReference
from ehss_rt.signals import RefSample
from ehss_rt.supervisor import SupervisorConfig

# reference modes
REF_HOLD, REF_TRAJ, REF_STREAM = 0, 1, 2
REF_MODE_NAMES = ("hold", "trajectory", "stream")

# horizon over which a trajectory without a duration is checked against the limits
CHECK_HORIZON_S = 30.0


class Trajectory:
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
        bounds: tuple[float, float, float, float],
        approach: bool = False,
        base: Trajectory | None = None,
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


class ReferenceSelector:
    """Hold / trajectory / stream, and the loaded trajectory (module docstring)."""

    def __init__(self, limits: SupervisorConfig) -> None:
        self.limits = limits
        self.mode = REF_HOLD
        self.hold_x = 0.0
        self.traj: Trajectory | None = None  # the running trajectory
        self.loaded: Trajectory | None = None  # loaded, not necessarily started
        self.traj_t0 = 0.0
        self.stream = StreamReference()
        self.stream_t0 = 0.0

    # --- loop thread -------------------------------------------------------------------
    def sample(self, t: float, r: RefSample) -> None:
        """x1d(t) and its derivatives into `r`; a finished trajectory holds its end."""
        mode = self.mode
        if mode == REF_TRAJ:
            tr = self.traj
            assert tr is not None  # REF_TRAJ always has one (start() sets both)
            tt = t - self.traj_t0
            if tr.duration is not None and tt >= tr.duration:
                tr.ref.sample(tr.duration, r)
                self.hold(r.xd)
            else:
                tr.ref.sample(tt, r)
                return
        elif mode == REF_STREAM:
            self.stream.sample(t - self.stream_t0, r)
            return
        r.xd = self.hold_x
        r.xd1 = r.xd2 = r.xd3 = 0.0

    def hold(self, x: float) -> None:
        """Hold position x (ends a trajectory or a stream)."""
        if self.mode == REF_STREAM:
            self.stream.clear()
        self.mode = REF_HOLD
        self.hold_x = x
        self.traj = None

    def start(self, traj: Trajectory, t: float) -> None:
        """Run `traj` from loop time t."""
        if self.mode == REF_STREAM:
            self.stream.clear()
        self.traj = traj
        self.traj_t0 = t
        self.mode = REF_TRAJ

    def start_stream(self, x_from: float, t: float) -> None:
        """Follow the streamed setpoints from x_from, stream time 0 at loop time t."""
        self.stream.start(x_from)
        self.stream_t0 = t
        self.mode = REF_STREAM
        self.traj = None

    def check_start(self, op: str, x0: float, x1: float) -> None:
        """Refuse a trajectory whose x1d(0) is farther than start_tolerance_m from the axis:
        started as is, it would be a position step limited only by |u| and slew."""
        tol = self.limits.start_tolerance_m
        d = abs(x0 - x1)
        if not d <= tol:
            raise ServiceError(
                "trajectory_start",
                f"{op}: the trajectory starts at x1d(0) = {x0:.6g} m, {d * 1e3:.3f} mm from "
                f"the axis at {x1:.6g} m; tolerance {tol * 1e3:g} mm "
                "(supervisor.start_tolerance_m): move there first or ask for an approach "
                "move (approach: true)",
            )

    def status(self, t: float) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """(the `reference` and `trajectory` parts of the service status)."""
        mode, traj = self.mode, self.traj
        ref: dict[str, Any] = {"mode": REF_MODE_NAMES[mode]}
        if mode == REF_HOLD:
            ref["hold_x"] = self.hold_x
        elif mode == REF_TRAJ and traj is not None:
            ref.update(name=traj.name, t=t - self.traj_t0, duration=traj.duration)
        elif mode == REF_STREAM:
            st = self.stream
            ref.update(
                t=t - self.stream_t0,
                buffered=st.buffered,
                t_end=st.t_end,
                underruns=st.underruns,
                underrun=st.in_underrun,
            )
        loaded = self.loaded
        if loaded is None:
            return ref, None
        return ref, {
            "name": loaded.name,
            "duration": loaded.duration,
            "active": mode == REF_TRAJ and traj is not None and traj.base is loaded,
        }

    # --- caller's thread -----------------------------------------------------------------
    def load(self, spec: Any, duration: Any, approach: Any) -> Trajectory:
        """Build and check a trajectory (load_trajectory); ServiceError says what is wrong."""
        sc = self.limits
        if not isinstance(approach, bool):
            raise ServiceError("bad_args", "load_trajectory: 'approach' must be true or false")
        if not isinstance(spec, dict):
            raise ServiceError("bad_trajectory", "load_trajectory: 'spec' (mapping) is required")
        try:
            ref = build_reference(spec)
        except (ValueError, TypeError, ValidationError) as exc:
            raise ServiceError("bad_trajectory", str(exc)) from None
        if duration is not None and (
            not isinstance(duration, int | float) or not math.isfinite(duration) or duration <= 0
        ):
            raise ServiceError("bad_trajectory", "load_trajectory: duration must be > 0 s")
        if duration is None:
            duration = ref.end_time()  # a finite trajectory (waypoints) ends by itself
        horizon = float(duration) if duration is not None else CHECK_HORIZON_S
        try:
            lo, hi, vmax, amax = ref.bounds(horizon)
        except Exception as exc:  # a reference's own maths failing is a bad trajectory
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
        return Trajectory(
            ref,
            None if duration is None else float(duration),
            spec,
            (lo, hi, vmax, amax),
            approach=approach,
        )

    def stage(self, traj: Trajectory) -> None:
        """`traj` (from `load`, checked) is the loaded trajectory; `start` runs it."""
        self.loaded = traj

    def plan_start(self, approach: Any, x_a: float) -> Trajectory | None:
        """start: the approach move, if asked for (here or at load_trajectory), planned
        from the measured position x_a; the loop re-checks that the axis is still there."""
        if not isinstance(approach, bool):
            raise ServiceError("bad_args", "start: 'approach' must be true or false")
        base = self.loaded
        if base is None or not (approach or base.approach):
            return None
        sc = self.limits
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
        return Trajectory(
            ap,
            None if base.duration is None else base.duration + ap.T,
            base.spec,
            (min(lo, blo), max(hi, bhi), max(vmax, bv), max(amax, ba)),
            base=base,
            approach_s=ap.T,
        )


__all__ = [
    "REF_HOLD", "REF_MODE_NAMES", "REF_STREAM", "REF_TRAJ", "ReferenceSelector", "Trajectory"
]
