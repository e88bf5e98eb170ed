"""The `trajectory_exceeds_capacity` warning: the plant cannot follow the trajectory.

A warning, not a fault: the valve is not in danger and nothing is latched. While the
axis is active, it is raised when the law's command (before the supervisor's limit) has
been at or beyond ``[supervisor] u_max`` for ``capacity_warn_s`` without a break and the
tracking error |e| is larger than it was when that saturation began (the valve is fully
open and the piston still falls behind: the trajectory asks more speed or force than the
valve can deliver at this load). It clears once the command has stayed inside the limit
for ``capacity_warn_s`` (so a command that flickers at the limit does not toggle it),
and when the axis stops being active. ``capacity_warn_s = 0`` turns it off.

Loop thread only (`update` once per period); the service reads the fields for
telemetry (``warn`` column, bit WARN_CAPACITY) and health (``capacity``).
"""

from __future__ import annotations

WARN_CAPACITY = 1  # bit of the telemetry's `warn` column


class CapacityMonitor:
    """State of the warning (module docstring)."""

    def __init__(self, warn_s: float, dt: float) -> None:
        self.n_warn = round(warn_s / dt) if warn_s > 0.0 else 0  # periods; 0 = off
        self.dt = dt
        self.active = False  # the warning is raised
        self.warnings = 0  # times it was raised since start
        self.sat_periods = 0  # periods saturated without a break
        self.free_periods = 0  # periods inside the limit without a break
        self.e_onset = 0.0  # |e| when the current saturation began
        self.t_raised = float("nan")  # loop time it was last raised

    def reset(self) -> None:
        """Not active: no warning, counters restart."""
        self.active = False
        self.sat_periods = 0
        self.free_periods = 0

    def update(self, t: float, u: float, u_max: float, e: float) -> bool:
        """One active period: u the law's command before the limit, e = x1 - x1d."""
        if self.n_warn == 0:
            return False
        ae = e if e >= 0.0 else -e
        if u >= u_max or u <= -u_max:
            if self.sat_periods == 0:
                self.e_onset = ae
            self.sat_periods += 1
            self.free_periods = 0
            if not self.active and self.sat_periods >= self.n_warn and ae > self.e_onset:
                self.active = True
                self.warnings += 1
                self.t_raised = t
        else:
            self.sat_periods = 0
            self.free_periods += 1
            if self.active and self.free_periods >= self.n_warn:
                self.active = False
        return self.active

    @property
    def bits(self) -> int:
        return WARN_CAPACITY if self.active else 0

    def summary(self) -> dict:
        return {
            "trajectory_exceeds_capacity": self.active,
            "warnings": self.warnings,
            "saturated_s": self.sat_periods * self.dt,
            "last_raised_t": self.t_raised if self.warnings else None,
            "warn_after_s": self.n_warn * self.dt,
        }
