"""The CANopen axis' lifecycle both ways, looking at the emulated valve after each step:
a clean stop, a fault reaction and a crash leave it in a defined state (never a fault of
our own making), and a start brings it from any state to DISABLED, clearing a fault only
where ``start_fault_clear`` allows and saying what it found. Driver and emulator share a
python-can ``virtual`` bus in one process (the emulator on a thread, as
test_canopen_bringup.py); the emulator applies RPDOs per their transmission type and
keeps the valve's state machine across NMT reset communication, as real valves do."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest
from canopen_pair import Pair, pairs
from ehss_drivers import cia
from ehss_drivers.canopen_rig import CanopenRig

from ehss_rt.rig import RigError

DEADLINE_MS = 500  # the RPDO deadline: far above a descheduled test thread (tens of ms)


@pytest.fixture
def pair_factory() -> Iterator[Any]:
    yield from pairs()


def opened(pair_factory: Any, options: dict | None = None, **emulator: Any) -> Pair:
    p: Pair = pair_factory(options={"rpdo_timeout_ms": DEADLINE_MS, **(options or {})},
                           **emulator)
    p.rig.open()
    return p


def active(p: Pair) -> None:
    assert not p.periods(5)
    p.rig.on_activate()
    assert not p.periods(10, u=1.0, enable=True)
    assert p.emu.stats()["valve_state"] == "ACTIVE"


def past_deadline(p: Pair) -> None:
    """Longer than the RPDO deadline with no RPDO: a valve still monitoring would fault."""
    time.sleep(1.5 * DEADLINE_MS / 1000)


def assert_never_faulted(p: Pair) -> None:
    st = p.emu.stats()
    assert st["valve_faults"] == 0 and st["emcy_log"] == [], st
    assert not any(s.startswith("FAULT") for s in st["state_log"]), st["state_log"]


def test_clean_stop_from_active_leaves_the_valve_disabled(pair_factory):
    p = opened(pair_factory)
    active(p)
    p.rig.close()
    past_deadline(p)
    st = p.emu.stats()
    assert st["valve_state"] == "DISABLED", st["state_log"]
    assert st["nmt"] == dict.fromkeys(("valve", "position", "pressure"), "pre-operational")
    assert_never_faulted(p)
    report = p.rig.stats()["stop"]
    assert report["valve_state"] == "DISABLED", report
    assert "valve RPDO deadline off" in report["steps"]
    assert p.emu.rx_timeout == math.inf  # disarmed before the final control word
    assert p.rig.count["final_syncs"] >= 1  # the final RPDO is synchronous: a SYNC after


def test_fault_reaction_holds_then_stop_disables(pair_factory):
    p = opened(pair_factory, personality="fault-hold")
    active(p)
    p.rig.safe_output()  # the supervisor's fault reaction (fault_reaction = hold)
    assert not p.periods(5, u=1.0, enable=True)
    assert p.emu.stats()["valve_state"] == "HOLD" and p.emu.sp == 0
    p.rig.close()
    past_deadline(p)
    assert p.emu.stats()["valve_state"] == "DISABLED"
    assert_never_faulted(p)


def test_async_rpdo_is_applied_on_receipt_and_stop_needs_no_sync(pair_factory):
    p = opened(pair_factory, options={"rpdo_transmission": "async"})
    active(p)
    assert p.emu.count["rpdo_applied_at_receipt"] > 0 and not p.emu.valve.rpdo_sync
    p.rig.close()
    past_deadline(p)
    assert p.emu.stats()["valve_state"] == "DISABLED"
    assert p.rig.count["final_syncs"] == 0
    assert_never_faulted(p)


def crash(p: Pair) -> None:
    """The service dies: no final control word, no NMT, the bus just goes away."""
    assert p.rig.bus is not None
    p.rig.bus.shutdown()
    p.rig.is_open = False
    p.rig.bus = None


def test_crash_leaves_the_valve_to_its_deadline_and_a_restart_clears_it(pair_factory):
    p = opened(pair_factory, {"consumer_heartbeat_ms": 0})  # the deadline alone
    active(p)
    crash(p)
    past_deadline(p)
    st = p.emu.stats()
    assert st["valve_state"] == "FAULT_DISABLED" and st["emcy_log"][0].startswith("0x8250")
    # restart: the valve kept FAULT_DISABLED across NMT reset communication; its newest
    # error is a communication error, cleared by default (start_fault_clear)
    p.rig = CanopenRig.from_config(p.cfg)
    p.rig.open()
    found = "; ".join(p.rig.axis.found)
    assert "found in FAULT_DISABLED" in found and "0x8250 RPDO timeout" in found, found
    assert "cleared (start_fault_clear = communication)" in found
    assert not p.periods(10)
    assert p.rig.stats()["conditions"] == []
    active(p)


def test_crash_while_inactive_leaves_the_valve_disabled(pair_factory):
    p = opened(pair_factory, {"consumer_heartbeat_ms": 0})  # the valve does not watch us
    assert not p.periods(10)
    crash(p)
    past_deadline(p)  # no deadline while inactive: nothing to latch
    assert p.emu.stats()["valve_state"] == "DISABLED"
    assert_never_faulted(p)


@pytest.mark.parametrize("state", ["ACTIVE", "FAULT_DISABLED", "FAULT_HOLD"])
def test_start_from_a_state_left_by_a_previous_master(pair_factory, state):
    p = opened(pair_factory, initial_valve_state=state)
    found = "; ".join(p.rig.axis.found)
    assert f"found in {state}" in found, found
    assert p.emu.stats()["valve_state"] == "DISABLED"  # by SDO, before any PDO
    assert not p.periods(10)
    assert p.rig.stats()["conditions"] == []
    active(p)


def test_a_device_fault_found_at_start_is_reported_not_cleared(pair_factory):
    p = opened(pair_factory, initial_valve_state="FAULT_DISABLED",
               options={"start_fault_clear": "never"})
    assert p.emu.stats()["valve_state"] == "FAULT_DISABLED"
    errors = p.periods(3)
    assert errors and errors[0].code == "valve_fault", errors
    assert "not cleared (start_fault_clear = never)" in errors[0].message
    assert "0x8250 RPDO timeout" in errors[0].message
    p.rig.on_reset()  # the operator's reset: the state's own transition (TR10)
    assert p.until_clear() == []
    assert p.emu.stats()["valve_state"] == "DISABLED"


def test_reset_from_fault_hold_takes_its_own_transition(pair_factory):
    p = opened(pair_factory, personality="fault-hold")
    active(p)
    p.emu.fault_request = cia.EMCY_DEVICE_SPECIFIC  # a device fault while ACTIVE
    errors = p.periods(5, u=1.0, enable=True)
    assert p.emu.stats()["valve_state"] == "FAULT_HOLD"  # Moog TR8 -> TR9
    assert any("0xFF00" in e.message for e in errors + p.periods(5)), errors
    p.rig.on_reset()
    assert p.until_clear() == []
    log = p.emu.stats()["state_log"]
    assert log[-3:] == ["FAULT_HOLD", "HOLD", "DISABLED"], log  # TR11, then TR6


def test_a_node_that_reboots_mid_bringup_is_configured_again(pair_factory):
    p = opened(pair_factory, reboot_on_sdo={"position": 6})
    found = "; ".join(p.rig.axis.found)
    assert "position node 3: rebooted (boot-up) during bring-up" in found, found
    assert p.emu.stats()["nmt"]["position"] == "operational"
    assert not p.periods(10)
    assert p.rig.stats()["conditions"] == []


def test_stop_then_restart_three_times(pair_factory):
    p = opened(pair_factory)
    for _ in range(3):
        active(p)
        p.rig.close()
        past_deadline(p)
        assert p.emu.stats()["valve_state"] == "DISABLED"
        p.rig = CanopenRig.from_config(p.cfg)
        p.rig.open()
    assert_never_faulted(p)


def test_sample_time_is_the_sync_not_the_arrival(pair_factory):
    p = opened(pair_factory, options={"response_timeout_s": 0.05},
               faults={"delay_s": 0.004})  # every answer 4 ms after its SYNC
    ts, syncs = [], []
    for _ in range(10):
        m = p.rig.read()
        p.rig.write(p.cmd)
        if m.fresh:
            ts.append(m.t)
            syncs.append(p.rig._t_sync - p.rig._t0)
    assert len(ts) >= 5
    assert ts == syncs  # the nominal sampling instant, exactly
    arrival = p.rig.stats()["tpdo_arrival_us"]
    assert arrival["p50"] >= 4000.0, arrival  # the arrival jitter, measured and reported


def test_emcy_warning_is_shown_an_error_latched(pair_factory):
    p = opened(pair_factory)
    assert not p.periods(5)
    other = can.Bus(interface="virtual", channel=p.channel)
    try:  # position node 3: a warning (error register 0), then an error (register 0x09)
        other.send(can.Message(arbitration_id=0x83, data=bytes([0x10, 0x42, 0, 0, 0, 0, 0, 0]),
                               is_extended_id=False))
        assert not p.periods(5)
        assert "0x4210 temperature" in p.rig.stats()["warnings"][0]
        other.send(can.Message(arbitration_id=0x83, data=bytes([0x10, 0x42, 9, 0, 0, 0, 0, 0]),
                               is_extended_id=False))
        errors: list[RigError] = p.periods(5)
    finally:
        other.shutdown()
    assert errors and errors[0].code == "emcy_position", errors
    assert "emcy_position" in p.rig.stats()["conditions"]


def test_segmented_sdo_reads_the_device_names(pair_factory):
    p = opened(pair_factory)
    names = p.rig.stats()["device_names"]
    assert names["valve"] == "ehss emulated servo valve (CiA 408)"  # > 4 bytes: segmented
    assert set(names) == {"valve", "position", "pressure"}


def test_a_stale_period_repeats_the_last_sample_with_its_time(pair_factory):
    """A stale sample the supervisor tolerates is observed: were it stamped anew, the
    velocity over the next fresh one would divide all the motion since by one period
    (the velocity trips the netns runs showed after 12 stale periods)."""
    p = opened(pair_factory)
    assert not p.periods(5)
    m = p.rig.read()
    p.rig.write(p.cmd)
    assert m.fresh
    t, x = m.t, m.x
    p.emu.stop()  # the devices go silent
    p.thread.join(60)
    assert not p.thread.is_alive()
    p.rig._drain()  # what they sent before
    m = p.rig.read()
    assert not m.fresh and m.t == t and m.x == x


# ---------------------------------------------------------------- our heartbeat watched
WATCH_MS = 500  # consumer heartbeat time: far above a descheduled test thread


def until_heartbeat_lost(p: Pair, seconds: float = 10.0) -> dict[str, Any]:
    """The emulator's stats once a device has taken our heartbeat for lost (its thread
    checks when it gets the CPU: the time is in the event, not under test here)."""
    deadline = time.monotonic() + seconds
    while not (st := p.emu.stats())["heartbeat_lost"] and time.monotonic() < deadline:
        time.sleep(0.05)
    return st


def silent_ms(event: str) -> float:
    return float(event.split("silent ")[1].split(" ms")[0])


def test_bringup_sets_the_heartbeat_watch_where_devices_have_it(pair_factory):
    p = opened(pair_factory, {"consumer_heartbeat_ms": WATCH_MS, "error_behaviour": "stopped"})
    found = "; ".join(p.rig.axis.found)
    assert f"valve node 2: watches this master's heartbeat ({WATCH_MS} ms, 0x1016:01), " \
        "then stopped" in found, found
    # the sensors' EDS have no 0x1016: said, not a failure
    assert "position node 3: no consumer heartbeat 0x1016" in found, found
    assert "pressure node 4: no consumer heartbeat 0x1016" in found, found
    assert p.emu.valve.consumer == {1: (1, WATCH_MS / 1000)}  # what the valve holds
    assert p.emu.valve.behaviour == cia.ERROR_BEHAVIOUR["stopped"]
    assert p.rig.axis.watch == {"valve": 1}


def test_a_device_without_0x1016_fails_when_the_config_demands_it(pair_factory):
    p = pair_factory(options={"consumer_heartbeat_required": ["valve", "position"]})
    with pytest.raises(RigError) as e:
        p.rig.open()
    assert e.value.code == "heartbeat_consumer"
    assert "position node 3: no consumer heartbeat 0x1016" in e.value.message


def test_clean_stop_ends_the_watch_and_leaves_the_valve_disabled(pair_factory):
    p = opened(pair_factory, {"consumer_heartbeat_ms": WATCH_MS})
    active(p)
    p.rig.close()
    time.sleep(2 * WATCH_MS / 1000)  # our heartbeat has ended: a watching valve faults
    st = p.emu.stats()
    assert st["heartbeat_lost"] == [] and p.emu.valve.consumer == {}
    steps = p.rig.stats()["stop"]["steps"]
    # first thing, from the cyclic path while our heartbeat is fresh; confirmed later
    assert steps[0] == "valve consumer heartbeat off", steps
    assert "valve consumer heartbeat off (confirmed)" in steps, steps
    assert st["valve_state"] == "DISABLED"
    assert_never_faulted(p)


@pytest.mark.parametrize("behaviour", ["pre-operational", "stopped"])
def test_crash_while_active_the_valve_reacts_to_our_lost_heartbeat(pair_factory, behaviour):
    """No RPDO deadline: only the heartbeat watch sees the crash."""
    p = opened(pair_factory, {"rpdo_timeout_ms": 0, "consumer_heartbeat_ms": WATCH_MS,
                              "error_behaviour": behaviour})
    active(p)
    crash(p)
    st = until_heartbeat_lost(p)
    assert st["heartbeat_lost"], st
    assert silent_ms(st["heartbeat_lost"][0]) >= WATCH_MS  # its consumer time, not earlier
    assert st["valve_state"] == "FAULT_DISABLED", st["state_log"]
    assert st["emcy_log"][0].startswith("0x8130"), st["emcy_log"]  # heartbeat, no 0x8250
    assert st["nmt"]["valve"] == behaviour  # its error behaviour 0x1029:01
    assert st["nmt"]["position"] == "operational"  # no 0x1016: nothing to react to
    # restart: the fault is a communication error, cleared by default, and said
    p.rig = CanopenRig.from_config(p.cfg)
    p.rig.open()
    found = "; ".join(p.rig.axis.found)
    assert "found in FAULT_DISABLED" in found and "0x8130 heartbeat" in found, found
    assert not p.periods(10)
    assert p.rig.stats()["conditions"] == []
    active(p)


def test_crash_while_inactive_the_watching_valve_faults_disabled(pair_factory):
    p = opened(pair_factory, {"consumer_heartbeat_ms": WATCH_MS})
    assert not p.periods(10)
    crash(p)
    st = until_heartbeat_lost(p)
    assert st["valve_state"] == "FAULT_DISABLED", st["state_log"]  # spool at fail-safe
    assert st["emcy_log"] and st["emcy_log"][0].startswith("0x8130"), st


# ---------------------------------------------------------------- local mode 0x604F
def test_a_valve_in_local_mode_is_given_to_the_bus_where_it_allows(pair_factory):
    p = opened(pair_factory, valve_local="selectable")
    found = "; ".join(p.rig.axis.found)
    assert "valve node 2: was in local mode (0x604F): set to bus" in found, found
    assert p.emu.local is False
    assert not p.periods(5)
    active(p)


def test_a_valve_held_in_local_mode_is_refused_and_left_alone(pair_factory):
    p = pair_factory(valve_local="fixed")
    with pytest.raises(RigError) as e:
        p.rig.open()
    assert e.value.code == "valve_local", e.value
    msg = e.value.message
    assert "valve node 2: valve in local mode (status word 0x0018 bit 4" in msg, msg
    assert "0x08000021" in msg and "local control" in msg, msg
    st = p.emu.stats()
    assert st["local"] is True and st["valve_state"] == "INIT", st  # nothing sent to it
    assert set(st["nmt"].values()) == {"pre-operational"}  # never started


def test_a_late_answer_of_a_timer_device_is_late_not_lost(pair_factory):
    """Every SYNC answer 30 ms late (after the 5 ms window) while the position
    transducer also sends on its 10 ms timer: each period's missing frames come later,
    the timer device's too (the first of its frames after a missed answer), so none
    counts as lost (frames_missing - late) in the bench. (The emulator delays by
    sleeping after the SYNC: a timer frame falls in a window only when it was due at
    the SYNC, so the position's answer is missing in most periods.)"""
    p = opened(pair_factory, {"response_timeout_s": 0.005}, personality="timer-fixed",
               faults={"delay_s": 0.03})
    assert p.rig.axis.timer_roles == {"position"}
    for _ in range(16):
        p.rig.read()  # drains the frames of the period before, then waits 5 ms
        p.rig.write(p.cmd)
        time.sleep(0.1)  # the late answers (and timer frames) are in before the next
    c = p.rig.count
    assert c["stale_periods"] == 16 and c["frames_missing"] > 2 * 16, c  # position too
    outstanding = bin(p.rig._outstanding).count("1")  # the last period's, not drained
    assert c["frames_missing"] - c["late"] == outstanding, c
    assert c["timer_frames"] > 0, c


def test_the_watch_must_outlast_our_heartbeat_period():
    from ehss_drivers.canopen_options import parse_canopen_options

    from ehss_rt.config import ConfigError

    assert parse_canopen_options({}).consumer_heartbeat_ms == 500
    with pytest.raises(ConfigError) as e:
        parse_canopen_options({"consumer_heartbeat_ms": 100, "own_heartbeat_s": 0.1})
    assert "must exceed this master's heartbeat period" in str(e.value)


def test_a_burst_of_late_answers_of_a_timer_device_is_late_not_lost(pair_factory):
    """Three SYNCs in a row unanswered in their windows (the emulator, 30 ms per answer,
    falls behind), then their answers in a burst between windows: from the device that
    also sends on its timer every one of them counts late too, not one."""
    p = opened(pair_factory, {"response_timeout_s": 0.005}, personality="timer-fixed",
               faults={"delay_s": 0.03})
    for _ in range(4):
        for _ in range(3):
            p.rig.read()
            p.rig.write(p.cmd)
        time.sleep(0.3)  # the three answers of each device (and timer frames) come in
    p.rig.read()  # drains them
    p.rig.write(p.cmd)
    c = p.rig.count
    outstanding = bin(p.rig._outstanding).count("1")  # the last period's, not drained
    assert c["frames_missing"] >= 2 * 12, c
    assert c["frames_missing"] - c["late"] == outstanding, c
