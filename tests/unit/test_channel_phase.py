"""LoopPhase: the quiet window around the loop's next deadline, read from the deadline a
real FixedRateLoop publishes (set by hand here, with a fixed clock, so the arithmetic is
checked, not this machine's scheduling); and the loop does publish it while it runs."""

from __future__ import annotations

import itertools
import math
import time

from ehss_rt.channel.phase import LoopPhase
from ehss_rt.loop import FixedRateLoop, LoopConfig

T = 1e-3
NOW = 105.0  # perf_counter "now"


def phase_at(after_deadline_s: float, period: float = T, spin_s: float = 200e-6) -> LoopPhase:
    """Now is `after_deadline_s` after the deadline the loop published (its period runs
    or has run; the loop has not yet moved on to the next)."""
    loop = FixedRateLoop(LoopConfig(rate_hz=1.0 / period), lambda k, t, lat: 0.0)
    loop.deadline = NOW - after_deadline_s
    return LoopPhase(loop, period, spin_s=spin_s, clock=lambda: NOW)


def test_free_in_the_middle_of_the_period() -> None:
    ph = phase_at(0.0003)
    assert ph.quiet_left() == 0.0
    # until spin + guard (0.3 ms) before the next deadline, 0.7 ms from now
    assert abs(ph.free_for() - 0.4e-3) < 1e-9


def test_quiet_just_before_the_deadline() -> None:
    ph = phase_at(-0.0001)  # the loop waits for a deadline 0.1 ms from now
    assert abs(ph.quiet_left() - 0.25e-3) < 1e-9  # to 0.15 ms after it
    assert ph.free_for() == 0.0
    ph = phase_at(0.0009)  # the same, the loop not yet back from the last period
    assert abs(ph.quiet_left() - 0.25e-3) < 1e-9 and ph.free_for() == 0.0


def test_quiet_right_after_a_deadline() -> None:
    ph = phase_at(0.00005)
    assert abs(ph.quiet_left() - 0.1e-3) < 1e-9


def test_a_stalled_loop_looks_ahead_to_a_later_deadline() -> None:
    ph = phase_at(0.0104)  # ten periods since its deadline: next window on the same grid
    assert ph.quiet_left() == 0.0 and abs(ph.free_for() - 0.3e-3) < 1e-9


def test_no_window_while_the_loop_is_not_running() -> None:
    ph = phase_at(0.0)
    ph.loop.deadline = math.nan
    assert ph.quiet_left() == 0.0 and ph.free_for() == 0.05
    assert ph.stretched(0.0003) == 0.0003


def test_disabled_when_the_window_would_fill_the_period() -> None:
    ph = phase_at(0.0, period=0.5e-3, spin_s=400e-6)
    assert not ph.enabled and ph.quiet_left() == 0.0


def test_sleep_is_stretched_past_a_quiet_window() -> None:
    ph = phase_at(0.0005)
    # 0.3 ms would end 0.2 ms before the next deadline: stretched to 0.15 ms after it
    assert abs(ph.stretched(0.0003) - 0.00065) < 1e-9
    assert abs(ph.stretched(0.0001) - 0.0001) < 1e-12  # ends in free time: unchanged


def test_the_loop_publishes_the_deadline_it_waits_for() -> None:
    """While running, `deadline` is the deadline of the period being waited for or run;
    the body sees the one its own period had (so lateness = wake - deadline >= 0)."""
    seen: list[tuple[float, float]] = []
    loop: FixedRateLoop

    def body(k: int, t: float, lat: float) -> float:
        seen.append((time.perf_counter(), loop.deadline))
        return 0.0

    loop = FixedRateLoop(LoopConfig(rate_hz=200.0, spin_us=0.0), body)
    assert math.isnan(loop.deadline)
    loop.run(max_periods=20, apply_settings=False)
    assert math.isnan(loop.deadline)  # not running: nothing to keep out of
    assert all(now >= dl for now, dl in seen)
    gaps = [b[1] - a[1] for a, b in itertools.pairwise(seen)]
    assert all(g >= 5e-3 - 1e-9 for g in gaps)  # one period apart, or more after a re-phase
