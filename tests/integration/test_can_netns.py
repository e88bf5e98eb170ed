"""Service and CAN rig emulator in two processes over python-can udp_multicast, inside a
private network namespace the test creates and deletes (in the machine's own namespace
the multicast group routes to eth0: never used). The real commands run:
`ehss-rt rig-emulator --config C` and `ehss-rt serve --config C --activate --json`."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]

RATE = 200.0


# Limits sized for this harness: two processes on a shared, loaded 2-core host, where
# either is descheduled for tens of ms at times (README "Soak": > 5 ms ~23 times in 30 s;
# 50-100 ms seen with the host suite running beside). The tracking test is about function
# across processes, so its limits tolerate 0.25 s of stale periods or overruns, answers
# up to 64 SYNCs (0.32 s) late and a lost heartbeat after 2 s (measured: with the default
# late_window of 8 SYNCs, a descheduled emulator's late answers were rejected by counter
# and latched `rejects` in 3 of 3 runs on this machine), and a velocity trip of 2 m/s
# (measured: 0.76 m/s after a stall, the real-time emulator plant integrating the gap
# with the last command; the reference moves at 16 mm/s).
TOLERANT = {"max_stale_periods": 50, "max_consecutive_overruns": 50, "heartbeat_timeout_s": 2.0,
            "late_window": 64, "velocity_trip": 2.0}


def write_config(tmp_path: Path, max_stale_periods: int = 5,
                 max_consecutive_overruns: int = 10, heartbeat_timeout_s: float = 0.5,
                 late_window: int = 8, velocity_trip: float = 0.3, **emulator: Any) -> Path:
    data = {
        "rig": {"backend": "can",
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "heartbeat_timeout_s": heartbeat_timeout_s,
                            "late_window": late_window,
                            "emulator": {"rx_timeout_s": 2 * heartbeat_timeout_s,
                                         **emulator}}},
        "loop": {"rate_hz": RATE, "max_consecutive_overruns": max_consecutive_overruns},
        "supervisor": {"max_stale_periods": max_stale_periods, "velocity_trip": velocity_trip},
        "controller": {"name": "pid", "observer_bandwidth": 100.0},
        "reference": {"name": "exp-sine", "params": {"frequency": 0.5}},
        "channel": {"enabled": False},
    }
    p = tmp_path / "can.toml"
    p.write_text(tomli_w.dumps(data))
    return p


def _read_until(stream: Any, marker: str, timeout: float = 60.0) -> str:
    """Lines of `stream` until one holds `marker` (a process's ready/progress line)."""
    seen = ""
    deadline = time.monotonic() + timeout
    while marker not in seen and time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        seen += line
    return seen


def run_pair(ns: PrivateNetns, cfg: Path, seconds: float, *emu_flags: str,
             when_active: signal.Signals | None = None) -> tuple[dict, str]:
    """The emulator (with `emu_flags`), then, once it is ready, `serve --activate` for
    `seconds`; `when_active`: this signal to the emulator once serve is tracking (SIGKILL:
    a crash, no goodbye frames; SIGUSR1: the valve's device fault, on demand). serve's
    exit status is 0 for a clean run, 3 when the axis faulted (a signal's fault)."""
    emu = subprocess.Popen(
        ns.cmd([*EHSS_RT, "rig-emulator", "--config", str(cfg), "--stats", *emu_flags]),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    svc = None
    try:
        # the service starts once the emulator is ready: a service up first would see no
        # node heartbeat within heartbeat_timeout_s of its open (a real fault)
        ready = _read_until(emu.stderr, "rig-emulator: ready")
        assert "rig-emulator: ready" in ready, ready[-2000:]
        svc = subprocess.Popen(
            ns.cmd([*EHSS_RT, "serve", "--config", str(cfg), "--activate", "--duration",
                    str(seconds), "--json", "--no-channel"]),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        head = ""
        if when_active is not None:
            head = _read_until(svc.stderr, "active, tracking")
            assert "active, tracking" in head, head[-2000:]
            emu.send_signal(when_active)
        out, err = svc.communicate(timeout=seconds + 60)
    finally:
        if svc is not None and svc.poll() is None:
            svc.kill()
        if emu.poll() is None:
            emu.terminate()
        _, emu_err = emu.communicate(timeout=10)
    assert svc.returncode == (0 if when_active is None else 3), (head + err)[-2000:]
    return json.loads(out.strip().splitlines()[-1]), ready + emu_err


def test_serve_tracks_against_rig_emulator_in_another_process(
    netns: PrivateNetns, tmp_path: Path
) -> None:
    final, emu_err = run_pair(netns, write_config(tmp_path, **TOLERANT), 4.0)
    h = final["health"]
    assert h["faults"] == 0, (h["fault_counts"], h["last_fault"], h["rig"]["conditions"])
    assert "rig-emulator: ready on udp_multicast" in emu_err
    rig = h["rig"]
    assert rig["bus"] == f"udp_multicast:{UDP_MULTICAST_GROUP}"
    # frames flowed both ways for the whole run; the share of fresh periods is the
    # machine's timing (measured 66-88 % with the vcan VM beside, 99 % on a quiet host),
    # not function: a benchmark's figure (bench can), not asserted here
    assert rig["fresh_periods"] > 2 * RATE, rig
    assert rig["own_echo"] > 0  # udp_multicast hears its own frames: filtered by ID
    tr = final["tracking"]
    assert tr["samples"] > 2 * RATE
    assert tr["mean_abs_e_mm"] < 1.0  # 5 mm sine at 0.5 Hz, PID at 200 Hz


def test_killing_the_emulator_faults_the_loop(netns: PrivateNetns, tmp_path: Path) -> None:
    # TOLERANT's harness limits, with a freshness limit of 100 ms (20 periods): still
    # 20x less than the lost heartbeat's 2 s, so staleness must be what latches
    cfg = write_config(tmp_path, **{**TOLERANT, "max_stale_periods": 20})
    final, _ = run_pair(netns, cfg, 4.0, when_active=signal.SIGKILL)
    h = final["health"]
    # one latched fault: the supervisor's freshness limit, at the first period beyond it
    assert h["faults"] == 1, (h["fault_counts"], h["last_fault"])
    assert set(h["fault_counts"]) == {"stale"}, h["last_fault"]
    assert "no fresh measurement for 21 periods" in h["last_fault"]["message"], h["last_fault"]
    assert h["rig"]["stale_periods"] > 3
    assert final["status"]["u"] == 0.0  # valve null after the fault
