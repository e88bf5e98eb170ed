"""The approach move `start` prepends when asked (`approach: true`): a quintic from the
axis at rest at its current position x_a to the trajectory's start, matching its
position, velocity and acceleration there (x1d(0), x1d'(0), x1d''(0)), so the hand-over
is continuous up to the acceleration and the controller sees no velocity step (a
trajectory that starts at rest gets a rest-to-rest move).

With tau = t / T, h = x1d(0) - x_a, v1 = x1d'(0), a1 = x1d''(0) and the start at rest,
the quintic p(t) = x_a + c3 t^3 + c4 t^4 + c5 t^5 has

    c3 = (20 h - 8 v1 T + a1 T^2) / (2 T^3)
    c4 = (-30 h + 14 v1 T - 2 a1 T^2) / (2 T^4)
    c5 = (12 h - 6 v1 T + a1 T^2) / (2 T^5)

Duration: the rest-to-rest minimum for half the supervisor's velocity and acceleration
limits (peak speed 1.875 h / T, peak acceleration 5.774 h / T^2), at least
MIN_APPROACH_S, then lengthened by 25 % steps until the sampled move stays within the
full limits. Built on the caller's thread (it samples the move); sampling it in the
loop is a few multiplications.
"""

from __future__ import annotations

import math

from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample

MIN_APPROACH_S = 0.2  # [s] shortest approach, even for a tiny distance
MAX_APPROACH_S = 120.0  # [s] longer than this is refused (limits too tight for the move)
LIMIT_SHARE = 0.5  # the first guess uses this share of velocity_max / accel_max
_CHECK_POINTS = 400


def quintic(h: float, v1: float, a1: float, T: float) -> tuple[float, float, float]:
    """(c3, c4, c5) of the rest-start quintic (module docstring)."""
    T2 = T * T
    return (
        (20.0 * h - 8.0 * v1 * T + a1 * T2) / (2.0 * T2 * T),
        (-30.0 * h + 14.0 * v1 * T - 2.0 * a1 * T2) / (2.0 * T2 * T2),
        (12.0 * h - 6.0 * v1 * T + a1 * T2) / (2.0 * T2 * T2 * T),
    )


class ApproachReference(Reference):
    """The approach for t < T, then `inner` at t - T."""

    name = "approach"

    def __init__(
        self, inner: Reference, x_a: float, x1: float, v1: float, a1: float, T: float
    ) -> None:
        self.inner = inner
        self.x_a = x_a
        self.T = T
        self.c3, self.c4, self.c5 = quintic(x1 - x_a, v1, a1, T)

    def sample(self, t: float, out: RefSample) -> None:
        if t >= self.T:
            self.inner.sample(t - self.T, out)
            return
        if t < 0.0:
            t = 0.0
        c3, c4, c5 = self.c3, self.c4, self.c5
        t2 = t * t
        out.xd = self.x_a + t2 * t * (c3 + t * (c4 + t * c5))
        out.xd1 = t2 * (3.0 * c3 + t * (4.0 * c4 + t * 5.0 * c5))
        out.xd2 = t * (6.0 * c3 + t * (12.0 * c4 + t * 20.0 * c5))
        out.xd3 = 6.0 * c3 + t * (24.0 * c4 + t * 60.0 * c5)

    def approach_bounds(self) -> tuple[float, float, float, float]:
        """(min x, max x, max |v|, max |a|) of the approach alone, sampled."""
        r = RefSample()
        lo = hi = self.x_a
        vmax = amax = 0.0
        for i in range(_CHECK_POINTS + 1):
            self.sample(self.T * i / _CHECK_POINTS * (1.0 - 1e-12), r)
            lo, hi = min(lo, r.xd), max(hi, r.xd)
            vmax, amax = max(vmax, abs(r.xd1)), max(amax, abs(r.xd2))
        return lo, hi, vmax, amax


def plan_approach(
    inner: Reference, x_a: float, velocity_max: float, accel_max: float
) -> ApproachReference:
    """The shortest approach (within the rules above) from x_a at rest to `inner`'s start.
    ValueError when even MAX_APPROACH_S does not fit the limits (the message says why)."""
    r = RefSample()
    inner.sample(0.0, r)
    x1, v1, a1 = r.xd, r.xd1, r.xd2
    if not all(math.isfinite(v) for v in (x_a, x1, v1, a1)):
        raise ValueError("approach: position or trajectory start is not finite")
    if abs(v1) > velocity_max or abs(a1) > accel_max:
        raise ValueError(
            f"approach: the trajectory starts at {v1:.4g} m/s, {a1:.4g} m/s^2, beyond "
            f"velocity_max {velocity_max} m/s / accel_max {accel_max} m/s^2"
        )
    h = abs(x1 - x_a)
    T = max(
        MIN_APPROACH_S,
        1.875 * h / (LIMIT_SHARE * velocity_max),
        math.sqrt(5.774 * h / (LIMIT_SHARE * accel_max)),
        # reaching v1 from rest: mean acceleration v1/T within the share of accel_max
        2.0 * abs(v1) / (LIMIT_SHARE * accel_max),
    )
    while T <= MAX_APPROACH_S:
        ap = ApproachReference(inner, x_a, x1, v1, a1, T)
        _, _, vmax, amax = ap.approach_bounds()
        if vmax <= velocity_max and amax <= accel_max:
            return ap
        T *= 1.25
    raise ValueError(
        f"approach: no move of up to {MAX_APPROACH_S:g} s from {x_a:.6g} m stays within "
        f"velocity_max {velocity_max} m/s and accel_max {accel_max} m/s^2"
    )


__all__ = ["ApproachReference", "plan_approach", "quintic"]
