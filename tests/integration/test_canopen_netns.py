"""Service and CANopen rig emulator in two processes over python-can udp_multicast, inside
a private network namespace the test creates and deletes: `ehss-rt rig-emulator --profile
canopen` and `ehss-rt serve --activate` (the canopen library brings the axis up, the
service walks the valve to ACTIVE and tracks)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP
from test_can_netns import RATE, run_pair

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def write_config(tmp_path: Path, **emulator: Any) -> Path:
    # function across processes, not timing: on a loaded 2-core host either process can
    # be descheduled for tens of ms, so the freshness limit is 100 ms (20 periods)
    data = {
        "rig": {"backend": "canopen",
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "rpdo_timeout_ms": 500,
                            "heartbeat_timeout_s": 1.0, "emulator": emulator}},
        "loop": {"rate_hz": RATE},
        "supervisor": {"max_stale_periods": 20},
        "controller": {"name": "pid", "observer_bandwidth": 100.0},
        "reference": {"name": "exp-sine", "params": {"frequency": 0.5}},
        "channel": {"enabled": False},
    }
    p = tmp_path / "canopen.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def test_serve_tracks_through_the_canopen_emulator(netns: PrivateNetns, tmp_path: Path) -> None:
    final, emu_err = run_pair(netns, write_config(tmp_path), 4.0)
    h = final["health"]
    assert h["faults"] == 0, (h["fault_counts"], final["status"]["fault"])
    assert "profile canopen" in emu_err
    rig = h["rig"]
    assert rig["dsm_steps"] == 2  # walked up to ACTIVE; the clean stop took it down:
    assert rig["valve_state"] == "DISABLED" and rig["stop"]["valve_state"] == "DISABLED"
    assert rig["identity"]["valve"]["product_code"] == 0x408
    # most periods fresh; how many exactly is the host's load (measured by bench can, not
    # asserted here); a run of 20 stale periods would have been a fault above
    assert rig["fresh_periods"] > 0.5 * rig["periods"]
    tr = final["tracking"]
    assert tr["samples"] > 2 * RATE
    assert tr["mean_abs_e_mm"] < 1.0  # 5 mm sine at 0.5 Hz, PID at 200 Hz


def test_valve_fault_and_emcy_fault_the_loop(netns: PrivateNetns, tmp_path: Path) -> None:
    # the emulator's fault comes 6 s after its start: the service (started once the
    # emulator is ready, then bring-up and one timing window) is up by then
    final, _ = run_pair(netns, write_config(tmp_path), 8.0, "--valve-fault-after-s", "6.0")
    h = final["health"]
    assert h["faults"] == 1, h["fault_counts"]
    assert set(h["fault_counts"]) <= {"rig_read", "rig_status", "stale"}, h["fault_counts"]
    rig = h["rig"]
    assert {"emcy_valve", "valve_fault"} <= set(rig["conditions"]), rig["conditions"]
    assert rig["valve_state"] == "FAULT_DISABLED" and rig["emcy_rx"] >= 1
    assert final["status"]["u"] == 0.0
