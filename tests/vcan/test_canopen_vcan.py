"""The CANopen backend on real SocketCAN (vcan0, in the VM): the service with the canopen
library as NMT master and SYNC producer in this process, `ehss-rt rig-emulator --profile
canopen` (three LocalNodes from the shipped EDS) in another, at the 20 Hz of
deploy/vcan-canopen.toml, with the suite's harness limits (helpers_can.HARNESS: why).
candump and cansend (can-utils) sit on the same bus. Nothing is retried: a fault that
latches where the test does not inject one fails it with its message."""

from __future__ import annotations

import collections
import signal

import pytest
from ehss_drivers import cia
from ehss_drivers.canopen_rig import CanopenRig
from helpers_can import (
    ROOT,
    Candump,
    cansend,
    emulator,
    fault_code,
    harness_toml,
    on_time_errors,
    service,
    wait_for,
)

from ehss_rt.config import Config, load_config
from ehss_rt.rig import RigError
from ehss_rt.service import Service

pytestmark = pytest.mark.vcan

TOML = harness_toml(ROOT / "deploy" / "vcan-canopen.toml")
TRACK_S = 12.0
FAULT_TIMEOUT_S = 60.0


def cfg() -> Config:
    return load_config(TOML)


# Polling here reads plain attributes only (rig.count, rig.conditions(), valve_state):
# under TCG a stats() call (histogram summaries) holds the GIL the loop thread needs for
# long enough to make periods stale.


def clean(svc: Service, timeout: float = 60.0) -> None:
    """Until the loop runs clean: fresh periods, no rig condition, no fault latched."""
    rig = svc.rig
    wait_for(lambda: rig.count["fresh_periods"] >= 5, timeout, "5 fresh periods")
    wait_for(lambda: not rig.conditions(), timeout, "rig conditions to clear",
             lambda: rig.conditions())
    n = rig.count["fresh_periods"]
    wait_for(lambda: rig.count["fresh_periods"] >= n + 5, timeout, "5 more fresh periods")
    assert fault_code(svc) is None, svc.status()["fault"]


def activate(svc: Service) -> None:
    """activate, then until the valve is in DEVICE MODE ACTIVE (the state walk)."""
    clean(svc)
    svc.call("activate", timeout=30)
    wait_for(lambda: svc.rig.valve_state == "ACTIVE" or fault_code(svc) is not None, 30,
             "valve DEVICE MODE ACTIVE", lambda: svc.rig.valve_state)
    assert fault_code(svc) is None, svc.status()["fault"]


def test_bringup_tracking_candump_and_cansend_nmt_stop(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    c = cfg()
    rate = c.loop.rate_hz
    dump = Candump(vcan_channel)
    try:
        with emulator(config=TOML), service(c) as svc:
            svc.call("load_trajectory", {"spec": c.reference.model_dump(exclude_none=True)},
                     timeout=60)
            n = int(TRACK_S * rate)
            activate(svc)
            svc.call("start", timeout=30)
            k0 = svc.status()["seq"]
            wait_for(lambda: svc.status()["seq"] - k0 >= n or fault_code(svc) is not None,
                     TRACK_S * 10, f"{n} periods")
            st = svc.status()
            assert st["state"] == "active", st["fault"]
            cols, _ = svc.telemetry.read(svc.telemetry.head - int(6 * rate), int(6 * rate))
            es, xs = cols["e"], cols["x"]
            run, _ = svc.telemetry.read(svc.telemetry.head - n, n)  # the tracking
            es = on_time_errors(run["t"], run["e"], 1.0 / rate)
            # a NMT stop of the valve from can-utils: its heartbeat says stopped, the loop
            # faults, the valve sits at its fail-safe; reset restarts it (NMT start)
            cansend(vcan_channel, "000#0202")
            wait_for(lambda: fault_code(svc) is not None, FAULT_TIMEOUT_S, "a latched fault")
            stopped = svc.health()["rig"]
            syncs_sent = svc.rig.count["syncs"]  # SYNCs the driver put on the bus
            svc.call("reset", timeout=30)
            wait_for(lambda: not svc.rig.conditions(), 60, "conditions to clear")
    finally:
        dump.stop()
    # tracked the 5 mm sine with a small error, on the periods the loop kept
    assert len(es) >= 2 * rate, f"the loop kept time for only {len(es)} periods of {n}"
    assert max(abs(e) for e in es) < 1.5e-3, max(abs(e) for e in es)
    assert max(xs) - min(xs) > 4e-3
    assert "nmt_valve" in stopped["conditions"], stopped
    # --- the frames on the wire, as candump logged them
    frames = dump.frames()
    by_id = collections.defaultdict(list)
    for _, fid, data in frames:
        by_id[fid].append(data)
    # SYNC every period: the driver sent one per period of the run, and candump saw each
    assert syncs_sent >= TRACK_S * rate, syncs_sent
    assert len(by_id[0x080]) >= syncs_sent, (len(by_id[0x080]), syncs_sent)
    assert all(d == b"" for d in by_id[0x080])  # SYNC without a counter (0x1019 = 0)
    for node in (2, 3, 4):
        assert by_id[0x600 + node] and by_id[0x580 + node], node  # SDO both ways
        assert b"\x05" in by_id[0x700 + node] and b"\x00" in by_id[0x700 + node]  # hb, boot
        assert len(by_id[0x180 + node]) >= TRACK_S * rate  # TPDO1 per SYNC, EDS COB-IDs
    assert by_id[0x701] and by_id[0x000]  # our heartbeat, NMT commands
    rpdo = by_id[0x202]  # valve RPDO1: control word + spool setpoint
    assert all(len(d) == 4 for d in rpdo)
    words = collections.Counter(int.from_bytes(d[:2], "little") for d in rpdo)
    assert words[cia.CW_ACTIVE] >= TRACK_S * rate * 0.9  # device mode active while tracking
    assert words[cia.CW_DISABLED] and words[cia.CW_HOLD]  # the walk up
    valve_sw = {int.from_bytes(d[:2], "little") & 0xF for d in by_id[0x182]}
    assert {cia.SW_DISABLED, cia.SW_HOLD, cia.SW_ACTIVE} <= valve_sw
    assert b"\x02\x02" in by_id[0x000]  # cansend's NMT stop is on the wire too


def test_valve_fault_emcy_reset_then_heartbeat_loss(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    # both faults on demand, after the step before them: under TCG on a loaded host the
    # bring-up alone has taken over 15 s, so faults at times fixed at the emulator's
    # start came before the loop was clean
    with emulator(config=TOML) as emu, service(cfg()) as svc:
        clean(svc)
        rig = svc.rig
        emu.inject(signal.SIGUSR1)
        # the EMCY is the fault that latches (the valve's status word may come with it)
        wait_for(lambda: "emcy_valve" in rig.conditions(), FAULT_TIMEOUT_S, "the valve EMCY")
        wait_for(lambda: fault_code(svc) is not None, 30, "a latched fault")
        f = svc.status()["fault"]
        assert f["code"] == "rig_read" and ("emcy_valve" in f["message"]
                                            or "valve_fault" in f["message"]), f
        # the status word comes with the next TPDO: FAULT_DISABLED
        wait_for(lambda: rig.valve_state == "FAULT_DISABLED", 30, "status word FAULT_DISABLED")
        assert "valve_fault" in rig.conditions()
        assert rig.count["emcy_rx"] >= 1 and svc.status()["u"] == 0.0
        svc.call("reset", timeout=30)  # control word bit 3 rising edge: EMCY 0000, DISABLED
        wait_for(lambda: rig.valve_state == "DISABLED", 60, "valve DISABLED")
        wait_for(lambda: "emcy_valve" not in rig.conditions(), 60, "EMCY cleared")
        assert fault_code(svc) is None, svc.status()["fault"]  # the reset held
        # the emulator stops its heartbeats: the heartbeat consumer times out
        emu.inject(signal.SIGUSR2)
        wait_for(lambda: any(k.startswith("heartbeat_lost_") for k in rig.conditions()), 90,
                 "the heartbeat timeout")
        wait_for(lambda: fault_code(svc) is not None, 30, "a latched fault")
        f = svc.status()["fault"]
        assert f["code"] == "rig_read" and "heartbeat_lost_" in f["message"], f


def test_bringup_failures_are_one_clear_error(vcan_channel: str) -> None:
    with emulator("--refuse-mapping", "valve", config=TOML):
        c = cfg()
        c.rig.options["nodes"]["valve"] = {"node_id": 2, "identity": {"product_code": 0x999}}
        rig = CanopenRig.from_config(c)
        with pytest.raises(RigError) as ei:
            rig.open()
        assert ei.value.code == "wrong_identity"
        assert "valve node 2: identity 0x1018 product_code = 0x00000408" in ei.value.message
        rig = CanopenRig.from_config(cfg())
        with pytest.raises(RigError) as ei:
            rig.open()
        assert ei.value.code == "sdo_abort"
        assert "SDO abort 0x06040041" in ei.value.message and "0x1600:01" in ei.value.message
