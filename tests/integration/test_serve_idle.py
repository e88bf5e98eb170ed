"""Idle is not a fault, with real processes: `ehss-rt serve` on the simulated rig, a
client on its host link. The service process is stopped (SIGSTOP) for 0.5 s while the
axis is inactive: its loop misses its deadlines, which on an active axis is the
`overruns` fault. Inactive, the overrun is counted in health's `timing` and latches
nothing; activation is refused with the reason while the loop is not keeping time, and
the final statistics show no fault."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import time
from pathlib import Path

import pytest
import tomli_w

from ehss_rt.channel.client import ChannelError, Client
from ehss_rt.procs import EHSS_RT

pytestmark = pytest.mark.slow


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_stalled_idle_service_counts_overruns_and_latches_nothing(tmp_path: Path) -> None:
    cmd_port, tlm_port = _free_port(), _free_port()
    cfg = tmp_path / "idle.toml"
    cfg.write_text(tomli_w.dumps({
        # one late period is a run: the stall below makes one for certain
        "loop": {"max_consecutive_overruns": 1},
        # a window far longer than the test: activation stays refused after the stall
        "supervisor": {"timing_window_s": 60.0},
        "channel": {"command_port": cmd_port, "telemetry_port": tlm_port},
    }))
    proc = subprocess.Popen([*EHSS_RT, "serve", "--config", str(cfg), "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        deadline = time.monotonic() + 60.0
        while True:  # until the host link answers (process start: imports)
            client = Client(f"tcp://127.0.0.1:{cmd_port}", timeout=1.0, name="idle-test")
            try:
                client.status()
                break
            except ChannelError:
                client.close()
                assert proc.poll() is None, proc.communicate()[1][-2000:]
                assert time.monotonic() < deadline, "serve did not answer within 60 s"
                time.sleep(0.2)
        client.claim()
        proc.send_signal(signal.SIGSTOP)
        time.sleep(0.5)
        proc.send_signal(signal.SIGCONT)
        h = {}
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            h = client.health()
            if h["timing"]["overrun_runs_while_idle"] >= 1:
                break
            time.sleep(0.1)
        t = h["timing"]
        assert t["overrun_runs_while_idle"] >= 1 and t["overruns_while_idle"] >= 1, t
        assert h["faults"] == 0 and client.status()["fault"] is None, h["fault_counts"]
        assert h["state"] == "inactive"
        assert not t["keeping_time"] and "overruns in a row" in t["why_not"], t
        with pytest.raises(ChannelError) as ei:
            client.request("activate")
        assert ei.value.code == "not_keeping_time", ei.value
        assert "the loop is not keeping time" in ei.value.message
        assert client.status()["state"] == "inactive"
    finally:
        if client is not None:
            client.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGCONT)
            proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err[-2000:]
    final = json.loads(out)
    assert final["status"]["fault"] is None and final["health"]["faults"] == 0, final["status"]
    assert final["health"]["timing"]["overrun_runs_while_idle"] >= 1
