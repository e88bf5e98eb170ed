"""Each vendor personality of the CANopen emulator (ehss_sim.canopen_personality) against
the driver, in one process over python-can ``virtual``: bring-up, tracking, a clean stop
(the valve DISABLED, never faulted) and a restart with no reset. The same with real
processes over udp_multicast (three of them): test_canopen_personalities_netns.py."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from canopen_pair import Pair, pairs
from ehss_drivers import cia
from ehss_drivers.canopen_rig import CanopenRig

from ehss_rt.rig import RigError

DEADLINE_MS = 500  # the RPDO deadline: far above a descheduled test thread (tens of ms)
ONE_CHANNEL = {"nodes": {"pressure": {"node_id": 4, "eds": "pressure-cia404-1ch.eds"},
                         "pressure2": {"node_id": 5, "eds": "pressure-cia404-1ch.eds"}}}
POSITION_6020 = {"nodes": {"position": {"node_id": 3, "eds": "position-cia406-6020.eds"}}}
# personality -> options of both ends (the bus layout the config describes)
CASES: dict[str, dict[str, Any]] = {
    "reference": {},
    "fault-hold": {},
    "fixed-mapping": {},
    "timer-sync": {},
    "timer-fixed": {},
    "position-2um": {},
    "pressure-2dec": {},
    "no-rtr": {},
    "position-6020": POSITION_6020,
    "pressure-1ch": ONE_CHANNEL,
}


@pytest.fixture
def pair_factory() -> Iterator[Any]:
    yield from pairs()


def track(p: Pair, n: int = 30) -> None:
    assert not p.periods(5)
    p.rig.on_activate()
    assert not p.periods(n, u=1.0, enable=True)
    assert p.emu.stats()["valve_state"] == "ACTIVE"
    m = p.rig.read()
    p.rig.write(p.cmd)
    plant = p.emu.plant
    step = p.rig.axis.position_step_m
    assert m.x == pytest.approx(plant.y, abs=2 * step + 2e-4)  # one period of motion
    assert m.p1 == pytest.approx(plant.p1, rel=0.05) and m.p2 == pytest.approx(plant.p2,
                                                                               rel=0.05)
    assert p.rig.count["rejected_repeated"] == 0 and p.rig.count["rejected_length"] == 0


# ~2.2 s each (bring-up, tracking, stop and restart twice; measured on a quiet 2-core
# machine): `make test-fast` runs the reference personality, `make test-host` all of them
@pytest.mark.parametrize("name", [
    pytest.param(n, marks=() if n == "reference" else pytest.mark.slow) for n in CASES])
def test_bringup_tracking_stop_restart(pair_factory, name):
    p: Pair = pair_factory(personality=name, both=CASES[name],
                           options={"rpdo_timeout_ms": DEADLINE_MS})
    for _ in range(2):  # start, track, stop; start again against the same devices
        p.rig.open()
        track(p)
        p.rig.close()
        time.sleep(1.5 * DEADLINE_MS / 1000)  # past the valve's RPDO deadline
        st = p.emu.stats()
        assert st["valve_state"] == "DISABLED", st["state_log"]
        assert st["valve_faults"] == 0 and st["emcy_log"] == [], st
        assert p.rig.stats()["stop"]["valve_state"] == "DISABLED"
        p.rig = CanopenRig.from_config(p.cfg)
    checks = PERSONALITY_CHECKS.get(name)
    if checks is not None:
        p.rig.open()
        checks(p)


def _fixed(p: Pair) -> None:
    assert not any("re-mapped" in f for f in p.rig.axis.found)  # kept what it maps


def _timer_sync(p: Pair) -> None:
    assert p.rig.axis.timer_roles == frozenset()  # the timers were written 0
    n = p.emu.count["timer_tpdos"]
    p.periods(20)
    assert p.emu.count["timer_tpdos"] == n


def _timer_fixed(p: Pair) -> None:
    assert p.rig.axis.timer_roles == {"position"}
    assert any("event timer" in f and "accepted" in f for f in p.rig.axis.found)
    assert not p.periods(30)
    assert p.rig.count["timer_frames"] > 0 and p.rig.count["rejected_repeated"] == 0


def _step(p: Pair) -> None:
    assert p.rig.axis.position_step_m == pytest.approx(2e-6)  # 0x6005:01 read, not the EDS


def _decimals(p: Pair) -> None:
    assert p.rig.axis.pressure_scale == pytest.approx((1e3, 1e3))  # bar / 10**2


def _no_rtr(p: Pair) -> None:
    cob = int(p.emu.dev["position"].od(0x1800, 1))
    assert cob & cia.PDO_NO_RTR and not cob & cia.PDO_COB_INVALID


def _position_6020(p: Pair) -> None:
    assert p.rig.axis.position_key == (cia.OD_POSITION_CH, 1)


def _one_channel(p: Pair) -> None:
    ax = p.rig.axis  # kept as shipped: 0x9130:01 + status byte 0x6150:01 (DST P92C)
    assert ax.pressure_keys == (("pressure", (cia.OD_AI_PV_INT, 1)),
                                ("pressure2", (cia.OD_AI_PV_INT, 1)))
    assert ax.tpdo["pressure2"].fields == {(cia.OD_AI_PV_INT, 1): 0, (0x6150, 1): 1}
    assert ax.pressure_scale == pytest.approx((1e4, 1e4))  # bar (0x6131) / 10**1 (0x6132)


PERSONALITY_CHECKS = {
    "fixed-mapping": _fixed, "timer-sync": _timer_sync, "timer-fixed": _timer_fixed,
    "position-2um": _step, "pressure-2dec": _decimals, "no-rtr": _no_rtr,
    "position-6020": _position_6020, "pressure-1ch": _one_channel,
}


def test_fixed_mapping_without_the_wanted_object_is_one_clear_error(pair_factory):
    p: Pair = pair_factory(personality="fixed-mapping", options={"pressure_objects": "real"})
    with pytest.raises(RigError) as ei:
        p.rig.open()
    msg = ei.value.message
    assert ei.value.code == "mapping_refused", msg
    assert "fixed PDO mapping" in msg and "0x06010002 (Attempt to write a read only" in msg
    assert "0x9130:01" in msg and "0x6130:01" in msg  # what it carries, what is needed


def test_one_channel_nodes_remapped_to_integer16(pair_factory):
    p: Pair = pair_factory(personality="pressure-1ch", both=ONE_CHANNEL,
                           options={"pressure_objects": "integer16"})
    p.rig.open()
    assert p.rig.axis.pressure_keys[1] == ("pressure2", (cia.OD_AI_PV_INT16, 1))
    assert any("pressure2 node 5: TPDO1 re-mapped" in f for f in p.rig.axis.found)
    track(p)


def test_every_personality_is_tested_and_named_by_the_emulators_help():
    import argparse

    from ehss_sim.canopen_personality import PERSONALITIES

    from ehss_rt.cli import emulator

    assert set(CASES) == set(PERSONALITIES)
    parser = argparse.ArgumentParser()
    emulator.add_parser(parser.add_subparsers())
    sub = parser._subparsers._group_actions[0].choices["rig-emulator"]  # type: ignore[union-attr]
    text = " ".join(sub.format_help().split())
    missing = [n for n in PERSONALITIES if n not in text]
    assert not missing, f"`ehss-rt rig-emulator --help` does not name {missing}"
