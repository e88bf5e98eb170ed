"""Keep the channel's threads out of the loop's way: a quiet window around each deadline.

The loop sleeps, then spins on the clock for the last `spin_us` before its deadline, then
computes and writes the valve. A channel thread that becomes runnable in that window
wants the GIL; after CPython's switch interval it forces the loop to hand it over, and the
period is late. So channel threads do their Python work only outside

    [deadline - spin - guard, deadline + post]

and sleep (GIL released) through it. The deadline is estimated from the telemetry ring
alone: sample k carries its deadline in loop time, t_k = deadline_k - t0, and it is
published after the period's work, so every observation at perf_counter P bounds
t0 <= P - t_k; the smallest bound seen is t0 to within one period's lateness + compute.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


class LoopPhase:
    def __init__(self, ring: Any, period_s: float, spin_s: float,
                 guard_s: float = 100e-6, post_s: float = 150e-6,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.ring = ring
        self.clock = clock
        self.period = period_s
        self.before = spin_s + guard_s
        self.after = post_s
        self.t0: float | None = None
        self.enabled = self.before + self.after < 0.8 * period_s

    def _observe(self) -> tuple[float, float] | None:
        ring = self.ring
        h = ring.head
        if h <= 0:
            return None
        t_last = ring.t[(h - 1) % ring.capacity]
        now = self.clock()
        bound = now - t_last
        if self.t0 is None or bound < self.t0:
            self.t0 = bound
        return now, t_last

    def quiet_left(self) -> float:
        """Seconds until the current quiet window ends (0.0: free to work now)."""
        if not self.enabled:
            return 0.0
        obs = self._observe()
        if obs is None or self.t0 is None:
            return 0.0
        now, t_last = obs
        t_now = now - self.t0  # loop time now
        # the period after the last published one: its deadline in loop time
        nxt = t_last + self.period
        while nxt + self.after < t_now:  # the loop is behind (a stall): look ahead
            nxt += self.period
        if nxt - self.before <= t_now:
            return max(0.0, nxt + self.after - t_now)
        # also the window just passed (the period may still be running)
        if t_now < t_last + self.after:
            return t_last + self.after - t_now
        return 0.0

    def free_for(self) -> float:
        """Seconds of free time before the next quiet window (0.0 inside one)."""
        if not self.enabled or self.t0 is None:
            return 0.05
        obs = self._observe()
        if obs is None:
            return 0.05
        now, t_last = obs
        t_now = now - self.t0
        nxt = t_last + self.period
        while nxt + self.after < t_now:
            nxt += self.period
        return max(0.0, nxt - self.before - t_now)

    def wait_free(self) -> None:
        """Sleep through a quiet window, if in one."""
        left = self.quiet_left()
        if left > 0.0:
            time.sleep(left)

    def stretched(self, seconds: float) -> float:
        """`seconds`, lengthened when a sleep that long would end in a quiet window."""
        if self.enabled and self.t0 is not None and self.ring.head > 0:
            h = self.ring.head
            t_last = self.ring.t[(h - 1) % self.ring.capacity]
            t_end = self.clock() + seconds - self.t0
            k = round((t_end - t_last) / self.period)
            deadline = t_last + k * self.period
            if deadline - self.before <= t_end <= deadline + self.after:
                seconds += deadline + self.after - t_end
        return max(0.0, seconds)

    def sleep(self, seconds: float) -> None:
        """Sleep about `seconds`, never waking inside a quiet window."""
        time.sleep(self.stretched(seconds))
        self.wait_free()
