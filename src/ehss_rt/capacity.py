"""The `trajectory_exceeds_capacity` warning: the plant cannot follow the trajectory.

A warning, not a fault: the valve is not in danger and nothing is latched. While the
axis is active, over the last ``[supervisor] capacity_warn_s`` (a sliding window of
periods), the warning is raised when the law's command (before the supervisor's limit)
was at or beyond ``[supervisor] u_max`` in at least RAISE_FRAC = 90 % of the periods and
the tracking error |e| is larger now than at the window's start: the valve is (nearly)
always fully open and the piston still falls behind, so the trajectory asks more speed
or force than the valve can deliver at this load. A fraction, not an unbroken run, so a
command that dips inside the limit for a period (noise, a late period) does not restart
the count. It clears when the saturated share of the window falls below CLEAR_FRAC =
50 %, and when the axis stops being active. ``capacity_warn_s = 0`` turns it off.

Loop thread only (`update` once per period, O(1), preallocated); the service reads the
fields for telemetry (``warn`` column, bit WARN_CAPACITY) and health (``capacity``).
"""

from __future__ import annotations

WARN_CAPACITY = 1  # bit of the telemetry's `warn` column
RAISE_FRAC = 0.9
CLEAR_FRAC = 0.5


class CapacityMonitor:
    """State of the warning (module docstring)."""

    def __init__(self, warn_s: float, dt: float) -> None:
        self.n = round(warn_s / dt) if warn_s > 0.0 else 0  # window [periods]; 0 = off
        self.dt = dt
        self._sat = [False] * max(1, self.n)  # ring: saturated in that period
        self._ae = [0.0] * max(1, self.n)  # ring: |e| in that period
        self._i = 0
        self._filled = 0
        self.n_sat = 0  # saturated periods in the window
        self.active = False  # the warning is raised
        self.warnings = 0  # times it was raised since start
        self.t_raised = float("nan")  # loop time it was last raised

    def reset(self) -> None:
        """Not active: no warning, the window restarts."""
        self.active = False
        self._i = 0
        self._filled = 0
        self.n_sat = 0

    def update(self, t: float, u: float, u_max: float, e: float) -> bool:
        """One active period: u the law's command before the limit, e = x1 - x1d."""
        n = self.n
        if n == 0:
            return False
        ae = e if e >= 0.0 else -e
        sat = u >= u_max or u <= -u_max
        i = self._i
        if self._filled == n:  # the oldest sample leaves the window
            self.n_sat -= self._sat[i]
            ae_then = self._ae[i]
        else:
            self._filled += 1
            ae_then = self._ae[0]
        self._sat[i] = sat
        self._ae[i] = ae
        self.n_sat += sat
        self._i = i + 1 if i + 1 < n else 0
        if self._filled < n:
            return self.active
        if not self.active:
            if self.n_sat >= RAISE_FRAC * n and ae > ae_then:
                self.active = True
                self.warnings += 1
                self.t_raised = t
        elif self.n_sat < CLEAR_FRAC * n:
            self.active = False
        return self.active

    @property
    def bits(self) -> int:
        return WARN_CAPACITY if self.active else 0

    def summary(self) -> dict:
        return {
            "trajectory_exceeds_capacity": self.active,
            "warnings": self.warnings,
            "saturated_frac": self.n_sat / self.n if self.n else 0.0,
            "last_raised_t": self.t_raised if self.warnings else None,
            "warn_after_s": self.n * self.dt,
        }
