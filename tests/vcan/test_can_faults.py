"""On real SocketCAN (vcan0): frames injected with `cansend` (can-utils) on the sensor's
ID are rejected, counted, and fault the loop when they repeat; killing the emulator
faults the loop within the freshness limit and leaves the valve at null."""

from __future__ import annotations

import pytest
from ehss_drivers import frames as F
from helpers_can import cansend, emulator, fault_code, service, settle, wait_for

pytestmark = pytest.mark.vcan

FAULT_TIMEOUT_S = 60.0


def _position_frame(raw_le: bytes, counter: int) -> str:
    """cansend syntax for a SensorPosition frame (ID from the DBC) with given bytes."""
    pid = F.FrameCodec().position_id
    return f"{pid:03X}#{(raw_le + bytes([counter % 256, 0])).hex().upper()}"


@pytest.mark.parametrize(
    ("case", "counter_key"),
    [
        ("wrong_length", "rejected_length"),
        ("out_of_range", "rejected_range"),
        ("stale_counter", "rejected_counter"),
    ],
)
def test_cansend_bad_sensor_frames_are_rejected_and_fault_the_loop(
    vcan_channel: str, can_utils: dict[str, str], case: str, counter_key: str
) -> None:
    with emulator(), service() as svc:
        settle(svc)
        rig = svc.rig
        limit = rig.opts.reject_limit
        if case == "wrong_length":
            frame = f"{rig.codec.position_id:03X}#0102"  # 2 bytes, the DBC says 6
        elif case == "out_of_range":
            # raw 0x7fffffff = 2147 m: outside the DBC's [-1000, 1000] mm
            frame = _position_frame(b"\xff\xff\xff\x7f", rig.counter)
        else:
            # a counter just beyond late_window SYNCs old: neither this period's nor a
            # late answer until the counter wraps (250 - late_window periods later: 186
            # at the harness's 64, 9.3 s), far longer than sending takes
            age = rig.opts.late_window + 6
            frame = _position_frame(b"\x10\x00\x00\x00", rig.counter - age)
        cansend(vcan_channel, frame, times=limit + 2)
        wait_for(lambda: fault_code(svc) is not None, FAULT_TIMEOUT_S, "a latched fault")
        f = svc.status()["fault"]
        stats = svc.health()["rig"]
        # the driver raised RigError("rejects") (rig_read) or its status bit did (rig_status)
        assert f["code"] in ("rig_read", "rig_status"), (f, stats, svc.health()["loop"])
        assert stats[counter_key] >= limit, stats
        assert svc.status()["u"] == 0.0
        # the period's real frames kept coming: the rejects, not staleness, faulted it
        assert stats["fresh_periods"] > 0


def test_unknown_id_from_cansend_is_ignored_and_counted(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    with emulator(), service() as svc:
        settle(svc)
        cansend(vcan_channel, "555#DEADBEEF", times=10)
        wait_for(lambda: svc.health()["rig"]["unknown_ids"] >= 10, 30.0, "10 unknown IDs")
        assert fault_code(svc) is None, svc.status()["fault"]


def test_killing_the_emulator_faults_within_the_freshness_limit(
    vcan_channel: str, can_utils: dict[str, str]
) -> None:
    with emulator() as emu, service() as svc:
        settle(svc)
        svc.call("activate", timeout=30)
        assert svc.status()["state"] == "active"
        fresh_before = svc.health()["rig"]["fresh_periods"]
        emu.kill()  # SIGKILL: no goodbye frames
        wait_for(lambda: fault_code(svc) is not None, FAULT_TIMEOUT_S, "a latched fault")
        f = svc.status()["fault"]
        limit = svc.config.supervisor.max_stale_periods
        assert f["code"] == "stale", f
        # the first period beyond the freshness limit latched it
        assert f"for {limit + 1} periods" in f["message"], f["message"]
        assert f["reaction"] == "null" and svc.status()["u"] == 0.0
        assert svc.health()["rig"]["fresh_periods"] >= fresh_before
