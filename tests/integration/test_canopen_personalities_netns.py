"""Each vendor personality with real processes: `ehss-rt rig-emulator --personality NAME`
and `ehss-rt serve --activate` twice against the same devices (bring-up, tracking, clean
stop; a restart with no reset) over python-can udp_multicast in a private network
namespace the test creates and deletes. The emulator's own log says what the valve went
through: never a fault, DISABLED at the end."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP

from ehss_rt.bench.canopen_load import personality_layout
from ehss_rt.blackbox import list_files
from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]

RATE = 200.0
SCHEDULER_FAULTS = ("stale", "overruns", "heartbeat_lost_")
# Every personality's bring-up, tracking, stop and restart runs in-process in
# test_canopen_personalities.py; across processes (about 35 s each here), the ones whose
# lifecycle differs: the reference valve, the FAULT_HOLD reaction, and a fixed-mapping
# device that also sends on its event timer.
NAMES = ["reference", "fault-hold", "timer-fixed"]
# each serve tracks this long [s] (from its activation): the tracking asserted is more
# than 1 s of samples (> RATE); 2 s gave 401 (measured), twice what is asserted
SERVE_S = 2.0


def write_config(tmp_path: Path, personality: str) -> Path:
    # function across processes, not timing: on a loaded 2-core host either process can
    # be descheduled for tens of ms, so the freshness limit is 100 ms (20 periods) and the
    # valve's RPDO deadline 500 ms, its watch on our heartbeat 1 s
    opts: dict[str, Any] = {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "rpdo_timeout_ms": 500, "consumer_heartbeat_ms": 1000,
                            "heartbeat_timeout_s": 1.0}
    personality_layout(opts, personality)
    data = {
        "rig": {"backend": "canopen", "options": opts},
        "loop": {"rate_hz": RATE},
        "supervisor": {"max_stale_periods": 20},
        "controller": {"name": "pid", "observer_bandwidth": 100.0},
        "reference": {"name": "exp-sine", "params": {"frequency": 0.5}},
        "channel": {"enabled": False},
        "blackbox": {"dir": str(tmp_path / "blackbox")},  # every latched fault: a file
    }
    p = tmp_path / f"{personality}.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def serve(ns: PrivateNetns, cfg: Path, seconds: float) -> dict[str, Any]:
    r = subprocess.run(
        ns.cmd([*EHSS_RT, "serve", "--config", str(cfg), "--activate", "--duration",
                str(seconds), "--json", "--no-channel"]),
        capture_output=True, text=True, timeout=seconds + 60,
    )
    final: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
    # 3: the axis faulted (which fault is allowed is the test's business, below)
    assert r.returncode == (3 if final["health"]["faults"] else 0), r.stderr[-2000:]
    return final


def faults_seen(blackbox: Path) -> list[Any]:
    """The latched faults, from the black box files the service wrote (a fault that
    came within its post-fault window of the stop may have none)."""
    if not blackbox.exists():
        return []
    return [f"{f['code']}: {f['message']}" for f in list_files(blackbox)]


@pytest.mark.parametrize("name", NAMES)
def test_personality_bringup_tracking_stop_restart(netns: PrivateNetns, tmp_path: Path,
                                                    name: str) -> None:
    cfg = write_config(tmp_path, name)
    emu = subprocess.Popen(
        netns.cmd([*EHSS_RT, "rig-emulator", "--config", str(cfg), "--stats"]),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        runs = []
        for _ in range(2):
            runs.append(serve(netns, cfg, SERVE_S))
            time.sleep(0.8)  # past the RPDO deadline: a valve left monitoring would fault
    finally:
        if emu.poll() is None:
            emu.terminate()
        out, err = emu.communicate(timeout=10)
    assert "profile canopen" in err, err[-2000:]
    stats = json.loads(out.strip().splitlines()[-1])
    # What is under test is the devices' lifecycle, read from the emulator's own log:
    # never a valve fault or EMCY, DISABLED and pre-operational after each clean stop,
    # each start without a reset. A freshness fault of the service (stale, overruns, a
    # heartbeat unseen) is the 2-core host's scheduler, not the lifecycle: measured in
    # these runs at load 7-9, 100 ms without TPDOs, 10 overruns in a row, an emulator
    # descheduled for 1.25 s; such a fault is allowed, any other is not.
    for fault in faults_seen(tmp_path / "blackbox"):
        assert any(k in fault for k in SCHEDULER_FAULTS), fault
    for final in runs:
        h = final["health"]
        rig = h["rig"]
        assert rig["stop"]["valve_state"] == "DISABLED", rig["stop"]
        assert rig["rejected_repeated"] == 0
        if h["faults"] == 0:
            assert rig["dsm_steps"] == 2
            tr = final["tracking"]
            assert tr["samples"] > RATE and tr["mean_abs_e_mm"] < 1.0
    assert stats["personality"] == [name]
    assert stats["valve_faults"] == 0 and stats["emcy_log"] == [], stats
    assert stats["valve_state"] == "DISABLED" and "ACTIVE" in stats["state_log"]
    assert set(stats["nmt"].values()) == {"pre-operational"}
