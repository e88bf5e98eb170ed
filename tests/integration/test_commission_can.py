"""`ehss-rt commission check` over CAN: the check (the CAN driver) in one process, the rig
emulator (`ehss-rt rig-emulator`) in another, python-can udp_multicast between them in a
private network namespace the test creates (as test_identify_can.py). The emulator's
plant is drawn from the robustness box and advances one period per SYNC (lock-step
time), so the physics do not depend on the machine's load; the freshness and overrun
limits are generous for the same reason (this is about function across two processes,
not timing). Seeded faults live only in the check's config, as on a real rig: the
emulator's valve reads full scale at 10 V, the check's config says 4 V (the valve then
sees 2.5x the command), or the position sensor's sign is wrong."""

from __future__ import annotations

import json
import select
import subprocess
import time
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_drivers.netns import PrivateNetns
from ehss_drivers.options import UDP_MULTICAST_GROUP
from ehss_sim.commission import draw_plant

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.netns, pytest.mark.slow]


def can_config(seed: int, rig: dict[str, Any] | None = None,
               options: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    truth = draw_plant(seed)
    return {
        "rig": {"backend": "can", "position_offset": 0.0, "position_sign": 1,
                "valve_polarity": 1, **(rig or {}),
                "options": {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
                            "u_full_scale": 10.0, "reject_limit": 50,
                            "late_window": 64, "heartbeat_timeout_s": 5.0,
                            "emulator": {"time": "lockstep", "rx_timeout_s": 2.0,
                                         "seed": seed},
                            **(options or {})}},
        "loop": {"rate_hz": 200.0, "max_consecutive_overruns": 1000},
        "controller": {"name": "pid"},  # the rig templates' law before identification
        "supervisor": {"max_stale_periods": 100, "stroke_min": -0.1, "stroke_max": 0.1,
                       "stroke_margin": 0.01, "velocity_max": 0.08, "velocity_trip": 0.3,
                       "pressure_min": -1e6, "pressure_max": 23e6},
        "nominal": {"A": 3e-4, "Vt": 9e-5, "m": 500.0, "Ps": 21e6, "Ksv": 6e-7},
        "channel": {"enabled": False},
        **truth,  # [plant], [sensor]: what the emulator simulates
    }  # fmt: skip


def _wait_ready(emu: subprocess.Popen[str], timeout: float = 60.0) -> None:
    """Until the emulator says it is ready (its stderr line), or fail with what it said."""
    assert emu.stderr is not None
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        ready, _, _ = select.select([emu.stderr], [], [], 0.5)
        if ready:
            line = emu.stderr.readline()
            seen.append(line)
            if "rig-emulator: ready" in line:
                return
            if not line and emu.poll() is not None:
                break
    pytest.fail(f"the rig emulator did not come up: {''.join(seen)[-2000:]}")


def check_over_can(
    ns: PrivateNetns, tmp_path: Path, seed: int, rig: dict[str, Any] | None = None,
    options: dict[str, Any] | None = None,
) -> tuple[int, dict[str, Any], str]:  # fmt: skip
    emu_cfg = tmp_path / f"emulator-{seed}.toml"
    emu_cfg.write_text(tomli_w.dumps(can_config(seed)))  # the rig as it is
    cfg = tmp_path / f"rig-{seed}.toml"
    cfg.write_text(tomli_w.dumps(can_config(seed, rig, options)))  # what its config says
    emu = subprocess.Popen(ns.cmd([*EHSS_RT, "rig-emulator", "--config", str(emu_cfg)]),
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)  # fmt: skip
    try:
        _wait_ready(emu)  # as a user would: the rig powered up before the check starts
        r = subprocess.run(ns.cmd([*EHSS_RT, "commission", "check", "--config", str(cfg),
                                   "--json"]), capture_output=True, text=True,
                           timeout=300)  # fmt: skip
    finally:
        if emu.poll() is None:
            emu.terminate()
        emu.communicate(timeout=10)
    rep = json.loads(r.stdout.strip().splitlines()[-1]) if r.stdout.strip() else {}
    return r.returncode, rep, r.stderr


def test_a_correct_can_rig_passes_every_step(netns: PrivateNetns, tmp_path: Path) -> None:
    rc, rep, err = check_over_can(netns, tmp_path, 2)
    assert rc == 0, err[-3000:]
    assert [s["status"] for s in rep["steps"]] == ["PASS"] * 7, err[-3000:]
    assert rep["steps"][2]["measured"]["rate_hz"] == 200.0  # the loop timing was measured


@pytest.mark.parametrize(
    ("seeded", "step", "fix"),
    [
        ({"rig": {"position_sign": -1}}, "valve polarity", "[rig] position_sign = 1"),
        ({"options": {"u_full_scale": 4.0}}, "valve scale", "u_full_scale (now 4 V)"),
    ],
    ids=["wrong position sign", "wrong valve scale"],
)
def test_a_seeded_fault_over_can_is_caught_with_the_line_to_change(
    netns: PrivateNetns, tmp_path: Path, seeded: dict[str, Any], step: str, fix: str
) -> None:
    rc, rep, err = check_over_can(netns, tmp_path, 3, **seeded)
    assert rc == 1, err[-3000:]
    failed = [s for s in rep["steps"] if s["status"] == "FAIL"]
    assert len(failed) == 1 and failed[0]["name"] == step, err[-3000:]
    assert fix in failed[0]["fix"], failed[0]
    assert all(s["status"] == "NOT RUN" for s in rep["steps"][failed[0]["n"] :])
