"""`trajectory_exceeds_capacity` with a real `ehss-rt serve` on the simulated rig and a
real `ehss-host run`: a sine faster than the (weak) valve can deliver raises
the warning (telemetry `warn` column, status, health) without a fault; a sine inside the
valve's capacity on the same plant does not. Feasibility of both is computed with
ehss_sim.feasibility, so the test says which trajectory is beyond the plant, and why."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ehss_sim.feasibility import demand

from ehss_rt.apps.demo import ServeProcess, _python_cmd
from ehss_rt.capacity import WARN_CAPACITY
from ehss_rt.host.recorded_run import Recording
from ehss_rt.scenario import DisturbanceConfig, PlantConfig

pytestmark = pytest.mark.slow

KSV = 3.5e-7  # [m/V] a valve of 0.58x the nominal gain (the laws keep the nominal model)
# Timing is not under test: a loaded machine may miss periods, which must not latch an
# overrun fault in the middle of this test.
SERVICE_TOML = f"""
[loop]
max_consecutive_overruns = 100000
[controller]
name = "proposed"
[plant]
Ksv = {KSV}
[channel]
command_port = 0
telemetry_port = 0
heartbeat_timeout_s = 1.0
"""


def _sine(a: float) -> dict[str, Any]:
    return {"name": "sine", "params": {"amplitude": a, "frequency": 1.0}}


def _use(a: float) -> float:
    t = np.arange(0.0, 3.0, 1e-3)
    return float(demand(PlantConfig(Ksv=KSV), DisturbanceConfig(), _sine(a), t).use.max())


def host(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*_python_cmd("ehss_rt.host.cli:main"), *args],
                          capture_output=True, text=True, timeout=90)  # fmt: skip


@pytest.fixture(scope="module")
def serve(tmp_path_factory: pytest.TempPathFactory) -> Any:
    d = tmp_path_factory.mktemp("serve")
    cfg = d / "service.toml"
    cfg.write_text(SERVICE_TOML)
    with ServeProcess(cfg, d / "serve.log") as proc:
        yield proc
        if proc.proc.poll() is None:
            proc.stop()


def _run(serve: Any, a: float, path: Path) -> Recording:
    r = host("run", "--command", serve.command, "--telemetry", serve.telemetry,
             "--reference", "sine", "--param", f"amplitude={a}", "--param", "frequency=1",
             "--controller", "proposed", "--duration", "4", "--approach", "--record", str(path),
             "--json", "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr + r.stdout
    return Recording.load(path)


def test_feasible_sine_no_warning(serve: Any, tmp_path: Path) -> None:
    assert _use(0.005) < 0.6  # inside the valve's capacity
    rec = _run(serve, 0.005, tmp_path / "ok.csv")
    assert not (rec.array("warn").astype(int) & WARN_CAPACITY).any()


def test_infeasible_sine_raises_the_warning_not_a_fault(serve: Any, tmp_path: Path) -> None:
    assert _use(0.012) > 1.3  # 75 mm/s asks 1.37x the open valve's flow
    rec = _run(serve, 0.012, tmp_path / "beyond.csv")
    warn = (rec.array("warn").astype(int) & WARN_CAPACITY) != 0
    assert warn.any()
    assert (rec.array("fault").astype(int) == 0).all()
    st = json.loads(host("status", "--command", serve.command, "--telemetry",
                         serve.telemetry, "--json").stdout)["status"]  # fmt: skip
    assert st["fault"] is None


def test_health_counts_the_warnings(serve: Any, tmp_path: Path) -> None:
    # its own infeasible run: the module's service is shared, but with work stealing
    # between xdist workers this test may run in another worker (its own service) than
    # the test above, so it cannot count that test's warning
    _run(serve, 0.012, tmp_path / "beyond.csv")
    r = host("send", "--command", serve.command, "--telemetry", serve.telemetry, "deactivate")
    assert r.returncode == 0, r.stderr
    final = serve.stop()
    cap = final["health"]["capacity"]
    assert cap["warnings"] >= 1 and cap["trajectory_exceeds_capacity"] is False
    assert cap["warn_after_s"] == pytest.approx(0.2)
