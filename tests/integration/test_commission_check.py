"""`ehss-rt commission check` on the simulated rig, lock-step, through the real Rig and
Service: a correct rig passes every step; a wrong position sign, a wrong valve polarity
and a wrong valve scale, each seeded on ten plants drawn from the robustness box (noisy
sensors), are caught by the step that owns them, with the config line to change, and
the procedure stops there. The exit status says which."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from ehss_sim.commission import draw_plant

from ehss_rt.apps.commission import FAIL, NOT_RUN, PASS, SKIP, Step, run_checks
from ehss_rt.config import config_from_dict

SEEDS = range(1, 11)


def _config(seed: int, rig: dict[str, Any] | None = None,
            plant: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    truth = draw_plant(seed)  # a plant unlike [nominal] (the paper's), noisy sensors
    truth["plant"].update(plant or {})
    return {"loop": {"mode": "lockstep"}, "rig": rig or {}, "channel": {"enabled": False},
            **truth}  # fmt: skip


def _run(data: dict[str, Any]) -> list[Step]:
    return run_checks(config_from_dict(data, "test"), data)


def _failed(steps: list[Step]) -> Step:
    bad = [s for s in steps if s.status == FAIL]
    assert len(bad) == 1, [(s.name, s.status, s.summary) for s in steps]
    after = steps[bad[0].n :]
    assert all(s.status == NOT_RUN for s in after)  # it refuses to go past a failure
    return bad[0]


# name -> (config overlay, the step that must fail, what its fix must say)
SEEDED: dict[str, tuple[dict[str, Any], str, str]] = {
    "wrong position sign": ({"rig": {"position_sign": -1}}, "valve polarity",
                            "[rig] position_sign = 1"),
    "wrong valve polarity": ({"rig": {"valve_polarity": -1}}, "valve polarity",
                             "[rig] valve_polarity = 1"),
    "swapped chambers": ({"rig": {"chambers_swapped": True}}, "valve polarity",
                         "[rig] chambers_swapped = false"),
    # the valve 2.5x (and 0.4x) the gain [nominal] says: a wrong full scale
    "valve 2.5x the model": ({"plant": {"Ksv": 1.5e-6}}, "valve scale", "[nominal] Ksv = "),
    "valve 0.4x the model": ({"plant": {"Ksv": 2.4e-7}}, "valve scale", "[nominal] Ksv = "),
}  # fmt: skip


@pytest.mark.slow
def test_a_correct_rig_passes_every_step_on_ten_plants() -> None:
    for seed in SEEDS:
        steps = _run(_config(seed))
        assert [s.status for s in steps] == [PASS, PASS, SKIP, PASS, PASS, PASS, PASS], (
            seed, [(s.name, s.summary) for s in steps])  # fmt: skip
        scale = steps[4].measured["ratio_to_model"]
        assert 1 / 1.5 <= scale <= 1.5


@pytest.mark.slow
@pytest.mark.parametrize("case", list(SEEDED))
def test_a_seeded_fault_is_caught_ten_of_ten_with_the_line_to_change(case: str) -> None:
    overlay, step_name, fix = SEEDED[case]
    caught = 0
    for seed in SEEDS:
        steps = _run(_config(seed, overlay.get("rig"), overlay.get("plant")))
        bad = _failed(steps)
        assert bad.name == step_name, (seed, bad.name, bad.summary)
        assert fix in bad.fix, (seed, bad.fix)
        caught += 1
    assert caught == len(SEEDS)


def _cli(cfg: Path) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).with_name("ehss-rt")
    return subprocess.run([str(exe), "commission", "check", "--config", str(cfg), "--json"],
                          capture_output=True, text=True, timeout=300)  # fmt: skip


@pytest.mark.slow
def test_cli_exit_status_and_report(tmp_path: Path) -> None:
    good = tmp_path / "good.toml"
    good.write_text(tomli_w.dumps(_config(3)))
    p = _cli(good)
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert rep["passed"] and [s["status"] for s in rep["steps"]].count("PASS") == 6
    assert "7. fault reaction" in p.stderr and "every step passed" in p.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(tomli_w.dumps(_config(3, {"position_sign": -1})))
    p = _cli(bad)
    assert p.returncode == 1
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert not rep["passed"]
    step = rep["steps"][3]
    assert step["status"] == "FAIL" and "position_sign = 1" in step["fix"]
    assert step["measured"]["travel_m"]["+"] < 0.0  # what it measured
    assert "fix: [rig] position_sign = 1" in p.stderr
    assert rep["steps"][4]["status"] == "NOT RUN"
    invalid = tmp_path / "invalid.toml"
    invalid.write_text("[rig]\nposition_sign = 2\n")
    p = _cli(invalid)
    assert p.returncode == 2 and "rig.position_sign" in p.stderr
