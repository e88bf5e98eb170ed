"""`ehss-rt serve` as a real subprocess: tracks the configured reference in real time on
the simulated rig, stops cleanly on SIGTERM/SIGINT with the valve null and final
statistics printed, and refuses a bad config with one message naming the key."""

from __future__ import annotations

import json
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SIM_TOML = ROOT / "deploy" / "sim.toml"


def _exe() -> list[str]:
    exe = shutil.which("ehss-rt", path=str(Path(sys.executable).parent))
    return [exe] if exe else [sys.executable, "-m", "ehss_rt.cli"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _config(tmp_path: Path, **loop: float) -> Path:
    """deploy/sim.toml as shipped, with free ports for the host link (the tests run in
    parallel, and beside other runs that hold its default ports), plus `loop` keys."""
    import tomllib

    import tomli_w

    data = tomllib.loads(SIM_TOML.read_text())  # it writes [channel] out: change the ports
    data["channel"].update(command_port=_free_port(), telemetry_port=_free_port())
    data.setdefault("loop", {}).update(loop)
    p = tmp_path / "sim-ports.toml"
    p.write_text(tomli_w.dumps(data))
    return p


# The tracking test runs the shipped config in real time: a stall of this shared machine
# (50-100 ms seen with the host suite beside; ~1 s in the vcan VM at load ~5,
# docs/testing.md) would be the configured `overruns` fault (10 late periods), which says
# nothing about tracking. So the test sizes that limit for the harness: 500 periods
# (0.5 s), the timing window 1 s (two runs long, as the activation gate needs), and
# asserts no fault at all.
HARNESS_LOOP = {"max_consecutive_overruns": 500}


@pytest.mark.slow
def test_serve_tracks_the_configured_reference(tmp_path: Path) -> None:
    cfg = _config(tmp_path, **HARNESS_LOOP)
    out = subprocess.run(
        [*_exe(), "serve", "--config", str(cfg), "--duration", "2", "--activate", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr
    final = json.loads(out.stdout)
    st, h = final["status"], final["health"]
    assert st["state"] == "shutdown"
    assert st["fault"] is None, (st["fault"], final["health"]["timing"])
    assert st["controller"] == "proposed"
    assert st["reference"]["name"] == "exp-sine"
    assert h["loop"]["mode"] == "realtime"
    # ~2 s at 1 kHz from the activation (fewer if a loaded host stalls), plus the host
    # link's start and stop and the activation's wait for the loop to keep time (the loop
    # runs meanwhile)
    extra_s = (final["host_link_s"]["start"] + final["host_link_s"]["stop"]
               + final["activation_wait_s"])
    assert 500 < h["loop"]["periods"] <= 2100 + 1000 * extra_s
    assert h["faults"] == 0
    assert h["rig"]["mode"] == "realtime" and h["rig"]["safe_outputs"] >= 1
    tr = final["tracking"]
    assert tr["samples"] > 300
    # 5 sin(2 pi t) mm tracked: the error stays a fraction of the 5 mm amplitude
    assert tr["max_abs_e_mm"] < 2.5 and tr["mean_abs_e_mm"] < 0.5
    assert "active, tracking exp-sine" in out.stderr


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_cleanly_with_final_stats(tmp_path: Path, sig: signal.Signals) -> None:
    # the harness's overrun limit, as the tracking test (HARNESS_LOOP): a 1 kHz run beside
    # the host suite latched `overruns` (10 in a row) and exited 3; this test is about the
    # signal, not timing
    cfg = _config(tmp_path, **HARNESS_LOOP)
    proc = subprocess.Popen(
        [*_exe(), "serve", "--config", str(cfg), "--activate", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        deadline = time.monotonic() + 30
        seen = ""
        while "active, tracking" not in seen and "refused" not in seen:
            # bounded: a serve that stays silent fails the test instead of hanging it
            ready, _, _ = select.select([proc.stderr], [], [], deadline - time.monotonic())
            assert ready, f"no 'active, tracking' within 30 s: {seen}"
            line = proc.stderr.readline()  # type: ignore[union-attr]
            if not line:
                break
            seen += line
        assert "active, tracking" in seen, seen
        time.sleep(0.5)
        os.kill(proc.pid, sig)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    final = json.loads(stdout)
    assert final["signal"] == sig.name
    assert final["status"]["state"] == "shutdown"
    assert final["health"]["loop"]["periods"] > 300
    assert final["health"]["rig"]["safe_outputs"] >= 1  # valve null on the way out
    assert set(final["health"]["fault_counts"]) <= {"overruns"}  # see above


@pytest.mark.slow
def test_bad_config_refused_naming_the_key(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('[rig]\nbackend = "warp-drive"\n')
    out = subprocess.run(
        [*_exe(), "serve", "--config", str(bad), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "rig.backend" in out.stderr and "warp-drive" in out.stderr
    bad.write_text("[supervisor]\nslew_v_per_s = -3\n")
    out = subprocess.run(
        [*_exe(), "serve", "--config", str(bad), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "supervisor.slew_v_per_s" in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_rt_settings_reported_asked_and_granted(tmp_path: Path) -> None:
    cfg = tmp_path / "rt.toml"
    cfg.write_text(
        "[loop]\nsched_fifo = 10\ncpu_affinity = [0]\nmlockall = true\n"
        'gc = "disable"\n[channel]\nenabled = false\n'
    )
    out = subprocess.run(
        [*_exe(), "serve", "--config", str(cfg), "--duration", "0.5", "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    rt = json.loads(out.stdout)["health"]["loop"]["rt"]
    assert rt["sched"]["asked"] == "SCHED_FIFO 10"
    assert rt["affinity"]["asked"] == [0]
    assert rt["mlock"]["asked"] is True
    assert rt["gc"] == {"asked": "disable", "granted": "frozen+disabled"}
    for k in ("sched", "affinity", "mlock"):  # granted, or refused with the reason
        g = str(rt[k]["granted"])
        assert g in ("SCHED_FIFO 10", "[0]", "granted") or g.startswith("refused"), (k, g)
    assert "sched asked SCHED_FIFO 10 granted" in out.stderr  # reported at start


@pytest.mark.slow
def test_bench_loop_prints_the_json_object() -> None:
    """Structure only: timing numbers are never asserted."""
    out = subprocess.run(
        [*_exe(), "bench", "loop", "--seconds", "1", "--json"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert set(d) >= {
        "rate_hz",
        "periods",
        "lateness_us",
        "floor_lateness_us",
        "compute_us",
        "plant_us",
        "late_over_1ms",
        "overruns",
        "faults",
        "rt",
        "rss_mb",
    }
    for k in ("lateness_us", "floor_lateness_us"):
        assert set(d[k]) == {"p50", "p99", "p999", "max"}
    assert set(d["compute_us"]) == {"p50", "p99", "max"}
    assert set(d["rt"]) >= {"sched", "affinity", "mlock", "gc"}
    assert d["periods"] > 0 and d["floor_periods"] > 0 and d["controller"] == "proposed"


@pytest.mark.slow
def test_serve_activate_tells_a_refused_run_in_its_exit_status(tmp_path: Path) -> None:
    """`serve --activate` is a command that moves the axis: a reference beyond the
    stroke is refused, and the exit status says so (3), not 0 with nothing tracked."""
    cfg = tmp_path / "big.toml"
    cfg.write_text('[loop]\nmode = "lockstep"\n[channel]\nenabled = false\n'
                   '[reference]\nname = "exp-sine"\nparams = { amplitude = 0.5 }\n')
    out = subprocess.run([*_exe(), "serve", "--config", str(cfg), "--activate",
                          "--duration", "1", "--json"],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)  # fmt: skip
    assert out.returncode == 3, out.stderr
    assert "--activate refused: trajectory_limits: stroke" in out.stderr
    assert json.loads(out.stdout)["tracking"] == {"samples": 0}
