"""The fixed-rate scheduler: histograms, lock-step and real-time runs, overrun policy
(isolated late period counted and re-phased, N in a row reported once), RT report."""

from __future__ import annotations

import threading
import time

import pytest

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.loop import FixedRateLoop, Histogram, LoopConfig, apply_rt, measure_floor, restore_gc


def test_histogram_percentiles_hand_checked() -> None:
    h = Histogram(max_us=100.0, bin_us=1.0)
    for us in [0.2] * 50 + [10.3] * 49 + [99.9]:
        h.add(us)
    p50, p99, p100 = h.percentiles((50.0, 99.0, 100.0))
    assert p50 == 0.5  # bin [0, 1) reported at its centre
    assert p99 == 10.5
    assert p100 == 99.5  # bin centre (never above the true max)
    assert h.count == 100
    assert h.count_above(10.0) == 50


def test_histogram_overflow_reports_max() -> None:
    h = Histogram(max_us=10.0)
    h.add(3.0)
    h.add(5000.0)
    assert h.percentiles((99.0,)) == [5000.0]
    assert h.summary()["max"] == 5000.0
    h.add(-4.0)  # negative lateness (early) is clamped to 0
    assert h.bins[0] == 1
    h.clear()
    assert h.count == 0 and sum(h.bins) == 0


def test_lockstep_virtual_time_one_period_per_iteration() -> None:
    seen: list[tuple[int, float, float]] = []

    def body(k: int, t: float, lat: float) -> float:
        seen.append((k, t, lat))
        return 1.0

    lp = FixedRateLoop(LoopConfig(mode="lockstep", rate_hz=500.0), body)
    lp.run(max_periods=10, apply_settings=False)
    assert [k for k, _, _ in seen] == list(range(10))
    assert [t for _, t, _ in seen] == pytest.approx([k * 0.002 for k in range(10)])
    assert all(lat == 0.0 for _, _, lat in seen)
    assert lp.periods == 10 and lp.compute.count == 10 and lp.overruns == 0


def test_realtime_runs_at_rate_and_records_lateness() -> None:
    calls: list[float] = []
    lp = FixedRateLoop(
        LoopConfig(rate_hz=1000.0),
        lambda k, t, lat: calls.append(time.perf_counter()) or 0.0,
    )
    t0 = time.perf_counter()
    lp.run(max_periods=100, apply_settings=False)
    wall = time.perf_counter() - t0
    assert len(calls) == 100
    assert lp.lateness.count == 100
    # 100 periods of 1 ms can never take less than 100 ms: the deadlines are absolute
    assert wall >= 0.099


def test_isolated_overrun_is_counted_and_rephased_without_burst() -> None:
    period = 0.001
    calls: list[float] = []
    ends: list[float] = []

    def body(k: int, t: float, lat: float) -> float:
        calls.append(time.perf_counter())
        if k == 5:
            time.sleep(0.006)  # one late period, six deadlines missed
        ends.append(time.perf_counter())
        return 0.0

    reported: list[tuple[int, int]] = []
    lp = FixedRateLoop(
        LoopConfig(rate_hz=1000.0, max_consecutive_overruns=3),
        body,
        on_overruns=lambda k, n: reported.append((k, n)),
    )
    lp.run(max_periods=20, apply_settings=False)
    # the stall is one overrun (a noisy host may add overruns of its own)
    assert lp.overruns >= 1
    # isolated: it is in no reported run of max_consecutive_overruns (a run is reported
    # as (its last period, its length); at load ~16 the host made one, periods 15-17)
    assert all(not k - n < 5 <= k for k, n in reported), reported
    # re-phased: the period after the stall waited a full period after it ended, instead
    # of running the six missed periods back to back
    assert calls[6] - ends[5] >= period * 0.999
    assert calls[7] - ends[5] >= 2 * period * 0.999


def test_consecutive_overruns_reported_once_in_lockstep() -> None:
    reported: list[tuple[int, int]] = []

    def body(k: int, t: float, lat: float) -> float:
        if 10 <= k < 20:
            time.sleep(0.003)  # compute longer than the 1 ms period
        return 0.0

    lp = FixedRateLoop(
        LoopConfig(mode="lockstep", max_consecutive_overruns=4),
        body,
        on_overruns=lambda k, n: reported.append((k, n)),
    )
    lp.run(max_periods=30, apply_settings=False)
    assert lp.overruns == 10
    assert reported == [(13, 4)]  # the 4th in a row, once per streak
    assert lp.max_consecutive_overruns_seen == 10
    assert lp.overrun_faults == 1


def test_floor_uses_the_same_wakeup_with_empty_body() -> None:
    h = measure_floor(LoopConfig(rate_hz=1000.0, mode="lockstep"), 50)
    assert h.count == 50  # runs in real time even when the loop config is lock-step


def test_apply_rt_reports_asked_and_granted() -> None:
    cfg = LoopConfig(sched_fifo=10, cpu_affinity=[0], mlockall=False, gc="disable")
    rep: dict = {}

    def on_thread() -> None:  # per-thread settings: keep them off the test's thread
        rep.update(apply_rt(cfg))
        restore_gc(cfg)

    th = threading.Thread(target=on_thread)
    th.start()
    th.join()
    assert set(rep) >= {"sched", "affinity", "mlock", "gc", "switch_interval_us"}
    assert rep["sched"]["asked"] == "SCHED_FIFO 10"
    assert rep["sched"]["granted"] in ("SCHED_FIFO 10",) or rep["sched"]["granted"].startswith(
        "refused"
    )
    assert rep["affinity"]["asked"] == [0]
    assert rep["affinity"]["granted"] == [0] or str(rep["affinity"]["granted"]).startswith(
        "refused"
    )
    assert rep["gc"] == {"asked": "disable", "granted": "frozen+disabled"}
    assert rep["mlock"]["granted"] == "not asked"


@pytest.mark.parametrize(
    ("loop", "key"),
    [
        ({"rate_hz": 0}, "loop.rate_hz"),
        ({"mode": "fast"}, "loop.mode"),
        ({"sched_fifo": 120}, "loop.sched_fifo"),
        ({"max_consecutive_overruns": 0}, "loop.max_consecutive_overruns"),
        ({"spin": 10}, "loop.spin"),
    ],
)
def test_loop_config_errors_name_the_key(loop: dict, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_dict({"loop": loop})
    assert key in str(ei.value)
