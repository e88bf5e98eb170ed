"""The study CLI as a user runs it: real `ehss-rt` subprocesses, short durations."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROW_KEYS = {"scenario", "reference", "controller", "Me_mm", "mu_mm", "sigma_mm", "u_max_V"}
CONTROLLERS = {
    "pid", "pid-tuned", "dsc", "dsc-tuned", "nn", "nn-tuned", "proposed", "proposed-tuned"
}  # fmt: skip


def _ehss_rt(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("ehss-rt")
    cmd = [str(exe), *args] if exe.exists() else [sys.executable, "-m", "ehss_rt.cli", *args]
    return subprocess.run(
        cmd, cwd=cwd, capture_output=True, text=True, timeout=300, env={**os.environ}
    )


@pytest.mark.slow
def test_compare_json_shape(tmp_path: Path) -> None:
    p = _ehss_rt("compare", "--suite", "sim", "--json", "--duration", "0.6",
                 "--out", str(tmp_path / "figs"), cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert {"suite", "rows", "simulated_s", "wall_s", "realtime_factor"} <= set(out)
    assert out["suite"] == "sim"
    rows = out["rows"]
    assert len(rows) == 2 * 2 * len(CONTROLLERS)  # scenarios x references x controllers
    assert {r["controller"] for r in rows} == CONTROLLERS
    assert {r["scenario"] for r in rows} == {"nominal", "uncertain"}
    assert {r["reference"] for r in rows} == {"sim-multisine", "sim-square"}
    for r in rows:
        assert set(r) >= ROW_KEYS
        for k in ("Me_mm", "mu_mm", "sigma_mm", "u_max_V"):
            assert isinstance(r[k], float) and r[k] >= 0.0, r
        assert r["mu_mm"] <= r["Me_mm"]
        assert r["u_max_V"] <= 10.0
    assert out["simulated_s"] == pytest.approx(len(rows) * 0.6)
    assert out["realtime_factor"] == pytest.approx(out["simulated_s"] / out["wall_s"])
    pngs = sorted(x.name for x in (tmp_path / "figs").glob("*.png"))
    assert pngs == [
        "nominal_sim-multisine.png", "nominal_sim-square.png",
        "uncertain_sim-multisine.png", "uncertain_sim-square.png",
    ]  # fmt: skip
    assert all((tmp_path / "figs" / n).stat().st_size > 10_000 for n in pngs)


@pytest.mark.slow
def test_compare_table_on_stdout(tmp_path: Path) -> None:
    p = _ehss_rt("compare", "--suite", "exp", "--duration", "0.3", "--controllers",
                 "pid,proposed", cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    lines = p.stdout.splitlines()
    assert "realtime factor" in lines[0]
    body = [ln for ln in lines if ln.startswith(("nominal", "uncertain"))]
    assert len(body) == 2 * 3 * 2
    assert any("exp-multisine" in ln and "proposed" in ln for ln in body)


@pytest.mark.slow
def test_simulate_json_csv_plot(tmp_path: Path) -> None:
    csv_path, png = tmp_path / "run.csv", tmp_path / "run.png"
    p = _ehss_rt("simulate", "--controller", "pid", "--reference", "sim-square", "--duration",
                 "1.0", "--scenario", "uncertain", "--json", "--csv", str(csv_path),
                 "--plot", str(png), cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["controller"] == "pid" and out["reference"] == "sim-square"
    assert out["samples"] == 1000
    assert out["Me_norm"] == pytest.approx(out["Me_mm"] / 10.0)  # step height 10 mm
    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1000
    assert float(rows[0]["xd_m"]) == pytest.approx(-0.005)
    assert max(abs(float(r["u_V"])) for r in rows) == pytest.approx(out["u_max_V"], rel=1e-5)
    assert png.stat().st_size > 10_000


@pytest.mark.slow
def test_bad_config_one_clear_message(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant]\nbeta_e = -7e8\n")
    p = _ehss_rt("compare", "--suite", "sim", "--config", str(bad), "--duration", "0.1",
                 cwd=tmp_path)  # fmt: skip
    assert p.returncode == 2
    assert "plant.beta_e" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert "Traceback" not in p.stderr
    bad.write_text("[sensor]\nx_noise = 1e-6\n")
    p = _ehss_rt("simulate", "--controller", "pid", "--reference", "exp-sine", "--config",
                 str(bad), cwd=tmp_path)  # fmt: skip
    assert p.returncode == 2 and "sensor.x_noise" in p.stderr


@pytest.mark.slow
def test_config_overlays_the_scenario(tmp_path: Path) -> None:
    """A [disturbance] in the file changes the run; the rest of the preset stays."""
    cfg = tmp_path / "load.toml"
    cfg.write_text("[disturbance]\nF0 = 3000.0\n")
    args = ("simulate", "--controller", "pid", "--reference", "constant", "--duration", "0.5",
            "--json")  # fmt: skip
    base = json.loads(_ehss_rt(*args, cwd=tmp_path).stdout)
    loaded = json.loads(_ehss_rt(*args, "--config", str(cfg), cwd=tmp_path).stdout)
    assert loaded["Me_mm"] > base["Me_mm"] + 0.01


@pytest.mark.slow
def test_tune_through_a_pluggable_executor(tmp_path: Path) -> None:
    """`--executor module:callable` (here the stdlib's thread pool) runs the candidates."""
    out = tmp_path / "gains.json"
    p = _ehss_rt("tune", "--controllers", "pid", "--n-init", "2", "--rounds", "1", "--batch",
                 "2", "--duration-scale", "0.1", "--executor",
                 "concurrent.futures:ThreadPoolExecutor", "--out", str(out), "--quiet",
                 cwd=tmp_path)  # fmt: skip
    assert p.returncode == 0, p.stderr
    rec = json.loads(out.read_text())
    assert set(rec["pid"]) >= {"kp", "ki", "kd"}
    assert rec["command"].startswith("ehss-rt tune --controllers pid")
    assert rec["search"]["pid"]["evaluations"] == 1 + 2 + 2
    assert rec["objective_mm"]["pid"] <= rec["search"]["pid"]["start_objective_mm"]
