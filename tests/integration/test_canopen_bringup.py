"""The CANopen backend against the CANopen emulator, both on the canopen library, over a
python-can ``virtual`` bus in one process (the emulator on a thread): bring-up, the
valve's device state machine, and every bring-up failure as one clear error. The same
pair over real SocketCAN (vcan, in the VM) and between processes (netns) is in
tests/vcan/test_canopen_vcan.py and tests/integration/test_canopen_netns.py."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import can
import pytest
from canopen_pair import pairs
from ehss_drivers import cia

from ehss_rt.errors import ServiceError
from ehss_rt.rig import RigError


@pytest.fixture
def pair_factory() -> Iterator[Any]:
    yield from pairs()


def test_bringup_reads_identity_maps_pdos_and_walks_the_valve_state_machine(pair_factory):
    p = pair_factory()
    p.rig.open()
    ax = p.rig.axis
    assert ax.identity["valve"]["product_code"] == 0x408  # 0x1018:02 from the EDS
    assert ax.rpdo.cob_id == 0x202 and ax.tpdo["valve"].cob_id == 0x182
    assert ax.tpdo["position"].cob_id == 0x183 and ax.tpdo["pressure"].cob_id == 0x184
    assert ax.rpdo.fields == {(0x6040, 0): 0, (0x6300, 1): 1}  # as the device read back
    assert ax.position_step_m == pytest.approx(1e-6)  # 0x6005:01 = 1000 nm
    # the emulated devices hold what the master wrote by SDO
    assert int(p.emu.valve.od(0x1017)) == 100
    assert int(p.emu.valve.od(0x1400, 5)) == 0  # the RPDO deadline runs while active only
    assert p.emu.stats()["nmt"] == dict.fromkeys(("valve", "position", "pressure"),
                                                 "operational")
    assert not p.periods(20)
    st = p.rig.stats()
    assert st["valve_state"] == "DISABLED" and st["fresh_periods"] >= 10  # first RPDO: D
    # activate: DISABLED -> HOLD -> ACTIVE, one confirmed step per period
    p.rig.on_activate()
    assert not p.periods(20, u=2.0, enable=True)
    assert p.rig.stats()["valve_state"] == "ACTIVE" and p.rig.count["dsm_steps"] == 2
    assert int(p.emu.valve.od(0x1400, 5)) == 2000  # armed by SDO at activation
    assert p.emu.sp == round(2.0 / 10.0 * cia.SPOOL_FULL_SCALE)  # 20 % of 16384
    # the pressures and the position are the plant's, through 0x9130 / 0x6004 scaling
    m = p.rig.read()
    assert 0.0 < m.p1 < 30e6 and 0.0 < m.p2 < 30e6
    assert m.x == pytest.approx(p.emu.plant.y, abs=2e-4)
    # the fault reaction: HOLD at once, setpoint no longer effective
    p.rig.safe_output()
    assert not p.periods(5, u=2.0, enable=True)
    assert p.rig.stats()["valve_state"] == "HOLD" and p.emu.sp == 0
    p.rig.on_deactivate()
    assert not p.periods(5)
    assert p.rig.stats()["valve_state"] == "DISABLED"


def test_wrong_identity_is_one_error_naming_node_object_and_values(pair_factory):
    p = pair_factory(wrong_identity=["position"])
    with pytest.raises(RigError) as ei:
        p.rig.open()
    assert ei.value.code == "wrong_identity"
    msg = ei.value.message
    assert "position node 3" in msg and "0x1018 product_code = 0x00000407" in msg
    assert "expected 0x00000406" in msg and "valve left disabled" in msg
    assert p.emu.sw == cia.SW_INIT and p.emu.cw == 0  # no control word ever reached it


def test_sdo_abort_during_mapping_names_the_object_and_abort_code(pair_factory):
    p = pair_factory(refuse_mapping=["valve"])  # nothing mapped: it must be mapped
    with pytest.raises(RigError) as ei:
        p.rig.open()
    assert ei.value.code == "sdo_abort"
    msg = ei.value.message
    assert "valve node 2: SDO abort 0x06040041" in msg
    assert "Object cannot be mapped to the PDO" in msg
    assert "writing 0x1600:01 (RPDO1 mapping 1: 0x6040:00)" in msg
    assert p.emu.stats()["nmt"]["valve"] == "pre-operational" and p.emu.cw == 0


def test_a_mapping_that_lacks_the_wanted_object_is_remapped(pair_factory):
    # REAL32 pressures are not in the pressure node's default map: it must be re-mapped
    p = pair_factory(refuse_mapping=["pressure"], options={"pressure_objects": "real"})
    with pytest.raises(RigError) as ei:
        p.rig.open()
    assert ei.value.code == "sdo_abort"
    msg = ei.value.message
    assert "pressure node 4: SDO abort 0x06040041" in msg
    assert "Object cannot be mapped to the PDO" in msg
    assert "writing 0x1A00:01 (TPDO1 mapping 1: 0x6130:01)" in msg
    assert p.emu.stats()["nmt"]["valve"] == "pre-operational" and p.emu.cw == 0


@pytest.mark.slow
def test_missing_node_and_bad_identity_config(pair_factory):
    p = pair_factory(options={"nodes": {"pressure": {"node_id": 9}}})
    with pytest.raises(RigError) as ei:
        p.rig.open()  # nobody is node 9: its NMT reset gets no boot-up
    assert ei.value.code == "node_missing" and "pressure node 9: no boot-up" in ei.value.message
    q = pair_factory(options={"nodes": {"valve": {"node_id": 2,
                                                  "identity": {"vendor_id": 0x2E}}}})
    with pytest.raises(RigError) as ei:
        q.rig.open()
    assert ei.value.code == "wrong_identity" and "vendor_id" in ei.value.message


def test_valve_fault_emcy_latches_and_reset_acknowledges_it(pair_factory):
    p = pair_factory()
    p.rig.open()
    with pytest.raises(ServiceError, match="no valve status word"):
        p.rig.on_activate()  # refused: nothing known of the valve yet
    p.periods(5)
    p.rig.on_activate()
    assert not p.periods(5, u=1.0, enable=True)
    p.emu.device_fault_now()  # the valve detects a device fault (SIGUSR1 of the app)
    errors = p.periods(5, u=1.0, enable=True)
    assert errors, "the injected valve fault raised nothing"
    errors += p.periods(5)  # the status word follows the EMCY
    text = "; ".join(e.message for e in errors)
    assert "valve node 2 emergency 0xFF00" in text and "FAULT_DISABLED" in text
    assert p.rig.read().fresh is False  # blocking while the valve is faulted
    p.rig.write(p.cmd)
    with pytest.raises(ServiceError, match="FAULT_DISABLED"):
        p.rig.on_activate()  # refused while the valve is faulted
    # reset: rising edge of control word bit 3; the valve answers EMCY 0x0000, DISABLED
    p.rig.on_reset()
    assert not p.periods(20)
    st = p.rig.stats()
    assert st["valve_state"] == "DISABLED" and st["conditions"] == [], st
    n = p.rig.count["fresh_periods"]
    assert not p.periods(10)
    assert p.rig.count["fresh_periods"] > n  # fresh samples again (not blocked)


@pytest.mark.slow
def test_rpdo_deadline_and_nmt_stop_fault_the_axis(pair_factory):
    p = pair_factory(options={"rpdo_timeout_ms": 150})
    p.rig.open()
    assert not p.periods(10)
    p.rig.on_activate()  # the deadline is armed while active
    assert not p.periods(10, u=0.5, enable=True)
    # the master goes silent (no RPDO) longer than the 0x1400:05 deadline
    time.sleep(0.5)
    for _ in range(30):
        p.rig._drain()
    assert p.emu.count["failsafe_events"] == 1 and cia.valve_faulted(p.emu.sw)
    errors = p.periods(10)
    assert any("0x8250" in e.message for e in errors), errors
    p.rig.on_reset()
    assert p.until_clear() == []
    # NMT stop of the valve from another master: its heartbeat says stopped
    stopper = can.Bus(interface="virtual", channel=p.channel)
    stopper.send(can.Message(arbitration_id=0, data=[cia.NMT_STOP, 2], is_extended_id=False))
    stopper.shutdown()
    errors = p.periods(40)
    assert any(e.code in ("nmt_valve", "stale") for e in errors), errors
    assert "nmt_valve" in p.rig.stats()["conditions"]
    p.rig.on_reset()  # restarts the node (NMT start)
    assert p.until_clear() == []
