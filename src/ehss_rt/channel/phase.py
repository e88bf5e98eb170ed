"""Keep the channel's threads out of the loop's way: a quiet window around each deadline.

The loop sleeps, then spins on the clock for the last `spin_us` before its deadline, then
computes and writes the valve. A channel thread that becomes runnable in that window
wants the GIL; after CPython's switch interval it forces the loop to hand it over, and the
period is late. So channel threads do their Python work only outside

    [deadline - spin - guard, deadline + post]

and sleep (GIL released) through it. The deadline is the loop's own: FixedRateLoop
publishes the one it waits for (or whose period it runs) as `deadline`, on the
perf_counter clock, re-phased after an overrun as the loop re-phases; after it the next
ones follow every period.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any


class LoopPhase:
    def __init__(self, loop: Any, period_s: float, spin_s: float,
                 guard_s: float = 100e-6, post_s: float = 150e-6,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.loop = loop  # anything with `deadline` (FixedRateLoop)
        self.clock = clock
        self.period = period_s
        self.before = spin_s + guard_s
        self.after = post_s
        self.enabled = self.before + self.after < 0.8 * period_s

    def _next(self, now: float) -> float | None:
        """The deadline whose quiet window ends next (None: the loop is not running)."""
        nxt = self.loop.deadline
        if nxt != nxt:  # NaN: not running in real time
            return None
        if nxt + self.after < now:  # its period is running, or the loop is behind
            nxt += math.ceil((now - self.after - nxt) / self.period) * self.period
        return nxt

    def quiet_left(self) -> float:
        """Seconds until the current quiet window ends (0.0: free to work now)."""
        if not self.enabled:
            return 0.0
        now = self.clock()
        nxt = self._next(now)
        if nxt is None or now < nxt - self.before:
            return 0.0
        return nxt + self.after - now

    def free_for(self) -> float:
        """Seconds of free time before the next quiet window (0.0 inside one)."""
        if not self.enabled:
            return 0.05
        now = self.clock()
        nxt = self._next(now)
        if nxt is None:
            return 0.05
        return max(0.0, nxt - self.before - now)

    def wait_free(self) -> None:
        """Sleep through a quiet window, if in one."""
        left = self.quiet_left()
        if left > 0.0:
            time.sleep(left)

    def stretched(self, seconds: float) -> float:
        """`seconds`, lengthened when a sleep that long would end in a quiet window."""
        if self.enabled:
            end = self.clock() + seconds
            nxt = self._next(end)
            if nxt is not None and nxt - self.before <= end:
                seconds += nxt + self.after - end
        return max(0.0, seconds)

    def sleep(self, seconds: float) -> None:
        """Sleep about `seconds`, never waking inside a quiet window."""
        time.sleep(self.stretched(seconds))
        self.wait_free()
