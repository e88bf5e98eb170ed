"""`ehss-host` as a real subprocess against a real `ehss-rt serve` subprocess: a complete,
gap-free recorded run with its CSV header and figure; status; setpoint streaming; keygen."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from ehss_rt.apps.demo import ServeProcess, _python_cmd
from ehss_rt.host.recorded_run import Recording

pytestmark = pytest.mark.slow

# Timing is not under test here: a loaded CI machine may miss many periods in a row, which
# must not latch an overrun fault in the middle of a protocol test.
SERVICE_TOML = """
[loop]
max_consecutive_overruns = 100000
[controller]
name = "proposed"
[channel]
command_port = 0
telemetry_port = 0
heartbeat_timeout_s = 1.0
"""


def host(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_python_cmd("ehss_rt.host.cli:main"), *args],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Any:
    d = tmp_path_factory.mktemp("serve")
    cfg = d / "service.toml"
    cfg.write_text(SERVICE_TOML)
    with ServeProcess(cfg, d / "serve.log") as proc:
        yield proc
        final = proc.stop()
    assert final is not None and final["health"]["loop_error"] is None


def conn(serve: Any) -> list[str]:
    return ["--command", serve.command, "--telemetry", serve.telemetry]


def test_run_records_a_complete_gap_free_run_with_header_and_plot(serve: Any,
                                                                   tmp_path: Path) -> None:
    rec_path, png = tmp_path / "run.csv", tmp_path / "run.png"
    r = host("run", *conn(serve), "--reference", "sim-multisine", "--controller", "proposed",
             "--duration", "2", "--t-start", "1", "--record", str(rec_path), "--plot", str(png),
             "--json")
    assert r.returncode == 0, r.stderr + r.stdout
    out = json.loads(r.stdout)
    assert out["samples"] == out["expected"] == 2000 and out["lost"] == 0 and out["gaps"] == 0
    idx = out["indices"]
    # It tracks the 7 mm multi-sine (how well depends on this machine's timing: a stalled
    # period shows in M_e, so only "follows the reference" is asserted here).
    assert 0.0 < idx["mu_mm"] <= idx["Me_mm"] < 5.0 and idx["mu_mm"] < 0.5
    rec = Recording.load(rec_path)
    seq = rec.cols["seq"]
    assert len(seq) == 2000 and seq[-1] - seq[0] == 1999  # every sample, in order
    assert rec.meta["versions"]["ehss_rt"] and rec.meta["versions"]["libzmq"]
    assert rec.meta["config"]["controller"]["name"] == "proposed"
    assert rec.meta["config"]["loop"]["rate_hz"] == 1000.0
    assert rec.meta["reference"] == "sim-multisine" and rec.meta["lost"] == 0
    assert set(rec.cols) >= {"t", "ref", "x", "p1", "p2", "u", "e", "lateness_us"}
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    text = rec_path.read_text().splitlines()
    assert text[0].startswith("# format: ") and any(x.startswith("# config: ") for x in text)


def test_status_json(serve: Any) -> None:
    r = host("status", *conn(serve), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["hello"]["protocol"] == 1
    assert out["status"]["state"] in ("inactive", "active"), out["status"]["fault"]


def test_stream_setpoints_from_a_file(serve: Any, tmp_path: Path) -> None:
    f = tmp_path / "setpoints.txt"
    # The stream starts from wherever the axis is; the first point at 0.5 s leaves time
    # to get there within the velocity limit.
    f.write_text("# t_s x_m\n" + "".join(f"{0.5 + i * 0.01:.2f} {i * 1e-5:.6f}\n"
                                         for i in range(60)))
    r = host("stream", *conn(serve), str(f), "--controller", "pid", "--on-exit", "hold")
    assert r.returncode == 0, r.stderr + r.stdout
    assert "streamed 60 setpoints" in r.stdout
    st = json.loads(host("status", *conn(serve), "--json").stdout)["status"]
    assert st["state"] == "active" and st["fault"] is None
    # it came from the previous test's end point (about -3 mm) and holds the last
    # setpoint (0.59 mm)
    assert st["reference"]["mode"] == "hold"
    assert st["reference"]["hold_x"] == pytest.approx(59e-5, abs=1e-9)
    # ... and the axis goes there. Where it is at the moment the stream ends is timing
    # (CI, loaded: 1.26 mm, still settling from the 3 mm approach), so the test waits
    # (bounded, in wall time) for the hold to bring it within 0.3 mm, with no fault.
    deadline = time.monotonic() + 10.0
    while abs(st["x"] - 59e-5) >= 3e-4 and time.monotonic() < deadline:
        time.sleep(0.2)
        st = json.loads(host("status", *conn(serve), "--json").stdout)["status"]
        assert st["state"] == "active" and st["fault"] is None
        assert st["reference"]["mode"] == "hold"
    assert abs(st["x"] - 59e-5) < 3e-4
    r = host("send", *conn(serve), "deactivate")
    assert r.returncode == 0, r.stderr


def test_bad_reference_is_a_clear_error(serve: Any, tmp_path: Path) -> None:
    r = host("run", *conn(serve), "--reference", "sine", "--param", "amplitude=0.5",
             "--duration", "1", "--quiet")
    assert r.returncode == 2  # refused by the service: nothing moved
    assert "trajectory_limits" in r.stderr and "stroke" in r.stderr


def test_keygen(tmp_path: Path) -> None:
    r = host("keygen", "--dir", str(tmp_path / "k"), "--client", "pc1", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    for k in ("server_public", "server_secret", "client_public", "client_secret", "allowed"):
        assert Path(out[k]).is_file()
    assert Path(out["allowed"]).parent.name == "allowed"
    again = host("keygen", "--dir", str(tmp_path / "k"), "--client", "pc1")
    assert again.returncode != 0 and "exists" in (again.stderr + again.stdout)


def test_no_service_is_a_timeout_not_a_hang() -> None:
    r = host("status", "--command", "tcp://127.0.0.1:9", "--timeout", "0.5", timeout=20)
    assert r.returncode == 4 and "timeout" in r.stderr  # the service was not there
    assert sys.executable  # the same interpreter ran the host app


def test_run_uploaded_waypoints_into_a_compact_npz_recording(serve: Any, tmp_path: Path
                                                            ) -> None:
    import math

    wp = tmp_path / "wp.txt"  # 2 s of a 2 mm, 1 Hz sine as positions at 100 Hz
    wp.write_text("".join(f"{0.002 * math.sin(2 * math.pi * i / 100):.7f}\n"
                          for i in range(201)))
    npz = tmp_path / "run.npz"
    r = host("run", *conn(serve), "--waypoints", str(wp), "--rate", "100", "--controller",
             "pid", "--duration", "1", "--approach", "--record", str(npz), "--json")
    assert r.returncode == 0, r.stderr + r.stdout
    out = json.loads(r.stdout)
    assert out["reference"] == "waypoints" and out["lost"] == 0 and out["samples"] == 1000
    rec = Recording.load(npz)
    assert len(rec) == 1000 and rec.meta["spec"]["n_points"] == 201
    assert max(abs(v) for v in rec.cols["ref"]) == pytest.approx(0.002, rel=0.05)
