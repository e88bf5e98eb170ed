"""The controller slot's step timing (what `bench loop` reports as step_us): off by
default, and when on it times each period's step without changing the command."""

from __future__ import annotations

import math

from ehss_rt.config import Config
from ehss_rt.controller_slot import ControllerSlot
from ehss_rt.loop import Histogram
from ehss_rt.signals import RefSample, State


def _run(slot: ControllerSlot, n: int) -> list[float]:
    s, r = State(), RefSample()
    slot.activate(s, r)
    out = []
    for k in range(n):
        r.xd = 0.01 * math.sin(0.01 * k)
        r.xd1 = 0.1 * math.cos(0.01 * k)
        s.x1 = 0.9 * r.xd
        out.append(slot.step(s, r, 0.0))
    return out


def test_step_timing_counts_every_step_and_changes_nothing() -> None:
    cfg = Config()
    plain = ControllerSlot(cfg, cfg.loop.period, "proposed")
    assert plain.step_us is None  # off unless a bench asks
    timed = ControllerSlot(cfg, cfg.loop.period, "proposed")
    timed.step_us = Histogram(max_us=2000.0, bin_us=0.1)
    assert _run(timed, 200) == _run(plain, 200)  # bit for bit
    assert timed.step_us.count == 200
    assert timed.step_us.summary((50.0,))["p50"] > 0.0
