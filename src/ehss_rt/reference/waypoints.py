"""Sampled waypoints (as a host uploads them) turned into a smooth trajectory.

Knot i is at t = t0 + i / rate_hz. Between knots the trajectory is the quintic Hermite
polynomial matching position, velocity and acceleration at both ends; knot velocities
and accelerations are the central finite differences of the points (zero at the first
and last knot, so the trajectory starts and ends at rest). Result: it passes through
every point, x1d, x1d' and x1d'' are continuous, x1d''' is finite (piecewise smooth),
and each segment depends only on its neighbours (local, cheap to extend).
Before t0 it holds the first point; after the last knot it holds the last one.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample


def _segments(
    points: Sequence[float], h: float
) -> list[tuple[float, float, float, float, float, float]]:
    """Per segment, coefficients c0..c5 of x(s) = sum c_k s^k, s in [0, 1]."""
    n = len(points)
    p = [float(x) for x in points]
    vel = [0.0] * n
    acc = [0.0] * n
    for i in range(1, n - 1):
        vel[i] = (p[i + 1] - p[i - 1]) / (2.0 * h)
        acc[i] = (p[i + 1] - 2.0 * p[i] + p[i - 1]) / (h * h)
    segs = []
    hh = h * h
    for i in range(n - 1):
        p0, p1 = p[i], p[i + 1]
        v0, v1 = vel[i] * h, vel[i + 1] * h  # scaled to s
        a0, a1 = acc[i] * hh, acc[i + 1] * hh
        dp = p1 - p0
        c3 = 10.0 * dp - 6.0 * v0 - 4.0 * v1 - 1.5 * a0 + 0.5 * a1
        c4 = -15.0 * dp + 8.0 * v0 + 7.0 * v1 + 1.5 * a0 - a1
        c5 = 6.0 * dp - 3.0 * (v0 + v1) - 0.5 * (a0 - a1)
        segs.append((p0, v0, 0.5 * a0, c3, c4, c5))
    return segs


class Waypoints(Reference):
    """Quintic-Hermite interpolation of points [m] given at rate_hz, starting at t0."""

    name = "waypoints"

    def __init__(self, points: Sequence[float], rate_hz: float, t0: float = 0.0) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        if len(points) < 1:
            raise ValueError("points: need at least one waypoint")
        self.rate_hz = float(rate_hz)
        self.t0 = float(t0)
        self.points = [float(x) for x in points]
        self._rebuild()

    def _rebuild(self) -> None:
        self._h = 1.0 / self.rate_hz
        self._segs = _segments(self.points, self._h)

    def extend(self, points: Sequence[float]) -> None:
        """Append waypoints (a host streaming a trajectory); earlier segments up to the
        old last knot are recomputed, since that knot now gets a non-zero slope."""
        self.points.extend(float(x) for x in points)
        self._rebuild()

    @property
    def duration(self) -> float:
        return (len(self.points) - 1) * self._h

    def sample(self, t: float, out: RefSample) -> None:
        tau = (t - self.t0) * self.rate_hz
        segs = self._segs
        if tau <= 0.0 or not segs:
            out.xd = self.points[0] if tau <= 0.0 else self.points[-1]
            out.xd1 = out.xd2 = out.xd3 = 0.0
            return
        i = int(tau)
        if i >= len(segs):
            out.xd, out.xd1, out.xd2, out.xd3 = self.points[-1], 0.0, 0.0, 0.0
            return
        s = tau - i
        c0, c1, c2, c3, c4, c5 = segs[i]
        r = self.rate_hz
        out.xd = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
        out.xd1 = r * (c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))))
        out.xd2 = r * r * (2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5)))
        out.xd3 = r * r * r * (6.0 * c3 + s * (24.0 * c4 + s * 60.0 * c5))

    def end_time(self) -> float:
        return self.t0 + self.duration

    def bounds(self, duration: float) -> tuple[float, float, float, float]:
        """Each segment's polynomials evaluated at 33 points (ends included), vectorised:
        within a fraction of a percent of the true extremes, fast for long uploads."""
        if not self._segs:
            return self.points[0], self.points[0], 0.0, 0.0
        c = np.asarray(self._segs)  # (n, 6)
        s = np.linspace(0.0, 1.0, 33)[None, :]
        c0, c1, c2, c3, c4, c5 = (c[:, k : k + 1] for k in range(6))
        r = self.rate_hz
        x = c0 + s * (c1 + s * (c2 + s * (c3 + s * (c4 + s * c5))))
        v = r * (c1 + s * (2.0 * c2 + s * (3.0 * c3 + s * (4.0 * c4 + s * 5.0 * c5))))
        a = r * r * (2.0 * c2 + s * (6.0 * c3 + s * (12.0 * c4 + s * 20.0 * c5)))
        return float(x.min()), float(x.max()), float(np.abs(v).max()), float(np.abs(a).max())
