"""LoopPhase: the quiet window around the loop's next deadline, estimated from a real
TelemetryRing whose samples carry their deadlines in loop time (a fixed clock here, so
the arithmetic is checked, not this machine's scheduling)."""

from __future__ import annotations

from ehss_rt.channel.phase import LoopPhase
from ehss_rt.telemetry import TelemetryRing

T = 1e-3
T0 = 100.0  # perf_counter at the loop's start
NOW = 105.0  # perf_counter "now"


def phase_at(after_deadline_s: float, period: float = T, spin_s: float = 200e-6) -> LoopPhase:
    """Now is `after_deadline_s` after the newest published sample's deadline."""
    ring = TelemetryRing(16)
    t_last = NOW - after_deadline_s - T0
    for k in range(3):
        ring.write(t_last - (2 - k) * period, 1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0)
    ph = LoopPhase(ring, period, spin_s=spin_s, clock=lambda: NOW)
    ph.t0 = T0  # as if learnt
    return ph


def test_free_in_the_middle_of_the_period() -> None:
    ph = phase_at(0.0003)
    assert ph.quiet_left() == 0.0
    # until spin + guard (0.3 ms) before the next deadline, 0.7 ms from now
    assert abs(ph.free_for() - 0.4e-3) < 1e-9


def test_quiet_just_before_the_deadline() -> None:
    ph = phase_at(0.0009)  # 0.1 ms before the next deadline
    assert abs(ph.quiet_left() - 0.25e-3) < 1e-9  # to 0.15 ms after it
    assert ph.free_for() == 0.0


def test_quiet_right_after_a_deadline() -> None:
    ph = phase_at(0.00005)
    assert abs(ph.quiet_left() - 0.1e-3) < 1e-9


def test_a_stalled_loop_looks_ahead_to_a_later_deadline() -> None:
    ph = phase_at(0.0104)  # ten periods without a sample: next window from the clock
    assert ph.quiet_left() == 0.0 and 0.0 <= ph.free_for() <= T


def test_estimate_of_t0_is_a_lower_envelope() -> None:
    ph = phase_at(0.0002)
    ph.t0 = None
    ph.quiet_left()
    assert ph.t0 is not None and abs(ph.t0 - (T0 + 0.0002)) < 1e-9  # true t0 + the lag
    ph.t0 = T0 + 0.01
    ph.quiet_left()
    assert abs(ph.t0 - (T0 + 0.0002)) < 1e-9  # only ever tightened


def test_disabled_when_the_window_would_fill_the_period() -> None:
    ph = phase_at(0.0, period=0.5e-3, spin_s=400e-6)
    assert not ph.enabled and ph.quiet_left() == 0.0


def test_sleep_is_stretched_past_a_quiet_window() -> None:
    ph = phase_at(0.0005)
    # 0.3 ms would end 0.2 ms before the next deadline: stretched to 0.15 ms after it
    assert abs(ph.stretched(0.0003) - 0.00065) < 1e-9
    assert abs(ph.stretched(0.0001) - 0.0001) < 1e-12  # ends in free time: unchanged
