"""Square wave with a smoothed transition, so backstepping gets finite x1d', x1d'', x1d'''.

Each edge is the 7th-order "smoothstep" s(r) = 35 r^4 - 84 r^5 + 70 r^6 - 20 r^7 over
r = (t - t_edge) / rise_time in [0, 1]: s(0) = 0, s(1) = 1 and its first three
derivatives vanish at both ends, so x1d is C3 (position, velocity, acceleration and jerk
are continuous) and every derivative is exact, not filtered. Peak speed is
35/16 * H / rise_time and peak acceleration 7.51 * H / rise_time^2 for a step of height
H = 2 amplitude.
"""

from __future__ import annotations

import math

import numpy as np

from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample

# max |s''(r)| on [0, 1] (at r = 1/2 -+ sqrt(3/28) ... computed once, numerically).
_S2_MAX = max(
    abs(420 * r**2 - 1680 * r**3 + 2100 * r**4 - 840 * r**5)
    for r in (i / 20000 for i in range(20001))
)


def smoothstep7(r: float) -> tuple[float, float, float, float]:
    """s(r) and ds/dr, d2s/dr2, d3s/dr3 of the septic smoothstep, r clamped to [0, 1]."""
    if r <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if r >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    r2 = r * r
    r3 = r2 * r
    r4 = r3 * r
    s = r4 * (35.0 - 84.0 * r + 70.0 * r2 - 20.0 * r3)
    s1 = r3 * (140.0 - 420.0 * r + 420.0 * r2 - 140.0 * r3)
    s2 = r2 * (420.0 - 1680.0 * r + 2100.0 * r2 - 840.0 * r3)
    s3 = r * (840.0 - 5040.0 * r + 8400.0 * r2 - 4200.0 * r3)
    return s, s1, s2, s3


class Square(Reference):
    """offset -+ amplitude: low on [0, t0), then an edge every period/2 (first one up),
    each edge taking rise_time seconds. Starts at rest at offset - amplitude."""

    name = "square"

    def __init__(
        self,
        amplitude: float,
        period: float,
        rise_time: float,
        t0: float = 0.5,
        offset: float = 0.0,
    ) -> None:
        if not period > 0.0:
            raise ValueError(f"period must be > 0, got {period}")
        if not 0.0 < rise_time <= 0.5 * period:
            raise ValueError(f"rise_time must be in (0, period/2], got {rise_time}")
        if not t0 >= 0.0:
            raise ValueError(f"t0 must be >= 0, got {t0}")
        self.amplitude = float(amplitude)
        self.period = float(period)
        self.rise_time = float(rise_time)
        self.t0 = float(t0)
        self.offset = float(offset)
        self.step_height = 2.0 * abs(self.amplitude)

    def sample(self, t: float, out: RefSample) -> None:
        A, lo = self.amplitude, self.offset - self.amplitude
        tau = t - self.t0
        if tau < 0.0:
            out.xd, out.xd1, out.xd2, out.xd3 = lo, 0.0, 0.0, 0.0
            return
        half = 0.5 * self.period
        k = math.floor(tau / half)
        r = (tau - k * half) / self.rise_time
        H = 2.0 * A if k % 2 == 0 else -2.0 * A  # even edges go up
        start = lo if k % 2 == 0 else lo + 2.0 * A
        s, s1, s2, s3 = smoothstep7(r)
        Tr = self.rise_time
        out.xd = start + H * s
        out.xd1 = H * s1 / Tr
        out.xd2 = H * s2 / (Tr * Tr)
        out.xd3 = H * s3 / (Tr * Tr * Tr)

    def sample_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`sample`'s x1d and x1d' for many times at once (r clipped to [0, 1] gives
        smoothstep7's end values exactly: s = 1 or 0, s' = 0)."""
        A, lo, Tr = self.amplitude, self.offset - self.amplitude, self.rise_time
        tau = t - self.t0
        half = 0.5 * self.period
        k = np.floor(tau / half)
        r = np.clip((tau - k * half) / Tr, 0.0, 1.0)
        even = k % 2 == 0
        H = np.where(even, 2.0 * A, -2.0 * A)
        start = np.where(even, lo, lo + 2.0 * A)
        r2 = r * r
        r3 = r2 * r
        s = r3 * r * (35.0 - 84.0 * r + 70.0 * r2 - 20.0 * r3)
        s1 = r3 * (140.0 - 420.0 * r + 420.0 * r2 - 140.0 * r3)
        before = tau < 0.0
        return np.where(before, lo, start + H * s), np.where(before, 0.0, H * s1 / Tr)

    def bounds(self, duration: float) -> tuple[float, float, float, float]:
        H, Tr = self.step_height, self.rise_time
        a = abs(self.amplitude)
        return self.offset - a, self.offset + a, 35.0 / 16.0 * H / Tr, _S2_MAX * H / Tr**2
