"""Service and CAN rig emulator in two processes over python-can udp_multicast, inside a
private network namespace the test creates and deletes (in the machine's own namespace
the multicast group routes to eth0: never used). The real commands run:
`ehss-rt rig-emulator --config C` and `ehss-rt serve --config C --activate --json`."""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.netns import PrivateNetns, netns_unavailable_reason
from ehss_drivers.options import UDP_MULTICAST_GROUP

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]

RATE = 200.0


@pytest.fixture
def netns() -> Iterator[PrivateNetns]:
    reason = netns_unavailable_reason()
    if reason is not None:
        pytest.skip(f"no private network namespace for udp_multicast: {reason}")
    with PrivateNetns("ehss-test") as ns:
        yield ns
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    assert ns.name not in r.stdout  # deleted


# Limits sized for this harness: two processes on a shared, loaded 2-core host, where
# either is descheduled for tens of ms at times (README "Soak": > 5 ms ~23 times in 30 s;
# 50-100 ms seen with the host suite running beside). The tracking test is about function
# across processes, so its limits tolerate 0.25 s of stale periods or overruns and a
# lost heartbeat after 2 s; the kill test keeps the rig's default freshness limit.
TOLERANT = {"max_stale_periods": 50, "max_consecutive_overruns": 50, "heartbeat_timeout_s": 2.0}


def write_config(tmp_path: Path, max_stale_periods: int = 5,
                 max_consecutive_overruns: int = 10, heartbeat_timeout_s: float = 0.5,
                 **emulator: Any) -> Path:
    data = {
        "rig": {"backend": "can",
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "heartbeat_timeout_s": heartbeat_timeout_s,
                            "emulator": {"rx_timeout_s": 2 * heartbeat_timeout_s,
                                         **emulator}}},
        "loop": {"rate_hz": RATE, "max_consecutive_overruns": max_consecutive_overruns},
        "supervisor": {"max_stale_periods": max_stale_periods},
        "controller": {"name": "pid", "observer_bandwidth": 100.0},
        "reference": {"name": "exp-sine", "params": {"frequency": 0.5}},
        "channel": {"enabled": False},
    }
    p = tmp_path / "can.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def run_pair(ns: PrivateNetns, cfg: Path, seconds: float, *emu_flags: str) -> tuple[dict, str]:
    emu = subprocess.Popen(
        ns.cmd([*EHSS_RT, "rig-emulator", "--config", str(cfg), "--stats", *emu_flags]),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        svc = subprocess.run(
            ns.cmd([*EHSS_RT, "serve", "--config", str(cfg), "--activate", "--duration",
                    str(seconds), "--json", "--no-channel"]),
            capture_output=True, text=True, timeout=seconds + 60,
        )
    finally:
        if emu.poll() is None:
            emu.terminate()
        _, emu_err = emu.communicate(timeout=10)
    assert svc.returncode == 0, svc.stderr[-2000:]
    return json.loads(svc.stdout.strip().splitlines()[-1]), emu_err


def test_serve_tracks_against_rig_emulator_in_another_process(
    netns: PrivateNetns, tmp_path: Path
) -> None:
    final, emu_err = run_pair(netns, write_config(tmp_path, **TOLERANT), 4.0)
    h = final["health"]
    assert h["faults"] == 0, (h["fault_counts"], final["status"].get("fault"))
    assert "rig-emulator: ready on udp_multicast" in emu_err
    rig = h["rig"]
    assert rig["bus"] == f"udp_multicast:{UDP_MULTICAST_GROUP}"
    assert rig["fresh_periods"] > 0.95 * rig["periods"]
    assert rig["own_echo"] > 0  # udp_multicast hears its own frames: filtered by ID
    tr = final["tracking"]
    assert tr["samples"] > 2 * RATE
    assert tr["mean_abs_e_mm"] < 1.0  # 5 mm sine at 0.5 Hz, PID at 200 Hz


def test_killing_the_emulator_faults_the_loop(netns: PrivateNetns, tmp_path: Path) -> None:
    final, _ = run_pair(netns, write_config(tmp_path), 3.0, "--die-after-s", "1.5")
    h = final["health"]
    # one latched fault: the supervisor's freshness limit (max_stale_periods stale periods
    # in a row); a lost heartbeat (0.5 s) comes 100 periods later
    assert h["faults"] == 1, h["fault_counts"]
    assert set(h["fault_counts"]) == {"stale"}, h["fault_counts"]
    assert h["rig"]["stale_periods"] > 3
    assert final["status"]["u"] == 0.0  # valve null after the fault
