"""Supervisor: the transition table, measurement watchdogs, limits, latching and
reactions, config checks."""

from __future__ import annotations

import math

import pytest

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.errors import ServiceError
from ehss_rt.rig import Measurement
from ehss_rt.supervisor import (
    F_CONTROLLER,
    F_HEARTBEAT,
    F_NONFINITE,
    F_RANGE,
    F_RIG_READ,
    F_STALE,
    F_STATUS,
    STATE_NAMES,
    TRANSITIONS,
    UNCONFIGURED,
    Supervisor,
    SupervisorConfig,
    TransitionError,
)
from ehss_rt.telemetry import ACTIVE, FAULT, FAULT_CODES, INACTIVE


def _m(seq: int, x: float = 0.0, p1: float = 10e6, p2: float = 10e6, **kw) -> Measurement:
    return Measurement(t=seq * 1e-3, seq=seq, x=x, p1=p1, p2=p2, **kw)


def test_good_measurement_passes() -> None:
    sup = Supervisor(SupervisorConfig(), 1e-3)
    assert [sup.check(_m(k, x=0.01 * k)) for k in range(5)] == [0] * 5


@pytest.mark.parametrize(
    ("kw", "code"),
    [
        ({"x": math.nan}, F_NONFINITE),
        ({"p1": math.inf}, F_NONFINITE),
        ({"x": 0.2}, F_RANGE),  # beyond stroke 0.1 + margin 0.01
        ({"x": -0.1105}, F_RANGE),
        ({"p2": 30e6}, F_RANGE),
        ({"status": 0x4}, F_STATUS),
    ],
)
def test_bad_measurement_codes(kw: dict, code: int) -> None:
    sup = Supervisor(SupervisorConfig(), 1e-3)
    m = _m(1, **kw)
    assert sup.check(m) == code
    assert sup.describe(code, m)  # a message naming what was wrong


def test_stale_tolerated_up_to_max_then_fault() -> None:
    sup = Supervisor(SupervisorConfig(max_stale_periods=2, startup_grace_s=0.0), 1e-3)
    assert sup.check(_m(1)) == 0
    assert sup.check(_m(1)) == 0  # same seq: stale 1
    assert sup.check(_m(2, fresh=False)) == 0  # flagged stale: 2
    assert sup.check(_m(2)) == F_STALE  # 3rd in a row
    assert "3 periods" in sup.describe(F_STALE, _m(2))
    sup2 = Supervisor(SupervisorConfig(max_stale_periods=1, startup_grace_s=0.0), 1e-3)
    assert sup2.check(_m(1)) == 0
    assert sup2.check(_m(1)) == 0
    assert sup2.check(_m(2)) == 0  # fresh again resets the count
    assert sup2.check(_m(2)) == 0


def test_startup_grace_until_the_sensors_settle() -> None:
    """A bus still coming up, a cold process's first late periods: stale runs up to
    startup_grace_s after start are no fault until the sensors have been fresh for 10
    periods in a row (or the axis is activated); beyond the grace a stale fault that
    says so; once settled, the usual max_stale_periods."""
    cfg = SupervisorConfig(max_stale_periods=3, startup_grace_s=0.05)
    sup = Supervisor(cfg, 1e-3)
    assert [sup.check(_m(0, fresh=False)) for _ in range(50)] == [0] * 50
    assert sup.check(_m(0, fresh=False)) == F_STALE  # the 51st
    assert "not settled after start" in sup.describe(F_STALE, _m(0, fresh=False))
    sup = Supervisor(cfg, 1e-3)
    assert [sup.check(_m(k)) for k in range(1, 6)] == [0] * 5  # fresh, not yet settled
    assert [sup.check(_m(5)) for _ in range(20)] == [0] * 20  # still the grace
    assert [sup.check(_m(k)) for k in range(6, 16)] == [0] * 10  # 10 in a row: settled
    assert [sup.check(_m(15)) for _ in range(4)] == [0, 0, 0, F_STALE]
    assert "max_stale_periods=3" in sup.describe(F_STALE, _m(15))
    sup = Supervisor(cfg, 1e-3)
    sup.transition("start")
    assert sup.check(_m(1)) == 0
    sup.transition("activate")  # an active axis never has the grace
    assert [sup.check(_m(1)) for _ in range(4)] == [0, 0, 0, F_STALE]


def test_limit_clamps_and_slews() -> None:
    sup = Supervisor(SupervisorConfig(u_max=5.0, slew_v_per_s=1000.0), 1e-3)  # 1 V/period
    assert sup.limit(3.0) == 1.0
    assert sup.limit(3.0) == 2.0
    assert sup.limit(-9.0) == 1.0
    for _ in range(20):
        u = sup.limit(100.0)
    assert u == 5.0
    assert sup.limit(math.inf) == 5.0


def test_trip_latches_first_fault_until_clear() -> None:
    sup = Supervisor(SupervisorConfig(fault_reaction="hold"), 1e-3)
    sup.transition("start")
    sup.transition("activate")
    assert sup.trip(F_CONTROLLER, "nan", 7, 0.007, 0.002)
    assert not sup.trip(F_RIG_READ, "later", 8, 0.008, 0.0)  # first one wins
    assert sup.state == FAULT and sup.suppressed == 1
    f = sup.fault_dict()
    assert f == {
        "code": "controller_nonfinite",
        "message": "nan",
        "period": 7,
        "t": 0.007,
        "reaction": "hold",
    }
    assert sup.x_hold == 0.002
    assert sup.hold_u(0.001, 0.0) == pytest.approx(2000.0 * 0.001)
    sup.transition("reset")
    assert sup.state == INACTIVE and sup.fault_dict() is None
    assert sup.faults == 1 and sup.fault_counts[F_CONTROLLER] == 1


def test_only_the_transition_table_moves_the_state() -> None:
    """Every (state, event) pair: the table's target, or refused with the state kept."""
    events = ("start", "activate", "deactivate", "reset", "stop")
    for state in range(len(STATE_NAMES)):
        for event in events:
            sup = Supervisor(SupervisorConfig(), 1e-3)
            sup.state = state  # the starting point under test
            target = TRANSITIONS.get((state, event))
            if target is None:
                with pytest.raises(TransitionError) as ei:
                    sup.transition(event)
                assert ei.value.code == "bad_transition" and sup.state == state
            else:
                assert sup.transition(event) == target and sup.state == target
    # the lifecycle the module docstring draws
    assert TRANSITIONS[(UNCONFIGURED, "start")] == INACTIVE
    assert TRANSITIONS[(INACTIVE, "activate")] == ACTIVE
    assert TRANSITIONS[(ACTIVE, "deactivate")] == INACTIVE
    assert TRANSITIONS[(FAULT, "reset")] == INACTIVE
    assert (FAULT, "activate") not in TRANSITIONS  # a latched fault needs a reset


def test_measurement_faults_never_hold() -> None:
    sup = Supervisor(SupervisorConfig(fault_reaction="hold"), 1e-3)
    sup.transition("start")
    sup.transition("activate")
    sup.trip(F_RANGE, "x", 1, 0.0, 0.0)
    assert not sup.holding  # a hold needs a trustworthy measurement


def test_heartbeat_reaction_is_its_own() -> None:
    sup = Supervisor(SupervisorConfig(fault_reaction="null", heartbeat_reaction="hold"), 1e-3)
    sup.transition("start")
    sup.transition("activate")
    sup.set_host_watchdog(0.5, 1.0)
    assert not sup.heartbeat_expired(1.4)
    assert sup.heartbeat_expired(1.6)
    sup.trip(F_HEARTBEAT, "lost", 1600, 1.6, 0.003)
    assert sup.holding and sup.fault_dict()["reaction"] == "hold"


@pytest.mark.parametrize(
    ("section", "key"),
    [
        ({"stroke_min": 0.1, "stroke_max": 0.05}, "supervisor"),
        ({"u_max": 11.0}, "supervisor.u_max"),
        ({"fault_reaction": "explode"}, "supervisor.fault_reaction"),
        ({"slew_v_per_s": -1.0}, "supervisor.slew_v_per_s"),
        ({"max_stale": 3}, "supervisor.max_stale"),
    ],
)
def test_supervisor_config_errors_name_the_key(section: dict, key: str) -> None:
    with pytest.raises(ConfigError) as ei:
        config_from_dict({"supervisor": section})
    assert key in str(ei.value)
    if key == "supervisor":
        assert "stroke_min" in str(ei.value)


# --- telemetry ring -------------------------------------------------------------------


def test_fault_codes_table() -> None:
    assert FAULT_CODES[0] == "none"
    assert len(set(FAULT_CODES)) == len(FAULT_CODES)


# --- the trajectory_exceeds_capacity warning (ehss_rt.capacity), period by period ------
def test_capacity_warning_needs_a_saturated_window_and_a_growing_error() -> None:
    from ehss_rt.capacity import WARN_CAPACITY, CapacityMonitor

    m = CapacityMonitor(0.010, 1e-3)  # a window of 10 periods
    for k in range(9):  # saturated, error growing, but the window is not yet full
        assert not m.update(k * 1e-3, 12.0, 10.0, 1e-4 * (k + 1))
    assert m.update(9e-3, 12.0, 10.0, 1e-3) and m.bits == WARN_CAPACITY and m.warnings == 1
    # one period inside the limit (9 of 10 saturated) keeps it; so do a few more...
    for _ in range(5):
        assert m.update(0.01, 3.0, 10.0, 0.0)
    assert not m.update(0.01, 3.0, 10.0, 0.0)  # ...until fewer than half are saturated
    # a dip inside the limit does not restart the count (90 % of the window is enough)
    d = CapacityMonitor(0.010, 1e-3)
    raised = [d.update(0.0, 3.0 if k == 4 else 12.0, 10.0, 1e-4 * k) for k in range(10)]
    assert raised[-1] and not any(raised[:-1])
    # saturated just as long, but the error shrinks (a transient the valve is winning)
    m2 = CapacityMonitor(0.010, 1e-3)
    assert not any(m2.update(0.0, -11.0, 10.0, 1e-3 / (k + 1)) for k in range(30))
    # never saturated: never raised; off: never raised
    assert not any(CapacityMonitor(0.01, 1e-3).update(0.0, 9.9, 10.0, k) for k in range(30))
    assert not any(CapacityMonitor(0.0, 1e-3).update(0.0, 20.0, 10.0, k) for k in range(30))


def _idle_sup(max_run: int = 3, window_s: float = 0.01) -> Supervisor:
    """A started (INACTIVE) supervisor at 1 kHz: window = max(2 x max_run, 10) periods."""
    sup = Supervisor(SupervisorConfig(timing_window_s=window_s), 1e-3,
                     max_consecutive_overruns=max_run)
    sup.transition("start")
    return sup


def _feed(sup: Supervisor, k0: int, late: list[bool]) -> int:
    """Feed the loop's counters as FixedRateLoop keeps them: period k0 + i overran if
    late[i]; returns the next period. A run of max_run reports `overrun_run`."""
    tk = sup.timing
    total, in_a_row = tk._last, tk.run_now
    k = k0
    for over in late:
        tk.observe(k, total, in_a_row, sup.state == ACTIVE)
        if over:
            total += 1
            in_a_row += 1
            if in_a_row == tk.max_run:
                sup.overrun_run(k, total, in_a_row)
        else:
            in_a_row = 0
        k += 1
    tk.observe(k, total, in_a_row, sup.state == ACTIVE)
    return k


def test_overrun_runs_while_inactive_are_counted_not_latched() -> None:
    sup = _idle_sup()
    k = _feed(sup, 0, [True] * 5)  # a run of 3 (and 2 more) while inactive
    assert sup.state == INACTIVE and sup.faults == 0
    t = sup.timing.summary()
    assert t["overruns_while_idle"] == 5 and t["overrun_runs_while_idle"] == 1
    assert not t["keeping_time"] and "overruns in a row" in t["why_not"]
    # activation refused with the reason, before the rig's hook; the state is unchanged
    with pytest.raises(ServiceError) as ei:
        sup.transition("activate")
    assert ei.value.code == "not_keeping_time"
    assert "3 overruns in a row (max_consecutive_overruns), now" in ei.value.message
    assert sup.state == INACTIVE
    # a window (10 periods) on time after the run: keeping time again, activation works
    k = _feed(sup, k, [False] * 9)
    assert "periods ago" in sup.timing.refusal()
    k = _feed(sup, k, [False])
    assert sup.timing.refusal() == ""
    sup.transition("activate")
    assert sup.state == ACTIVE


def test_health_read_between_a_run_and_the_next_period_shows_its_overruns() -> None:
    """The loop reports a run as its last period ends; health (another thread) may read
    before the next period's observe: the run's overruns are counted already, and the
    refusal says "now" (it said "-1 periods ago" with no overrun counted)."""
    sup = _idle_sup(max_run=1)
    tk = sup.timing
    tk.observe(0, 0, 0, False)
    sup.overrun_run(0, 1, 1)  # period 0 overran: a run of 1, before observe(1)
    t = tk.summary()
    assert t["overrun_runs_while_idle"] == 1 and t["overruns_while_idle"] == 1, t
    assert "1 overruns in a row (max_consecutive_overruns), now" in t["why_not"], t
    tk.observe(1, 1, 1, False)  # the next period counts nothing twice
    assert tk.summary()["overruns_while_idle"] == 1


def test_an_active_axis_keeps_the_overruns_fault() -> None:
    sup = _idle_sup()
    sup.transition("activate")
    tk = sup.timing
    tk.observe(0, 0, 0, True)
    assert sup.overrun_run(0, 1, 1) is True  # the service trips F_OVERRUNS on True
    assert tk.summary()["overrun_runs_while_idle"] == 0


def test_every_other_period_late_is_not_keeping_time() -> None:
    """No run of max_run ever, but more than half of the window late: refused."""
    sup = _idle_sup(max_run=3)
    k = _feed(sup, 0, [True, True, False] * 3 + [False])  # 6 of the last 10 periods late
    assert sup.faults == 0 and sup.timing.last_run_k < 0
    why = sup.timing.refusal()
    assert why.startswith("the loop is not keeping time: 6 of the last 10 periods overran"), why
    k = _feed(sup, k, [True, False] * 5)  # exactly half of the last 10: keeping time
    assert sup.timing.refusal() == "", sup.timing.summary()


def test_no_timing_evidence_offline_is_keeping_time() -> None:
    """The offline runner drives no loop: no observation, never refused."""
    sup = Supervisor(SupervisorConfig(), 1e-3)
    sup.transition("start")
    sup.transition("activate")
    assert sup.state == ACTIVE


def test_freshness_is_reported_with_its_limit() -> None:
    sup = Supervisor(SupervisorConfig(max_stale_periods=3, startup_grace_s=0.05), 1e-3)
    assert sup.freshness() == {"settled": False, "stale_in_a_row": 0, "limit": 50,
                               "max_stale_periods": 3, "grace_periods": 50}
    for k in range(1, 11):
        sup.check(_m(k))
    sup.check(_m(10))
    assert sup.freshness()["settled"] and sup.freshness()["limit"] == 3
    assert sup.freshness()["stale_in_a_row"] == 1


def test_velocity_spans_a_tolerated_stale_run() -> None:
    """A stale sample the supervisor tolerates repeats the last x under a new stamp (a
    CAN period whose frames were late): the measured velocity waits for the next fresh
    sample and spans the whole gap. Counting the run's motion as one period's made
    velocity trips of a slow harness (0.45-0.58 m/s in the vcan suite, reference at
    3 mm/s)."""
    from ehss_rt.period import Period

    cfg = config_from_dict({"controller": {"name": "pid", "observer_bandwidth": 20.0}})
    dt = 0.05
    p = Period(cfg, dt, Supervisor(cfg.supervisor, dt))
    p.observe(Measurement(t=0.0, seq=1, x=0.0, p1=10e6, p2=10e6))
    for k in range(1, 10):  # 9 stale periods: the last sample repeated, new stamps
        p.observe(Measurement(t=k * dt, seq=1, x=0.0, p1=10e6, p2=10e6, fresh=False))
        assert p.v_meas == 0.0
    p.observe(Measurement(t=10 * dt, seq=2, x=0.005, p1=10e6, p2=10e6))
    assert p.v_meas == pytest.approx(0.005 / (10 * dt))  # 10 mm/s, not 100 mm/s
