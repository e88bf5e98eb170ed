"""`ehss-rt identify` over CAN: the service with the CAN driver in one process, the rig
emulator (`ehss-rt rig-emulator`) in another, python-can udp_multicast between them
inside a private network namespace the test creates (as tests/integration/
test_can_netns.py). Short: an 8 s experiment at 200 Hz on a true plant unlike the
nominal one; the emulator's plant advances one period per SYNC (its lock-step time), so
a loaded machine does not change the physics, and applies each setpoint at the next
SYNC: the fit must find that one period of dead time.

This test is about function across two processes, not timing: the service's loop runs
in lock-step too (loop time = k periods, as the vcan suite's harness,
tests/vcan/helpers_can.py), each period waiting up to 1 s for its sensor frames
(response_timeout_s), so the 1600 periods take ~2 s of wall time instead of 8 and a
stall of either process changes nothing. In lock-step the driver stamps samples with
the wall-clock SYNC time, so a period shorter than its nominal 5 ms inflates the
measured velocity by that ratio: velocity_trip is 100 m/s (off; the trip is tested in
tests/integration/test_service_faults.py). The other limits stay generous (100 stale
periods, 2 s setpoint timeout, 50 late frames per 1000 periods, 5 s heartbeats)."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP
from test_can_netns import _read_until

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]
pytest.importorskip("scipy")
tomli_w = pytest.importorskip("tomli_w")

TRUTH = {"beta_e": 5.0e8, "B": 2000.0, "Ctl": 1.2e-12, "m": 650.0, "Fc": 200.0, "tau_v": 0.002}


def test_identify_over_the_can_rig_emulator(netns: PrivateNetns, tmp_path: Path) -> None:
    cfg = tmp_path / "can.toml"
    cfg.write_text(tomli_w.dumps({
        "rig": {"backend": "can",
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "reject_limit": 50, "response_timeout_s": 1.0,
                            "late_window": 64, "heartbeat_timeout_s": 5.0,
                            "emulator": {"time": "lockstep", "rx_timeout_s": 2.0}}},
        "loop": {"rate_hz": 200.0, "mode": "lockstep", "max_consecutive_overruns": 1000},
        "supervisor": {"max_stale_periods": 100, "velocity_trip": 100.0},
        "plant": TRUTH,
        "sensor": {"x_quant": 1e-6, "p_quant": 5e3, "p_noise_std": 2e4, "x_noise_std": 2e-6},
        "channel": {"enabled": False},
    }))  # fmt: skip
    out = tmp_path / "identified.toml"
    emu = subprocess.Popen(netns.cmd([*EHSS_RT, "rig-emulator", "--config", str(cfg)]),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        # identify starts once the emulator is ready: before, its sensors may not answer
        # within the start-up grace (seen: no fresh sample in 2 s, under load)
        ready = _read_until(emu.stderr, "rig-emulator: ready")
        assert "rig-emulator: ready" in ready, ready[-2000:]
        r = subprocess.run(
            netns.cmd([*EHSS_RT, "identify", "--config", str(cfg), "--duration", "8",
                       "--out", str(out), "--json"]),
            capture_output=True, text=True, timeout=180,
        )  # fmt: skip
    finally:
        if emu.poll() is None:
            emu.terminate()
        emu.communicate(timeout=10)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["backend"] == "can" and res["period_s"] == pytest.approx(0.005)
    assert res["samples"] == 1600 and res["lost"] == 0
    p = res["params"]
    assert p["m"]["value"] == pytest.approx(TRUTH["m"], rel=0.10)
    assert p["Fc"]["value"] == pytest.approx(TRUTH["Fc"], rel=0.20)
    assert res["derived"]["beta_e"]["value"] == pytest.approx(TRUTH["beta_e"], rel=0.10)
    assert res["validation"]["x"] >= 0.9
    assert res["delay_periods"] == 1
    assert out.exists() and "[nominal]" in out.read_text()
