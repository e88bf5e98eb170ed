"""Sampled waypoints (as a host uploads them) turned into a smooth trajectory.

Knot i is at t = t0 + i / rate_hz. Between knots the trajectory is the quintic Hermite
polynomial matching position, velocity and acceleration at both ends; knot velocities
and accelerations are the central finite differences of the points (zero at the first
and last knot, so the trajectory starts and ends at rest). Result: it passes through
every point, x1d, x1d' and x1d'' are continuous, x1d''' is finite (piecewise smooth),
and each segment depends only on its neighbours (local, cheap to extend).
Before t0 it holds the first point; after the last knot it holds the last one.

`parse_waypoints` reads a waypoint file's text (as `ehss-host run --waypoints` and the
console's upload take it) into the trajectory spec the host link loads.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample


class WaypointError(ValueError):
    """A waypoint file that cannot be read; `needs_rate`: one column and no rate given."""

    def __init__(self, message: str, needs_rate: bool = False) -> None:
        super().__init__(message)
        self.needs_rate = needs_rate


def read_columns(text: str, source: str) -> list[list[float]]:
    """Rows of numbers (comma or blank separated, # comments, one header row allowed)."""
    rows: list[list[float]] = []
    for i, line in enumerate(text.splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        try:
            rows.append([float(v) for v in s.replace(",", " ").split()])
        except ValueError:
            if not rows:  # a header row
                continue
            raise WaypointError(f"{source}:{i}: not numbers: {line!r}") from None
    if not rows:
        raise WaypointError(f"{source}: no data rows")
    return rows


def parse_waypoints(text: str, rate_hz: float | None, source: str = "waypoints") -> dict[str, Any]:
    """The trajectory spec of a waypoint file: one column of positions [m] at `rate_hz`,
    or two columns t [s], x [m] at even spacing. `source` names the file in errors
    (WaypointError)."""
    rows = read_columns(text, source)
    if len(rows[0]) == 1:
        if rate_hz is None:
            raise WaypointError("a file of one column (positions) needs the rate [Hz]",
                                needs_rate=True)
        return {"name": "waypoints", "rate_hz": rate_hz, "points": [r[0] for r in rows]}
    t = [r[0] for r in rows]
    if len(t) < 2:
        raise WaypointError(f"{source}: need at least two waypoints")
    dt = (t[-1] - t[0]) / (len(t) - 1)
    if dt <= 0 or any(abs((t[i + 1] - t[i]) - dt) > 1e-6 + 1e-3 * dt for i in range(len(t) - 1)):
        raise WaypointError(f"{source}: waypoint times must be evenly spaced (or give one column)")
    return {"name": "waypoints", "rate_hz": 1.0 / dt, "points": [r[1] for r in rows],
            "t0": max(0.0, t[0])}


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
