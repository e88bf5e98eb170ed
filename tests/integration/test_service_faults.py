"""Every fault path on the real simulated rig, lock-step: the supervisor latches the fault
in the very period it happens, the safe output is applied in that period, the loop keeps
running and publishing, activation is refused until reset, and reset recovers."""

from __future__ import annotations

import pytest
from service_doubles import FaultyRig, make_service, sample, samples, wait_until

from ehss_rt import controllers
from ehss_rt.controllers.pid import PID
from ehss_rt.service import ServiceError
from ehss_rt.telemetry import ACTIVE, CONTROLLER_INDEX, FAULT, FAULT_INDEX, INACTIVE

SINE = {"spec": {"name": "exp-sine"}}


def _active_tracking(svc) -> None:
    svc.call("activate")
    svc.call("load_trajectory", SINE)
    svc.call("start")
    assert svc.wait_periods(300)


def _assert_latched(svc, code: str, period: int, null: bool = True, lag: int = 0) -> dict:
    """`lag`: periods between the fault and its first safe sample (1 for an overrun: it
    is known only once the period's work has ended, so the next period is safe)."""
    assert wait_until(lambda: svc.status()["fault"] is not None)
    f = svc.status()["fault"]
    assert f["code"] == code, f
    assert f["period"] == period
    assert f["message"]
    s = sample(svc, period + lag)
    assert s["state"] == FAULT and s["fault"] == FAULT_INDEX[code]
    if null:
        assert s["u"] == 0.0  # safe output in the same period
    # the loop keeps running and publishing
    head = svc.telemetry.head
    assert svc.wait_periods(50)
    assert svc.telemetry.head >= head + 50
    later = sample(svc, svc.telemetry.head - 1)
    assert later["state"] == FAULT
    return f


def _assert_refused_then_reset(svc) -> None:
    with pytest.raises(ServiceError) as ei:
        svc.call("activate")
    assert ei.value.code == "faulted"
    svc.rig.fault_mode = ""  # the backend recovers
    assert svc.call("reset")["state"] == "inactive"
    assert svc.wait_periods(20)
    assert svc.status()["state"] == "inactive"
    assert svc.call("activate")["state"] == "active"
    assert svc.wait_periods(20)
    assert svc.status()["state"] == "active"


@pytest.mark.parametrize(
    ("mode", "code"),
    [
        ("read_raises", "rig_read"),
        ("write_raises", "rig_write"),
        ("out_of_range", "out_of_range"),
        ("nan", "nonfinite_measurement"),
        ("status", "rig_status"),
    ],
)
def test_rig_fault_latches_in_its_period_with_valve_null(mode: str, code: str) -> None:
    svc = make_service(FaultyRig)
    try:
        _active_tracking(svc)
        nulls_before = svc.rig.safe_outputs
        svc.rig.arm(mode)
        f = _assert_latched(svc, code, svc.rig.arm_at)
        assert f["period"] == svc.rig.failed_at
        assert f["reaction"] == "null"
        assert svc.rig.safe_outputs > nulls_before  # rig.safe_output() was called
        assert svc.health()["faults"] == 1
        _assert_refused_then_reset(svc)
    finally:
        svc.stop()


def test_stale_measurement_beyond_freshness() -> None:
    svc = make_service(FaultyRig, supervisor={"max_stale_periods": 4})
    try:
        _active_tracking(svc)
        at = svc.rig.arm("stale")
        f = _assert_latched(svc, "stale", at + 4)  # 4 tolerated, the 5th trips
        assert "max_stale_periods=4" in f["message"]
        # tolerated stale periods still closed the loop
        assert sample(svc, at + 3)["state"] == ACTIVE
        _assert_refused_then_reset(svc)
    finally:
        svc.stop()


def test_consecutive_overruns_fault_and_isolated_one_does_not() -> None:
    """While ACTIVE a run of max_consecutive_overruns is the `overruns` fault; after the
    reset the loop has not kept time within timing_window_s (10 s here: 10,000 lock-step
    periods, far more than the calls below take), so activation is refused with the
    reason until that many periods pass without such a run."""
    svc = make_service(FaultyRig, loop={"max_consecutive_overruns": 3},
                       supervisor={"timing_window_s": 10.0})
    try:
        _active_tracking(svc)
        # one slow period: counted, no fault
        at = svc.rig.arm("slow", slow_periods=1)
        assert svc.wait_periods(100)
        assert svc.status()["state"] == "active"
        assert svc.health()["overruns"] >= 1
        assert sample(svc, at)["state"] == ACTIVE
        # three in a row: fault at the third
        svc.rig.fault_mode = ""
        at = svc.rig.arm("slow", slow_periods=10)
        f = _assert_latched(svc, "overruns", at + 2, lag=1)
        assert "3 consecutive overruns" in f["message"]
        with pytest.raises(ServiceError) as ei:
            svc.call("activate")
        assert ei.value.code == "faulted"
        assert svc.call("reset")["state"] == "inactive"
        with pytest.raises(ServiceError) as ei:
            svc.call("activate")
        assert ei.value.code == "not_keeping_time", ei.value
        assert "3 overruns in a row" in ei.value.message
        assert svc.status()["state"] == "inactive"
        timing = svc.health()["timing"]
        assert not timing["keeping_time"] and timing["window_periods"] == 10_000
        assert svc.wait_periods(10_000, timeout=60.0)
        assert svc.health()["timing"]["keeping_time"]
        assert svc.call("activate")["state"] == "active"
    finally:
        svc.stop()


class NanPID(PID):
    """The real PID whose output turns NaN once `poison` is set (a failing controller)."""

    poison = False

    def _step(self, s, r):  # type: ignore[no-untyped-def]
        u = super()._step(s, r)
        return float("nan") if NanPID.poison else u


@pytest.mark.parametrize("reaction", ["null", "hold"])
def test_controller_nan_faults_with_configured_reaction(monkeypatch, reaction: str) -> None:
    monkeypatch.setitem(controllers.REGISTRY, "pid", NanPID)
    NanPID.poison = False
    svc = make_service(FaultyRig, supervisor={"fault_reaction": reaction})
    try:
        _active_tracking(svc)
        k0 = svc.telemetry.head
        NanPID.poison = True
        assert wait_until(lambda: svc.status()["fault"] is not None)
        f = svc.status()["fault"]
        assert f["code"] == "controller_nonfinite" and f["reaction"] == reaction
        k = f["period"]
        assert k >= k0
        s = sample(svc, k)
        assert s["state"] == FAULT
        if reaction == "null":
            assert s["u"] == 0.0
        else:
            # hold: closed loop on the last good position with the hold law
            assert s["controller"] == CONTROLLER_INDEX["hold"]
            cols = samples(svc, k, k + 500)
            x_hold = f_x = cols["x"][0]
            assert max(abs(x - x_hold) for x in cols["x"]) < 1e-3, f_x
            assert all(st == FAULT for st in cols["state"])
        NanPID.poison = False
        svc.call("reset")
        assert svc.call("activate")["state"] == "active"
    finally:
        NanPID.poison = False
        svc.stop()


def test_host_heartbeat_loss_holds_and_latches() -> None:
    svc = make_service(FaultyRig)
    try:
        _active_tracking(svc)
        svc.call("set_host_watchdog", {"timeout_s": 1.0})
        # heartbeats keep it alive: a call returns within a period or two of loop time
        t0 = svc.status()["t"]
        while svc.status()["t"] - t0 < 3.0:
            svc.call("heartbeat")
        assert svc.status()["state"] == "active"
        # the commander dies
        k0 = svc.telemetry.head
        assert wait_until(lambda: svc.status()["fault"] is not None)
        f = svc.status()["fault"]
        assert f["code"] == "host_heartbeat" and f["reaction"] == "hold"
        assert f["period"] > k0
        cols = samples(svc, f["period"], f["period"] + 300)
        assert max(abs(x - cols["x"][0]) for x in cols["x"]) < 1e-3  # holds position
        # it latches: a late heartbeat does not resume motion
        svc.call("heartbeat")
        assert svc.wait_periods(10)
        assert svc.status()["state"] == "fault"
        svc.call("reset")
        svc.call("set_host_watchdog", {"timeout_s": None})
        assert svc.call("activate")["state"] == "active"
    finally:
        svc.stop()


def test_exception_in_pipeline_is_an_internal_fault_not_a_crash(monkeypatch) -> None:
    svc = make_service(FaultyRig)
    try:
        _active_tracking(svc)

        def broken(t, r):  # type: ignore[no-untyped-def]
            raise ZeroDivisionError("boom")

        monkeypatch.setattr(svc.core.selector, "sample", broken)
        assert wait_until(lambda: svc.status()["fault"] is not None)
        f = svc.status()["fault"]
        assert f["code"] == "internal" and "boom" in f["message"]
        assert svc.wait_periods(20) and svc.running
        assert sample(svc, f["period"])["u"] == 0.0
    finally:
        svc.stop()


def test_velocity_trip(monkeypatch) -> None:
    svc = make_service(FaultyRig, supervisor={"velocity_trip": 0.02})
    try:
        svc.call("activate")
        svc.call("load_trajectory", SINE)  # 31 mm/s peak > 20 mm/s trip
        svc.call("start")
        assert wait_until(lambda: svc.status()["fault"] is not None)
        assert svc.status()["fault"]["code"] == "velocity"
        assert svc.status()["state"] == "fault"
        assert sample(svc, svc.status()["fault"]["period"])["state"] == FAULT
    finally:
        svc.stop()


def test_deactivate_nulls_the_valve_never_leaves_last_command() -> None:
    svc = make_service(FaultyRig)
    try:
        _active_tracking(svc)
        n0 = svc.rig.safe_outputs
        svc.call("deactivate")
        k = svc.telemetry.head
        cols = samples(svc, k, k + 20)
        assert all(u == 0.0 for u in cols["u"])
        assert all(s == INACTIVE for s in cols["state"])
        assert svc.rig.safe_outputs == n0 + 1
        assert svc.rig._u == 0.0
    finally:
        svc.stop()


def test_overruns_while_inactive_are_counted_in_health_never_latched() -> None:
    """Idle is not a fault: the same 10-period stall that faults an active axis is, on
    an inactive one (valve null), counted in health's `timing` and latches nothing; the
    activation it refuses names the reason, and works once the loop keeps time.

    A run is 8 overruns in a row: the injected stall (10 slow periods) makes one, a
    loaded machine's does not. With 3, a CI run beside two lock-step processes made a
    run of 3 slow lock-step periods on its own 3.3 s before the second activation, which
    the 10 s window then refused. The second activation waits (bounded) until health says
    the loop keeps time, the condition it is about."""
    svc = make_service(FaultyRig, loop={"max_consecutive_overruns": 8},
                       supervisor={"timing_window_s": 10.0})
    try:
        assert svc.wait_periods(50)
        at = svc.rig.arm("slow", slow_periods=10)
        assert wait_until(lambda: svc.k > at + 12)
        assert svc.wait_periods(5)
        st, h = svc.status(), svc.health()
        assert st["state"] == "inactive" and st["fault"] is None, st["fault"]
        assert h["faults"] == 0 and h["overruns"] >= 10, h["loop"]
        t = h["timing"]
        assert t["overruns_while_idle"] >= 10 and t["overrun_runs_while_idle"] >= 1, t
        assert not t["keeping_time"] and "8 overruns in a row" in t["why_not"], t
        with pytest.raises(ServiceError) as ei:
            svc.call("activate")
        assert ei.value.code == "not_keeping_time", ei.value
        assert "8 overruns in a row" in ei.value.message, ei.value
        assert svc.status()["state"] == "inactive"
        assert svc.wait_periods(10_000, timeout=60.0)
        assert wait_until(lambda: svc.health()["timing"]["keeping_time"], timeout=60.0)
        assert svc.call("activate")["state"] == "active"
        assert svc.health()["faults"] == 0
    finally:
        svc.stop()
