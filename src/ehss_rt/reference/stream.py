"""A streamed-setpoint reference: a bounded buffer of time-stamped setpoints a host
keeps filled ahead of time, played back by the loop.

Single producer (the service's caller thread, under the service's lock) and single
consumer (the loop thread), lock-free under the GIL: the producer fills free slots and
then publishes them by bumping `w`; the consumer reads only slots below `w` and frees
them by bumping `r`. Nothing is allocated per sample.

Time: `t` of a point is seconds on the stream's clock, which starts (t = 0) in the
period the stream is started; the stream starts from an anchor (0, x_anchor), the
reference position at that moment. Between points the setpoint is interpolated linearly
(xd1 = slope, xd2 = xd3 = 0: a host that needs smooth derivatives uploads waypoints).
Underrun (no point ahead of now): hold the last point with zero derivatives, and count
it; playback resumes if later points arrive.
"""

from __future__ import annotations

import math

from ehss_rt.errors import CodedError
from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample

LIMITS = "trajectory_limits"  # the code of points beyond the stroke/velocity limits


class StreamError(CodedError, ValueError):
    """Points refused; nothing was appended. `code`: stream_full (no room),
    bad_args (not [t, x] number pairs in time order), trajectory_limits (the rest)."""


class StreamReference(Reference):
    name = "stream"

    def __init__(self, capacity: int = 8192) -> None:
        if capacity < 2 or capacity & (capacity - 1):
            raise ValueError("stream capacity must be a power of two >= 2")
        self.capacity = capacity
        self._mask = capacity - 1
        self._tq = [0.0] * capacity
        self._xq = [0.0] * capacity
        self.w = 0  # points published (producer)
        self.r = 0  # points consumed (consumer)
        # consumer's current segment start
        self._tp = 0.0
        self._xp = 0.0
        self.underruns = 0
        self.in_underrun = False
        self.played = 0
        # producer's view of the last point it appended, per stream generation
        self.gen = 0
        self._p_gen = -1
        self._p_last_t = -math.inf
        self._p_last_x = 0.0

    # --- consumer (loop thread) -----------------------------------------------------
    def start(self, x_anchor: float) -> None:
        """Begin playback at stream time 0 from x_anchor; points already buffered stay."""
        self._tp = 0.0
        self._xp = x_anchor
        self.in_underrun = False

    def clear(self) -> None:
        """Drop every buffered point (stream ended); the next append starts a new one."""
        self.r = self.w
        self.gen += 1
        self.in_underrun = False

    def sample(self, t: float, out: RefSample) -> None:
        r, w, m = self.r, self.w, self._mask
        tq, xq = self._tq, self._xq
        tp, xp = self._tp, self._xp
        while r < w and tq[r & m] <= t:
            tp, xp = tq[r & m], xq[r & m]
            r += 1
        self.played += r - self.r
        self.r = r
        self._tp, self._xp = tp, xp
        out.xd2 = 0.0
        out.xd3 = 0.0
        if r < w:
            tn, xn = tq[r & m], xq[r & m]
            slope = (xn - xp) / (tn - tp) if tn > tp else 0.0
            out.xd = xp + slope * (t - tp)
            out.xd1 = slope
            self.in_underrun = False
        else:
            out.xd = xp
            out.xd1 = 0.0
            if not self.in_underrun:
                self.in_underrun = True
                self.underruns += 1

    @property
    def buffered(self) -> int:
        return self.w - self.r

    @property
    def t_end(self) -> float | None:
        """Stream time of the last buffered point (None when empty)."""
        w = self.w
        return self._tq[(w - 1) & self._mask] if w > self.r else None

    # --- producer (caller thread, serialised by the caller) -------------------------
    def validate(
        self,
        points: object,
        x_lo: float,
        x_hi: float,
        v_max: float,
        x_from: float | None = None,
    ) -> list[tuple[float, float]]:
        """Check points without appending: [[t, x], ...], finite, t strictly increasing
        (and after the last buffered point), x within [x_lo, x_hi], |dx/dt| <= v_max
        between consecutive points. `x_from`: where a new stream starts (t = 0)."""
        if not isinstance(points, list | tuple) or not points:
            raise StreamError(LIMITS, "points: a non-empty list of [t_s, x_m] pairs")
        if len(points) > self.capacity // 2:
            raise StreamError(LIMITS, f"points: at most {self.capacity // 2} per call")
        free = self.capacity - (self.w - self.r)
        if len(points) > free:
            raise StreamError("stream_full", f"stream_full: {len(points)} points, room for {free}")
        out: list[tuple[float, float]] = []
        fresh = self._p_gen != self.gen or self.w == self.r
        if fresh:
            last_t, last_x = (0.0, x_from) if x_from is not None else (-math.inf, None)
        else:
            last_t, last_x = self._p_last_t, self._p_last_x
        for i, p in enumerate(points):
            if not isinstance(p, list | tuple) or len(p) != 2:
                raise StreamError("bad_args", f"points[{i}]: expected [t_s, x_m], got {p!r}")
            try:
                t, x = float(p[0]), float(p[1])
            except (TypeError, ValueError):
                raise StreamError("bad_args", f"points[{i}]: not numbers: {p!r}") from None
            if not (math.isfinite(t) and math.isfinite(x)):
                raise StreamError(LIMITS, f"points[{i}]: non-finite value {p!r}")
            if t < 0.0:
                raise StreamError(LIMITS, f"points[{i}]: t={t} s is negative")
            if not x_lo <= x <= x_hi:
                raise StreamError(
                    LIMITS,
                    f"points[{i}]: x={x} m outside the stroke [{x_lo}, {x_hi}] (stroke limit)"
                )
            if last_x is not None:
                if not t > last_t and not (fresh and i == 0 and t == last_t == 0.0):
                    raise StreamError(
                        "bad_args", f"points[{i}]: t={t} s not after the previous {last_t} s"
                    )
                dt = t - last_t
                if dt > 0.0 and abs(x - last_x) > v_max * dt * (1.0 + 1e-9):
                    raise StreamError(
                        LIMITS,
                        f"points[{i}]: velocity {abs(x - last_x) / dt:.4g} m/s exceeds "
                        f"velocity_max {v_max} m/s (velocity limit)"
                    )
                if dt == 0.0 and abs(x - last_x) > 1e-9:
                    raise StreamError(
                        LIMITS,
                        f"points[{i}]: a jump at t=0 from {last_x} m (velocity limit)"
                    )
            last_t, last_x = t, x
            out.append((t, x))
        return out

    def append(self, points: list[tuple[float, float]]) -> int:
        """Append validated points and publish them; returns the number buffered."""
        m, w = self._mask, self.w
        tq, xq = self._tq, self._xq
        for t, x in points:
            tq[w & m] = t
            xq[w & m] = x
            w += 1
        self._p_gen = self.gen
        self._p_last_t, self._p_last_x = points[-1]
        self.w = w  # publish
        return w - self.r
