"""docs/commissioning.md's sequence, run as a user runs it, through the CLI: a rig
template -> `config check` -> `commission check` -> `identify --out DIR` -> `tune
--config DIR/identified.toml` -> verify (`serve --activate` on a -tuned law, the
tracking report), on the lock-step simulated rig and on the CAN rig emulator in its own
process over udp_multicast in a private network namespace (as test_commission_can.py).
Both in lock-step: the loop's time is k periods, the emulator's plant advances one
period per SYNC and the driver waits up to 1 s for each answer, so what the test sees
does not depend on how this machine schedules the two processes (function across
processes, not timing). The true plant is drawn from the robustness box, unlike the
template's [nominal]."""

from __future__ import annotations

import json
import subprocess
import tomllib
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_sim.commission import draw_plant

from ehss_rt.procs import EHSS_RT

pytestmark = [pytest.mark.slow]
pytest.importorskip("scipy")

ROOT = Path(__file__).resolve().parents[2]


def _template(backend: str, options: dict[str, Any], loop: dict[str, Any]) -> dict[str, Any]:
    """deploy/rig-can0.toml with this test's bus and loop (a builder's edits), and the
    true plant the simulated rig or the emulator runs."""
    data = tomllib.loads((ROOT / "deploy" / "rig-can0.toml").read_text())
    data["rig"]["backend"] = backend
    data["rig"]["options"] = options
    data["loop"] = loop
    data["channel"] = {"enabled": False}
    return {**data, **draw_plant(4)}


def _run(cmd: list[str], ns: Any = None, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    full = [*EHSS_RT, *cmd]
    return subprocess.run(ns.cmd(full) if ns else full, capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def _walk(tmp_path: Path, data: dict[str, Any], tuned_law: str, tune_laws: str,
          duration: str, ns: Any = None) -> dict[str, Any]:  # fmt: skip
    rig = tmp_path / "rig" / "rig.toml"
    rig.parent.mkdir()
    rig.write_text(tomli_w.dumps(data))
    p = _run(["config", "check", str(rig), "--quiet"], ns)
    assert p.returncode == 0, p.stderr
    p = _run(["commission", "check", "--config", str(rig), "--json"], ns)
    assert p.returncode == 0, p.stderr[-3000:]
    steps = json.loads(p.stdout.strip().splitlines()[-1])["steps"]
    assert all(s["status"] in ("PASS", "SKIP") for s in steps), steps
    p = _run(["identify", "--config", str(rig), "--duration", duration, "--out",
              str(rig.parent), "--json"], ns)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    ident = rig.parent / "identified.toml"
    assert ident.exists() and (rig.parent / "identified.csv").exists()
    p = _run(["tune", "--config", str(ident), "--controllers", tune_laws, "--n-init", "2",
              "--rounds", "1", "--batch", "2", "--duration-scale", "0.1", "--jobs", "1",
              "--quiet"])  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    frag = rig.parent / "identified.tuned.toml"
    assert f"written: {frag}" in p.stdout and "serve reads it" in p.stdout
    # verify: the builder switches to the tuned law and tracks the configured reference
    text = ident.read_text()
    head = "".join(line + "\n" for line in text.splitlines() if line.startswith("#"))
    cfg = tomllib.loads(text)
    cfg["controller"]["name"] = tuned_law
    ident.write_text(head + tomli_w.dumps(cfg))
    # 1.5 s of wall time: in lock-step 14 s of loop time on the CAN rig (2823 samples) and
    # the whole telemetry ring on the simulated one (16383, as with 3 s), measured; far
    # more than the tracking asserted below (> 100 and > 1000 samples)
    p = _run(["serve", "--config", str(ident), "--activate", "--duration", "1.5", "--json",
              "--no-channel"], ns)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    assert "[controller.tuned." in p.stderr  # the tuned gains came from the fragment
    out = json.loads(p.stdout.strip().splitlines()[-1])
    assert out["status"]["fault"] is None and out["status"]["controller"] == tuned_law
    return out


def test_walkthrough_on_the_simulated_rig(tmp_path: Path) -> None:
    data = _template("sim", {}, {"rate_hz": 1000.0, "mode": "lockstep"})
    out = _walk(tmp_path, data, "dsc-tuned", "dsc", "12")
    assert out["tracking"]["samples"] > 1000
    assert out["tracking"]["max_abs_e_mm"] < 2.0  # exp-sine: 5 mm amplitude


@pytest.mark.netns
def test_walkthrough_on_the_can_rig_emulator(tmp_path: Path) -> None:
    from ehss_drivers.netns import PrivateNetns
    from ehss_drivers.options import UDP_MULTICAST_GROUP
    from netns_helpers import require_netns
    from test_commission_can import _wait_ready

    require_netns()
    options = {"interface": "udp_multicast", "channel": UDP_MULTICAST_GROUP,
               "u_full_scale": 10.0, "reject_limit": 50, "response_timeout_s": 1.0,
               "late_window": 64, "heartbeat_timeout_s": 5.0,
               "emulator": {"time": "lockstep", "rx_timeout_s": 2.0}}  # fmt: skip
    # lock-step: an overrun is a period whose exchange took longer than 5 ms of wall time;
    # 1000 in a row (5 s of it) while active would be the `overruns` fault, and the timing
    # window before activation is 2000 periods (identify and serve wait it out)
    data = _template("can", options, {"rate_hz": 200.0, "mode": "lockstep",
                                      "max_consecutive_overruns": 1000})
    sup = data["supervisor"]
    sup["max_stale_periods"] = 100
    # The driver stamps each sample with its SYNC's wall-clock time, the emulator's plant
    # moves one period per SYNC: a lock-step period lasts a fraction of its length in wall
    # time, which inflates the measured velocity by that ratio (in real time, a short
    # period after a late one did the same: -0.40 m/s measured in CI, a velocity trip).
    # Off here as in the vcan harness (the largest allowed); the trip has its own tests
    # (tests/integration/test_service_faults.py).
    sup["velocity_trip"] = 100.0
    # Off here: with the template's [nominal] (spool tau 3 ms) on this drawn plant (4.5 ms,
    # B 3.5 kN s/m) the check latched frozen_sensor during the identification with 0 stale
    # periods ("0.028 mm in 6 periods, flow implies 0.160 mm", the loop in lock-step); it
    # has its own tests (tests/integration/test_frozen_sensor.py), this one is about the
    # commissioning sequence across processes.
    sup["frozen_window_s"] = 0.0
    emu_cfg = tmp_path / "emulator.toml"
    emu_cfg.write_text(tomli_w.dumps(data))
    with PrivateNetns("ehss-walk") as ns:
        emu = subprocess.Popen(ns.cmd([*EHSS_RT, "rig-emulator", "--config", str(emu_cfg)]),
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                               text=True)  # fmt: skip
        try:
            _wait_ready(emu)
            # 20 s: at 200 Hz this heavily damped plant (B 3.5 kN s/m, a 4.5 ms spool)
            # left B +-55 % after 8 s (measured), the fit refusing it (exit 5)
            out = _walk(tmp_path, data, "pid-tuned", "pid", "20", ns)
        finally:
            if emu.poll() is None:
                emu.terminate()
            emu.communicate(timeout=10)
    assert out["tracking"]["samples"] > 100
    assert out["tracking"]["max_abs_e_mm"] < 3.0
