"""`ehss-rt robustness`: reproducible draws, box errors, the detectors, and a worst
sample replayed exactly by the `simulate` command the study prints."""

from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ehss_sim.robustness import draw_samples, load_box, ringing

from ehss_rt.config import ConfigError

EXE = str(Path(sys.executable).parent / "ehss-rt")


def test_draws_depend_on_seed_and_index_only() -> None:
    box = load_box()
    five = draw_samples(box, 5, seed=7)
    assert draw_samples(box, 1, seed=7, first=3)[0].params == five[3].params
    assert draw_samples(box, 5, seed=8)[3].params != five[3].params
    for s in five:  # inside the box, controllers untouched
        for key, x in s.params.items():
            sec, k = key.split(".")
            lo, hi = box.ranges[sec][k]
            assert lo <= x <= hi
        assert "nominal" not in s.overlay and "controller" not in s.overlay
        s.config()  # a valid plant


@pytest.mark.parametrize(("text", "key"), [
    ("[scale]\nbeta = [0.5, 1.2]\n", "scale.beta"),
    ("[plant]\nPs = [23e6, 15e6]\n", "plant.Ps"),
    ("[disturbance]\nstep_dF = [0.0, 1.0]\n", "step_t"),
    ("[valve]\nx = [0, 1]\n", "[valve]"),
])  # fmt: skip
def test_bad_box_names_the_key(tmp_path: Path, text: str, key: str) -> None:
    p = tmp_path / "box.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_box(p)


def test_ringing_detector() -> None:
    t = np.arange(0, 4.0, 1e-3)
    lag = 2e-4 * np.sin(2 * np.pi * 1.0 * t)  # 0.2 mm in the reference's band: no ring
    ring = lag + 1e-4 * np.sin(2 * np.pi * 10.0 * t)  # + 0.1 mm at 10 Hz, sustained
    transient = lag + 5e-4 * np.exp(-t / 0.05) * np.sin(2 * np.pi * 10.0 * t)
    small = 1e-3 * np.sin(2 * np.pi * 1.0 * t) + 1e-4 * np.sin(2 * np.pi * 10.0 * t)
    assert not ringing(lag, 1e-3, 5.0)[0]
    assert ringing(ring, 1e-3, 5.0)[0]
    assert ringing(ring, 1e-3, 5.0)[1] == pytest.approx(0.1 / math.sqrt(2), rel=0.05)
    assert not ringing(transient, 1e-3, 5.0)[0]  # dies out within the first part
    assert not ringing(small, 1e-3, 5.0)[0]  # < RING_REL of a 1 mm lag error: not "well above"


@pytest.mark.slow
def test_study_json_figures_and_replay(tmp_path: Path) -> None:
    out = tmp_path / "rob"
    args = [EXE, "robustness", "--samples", "3", "--references", "exp-sine", "--controllers",
            "pid,proposed", "--duration", "1.5", "--json", "--no-progress", "--out", str(out)]
    p = subprocess.run(args, capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(p.stdout)
    assert res["samples"] == 3 and len(res["summary"]) == 2
    s = next(x for x in res["summary"] if x["controller"] == "proposed")
    assert s["runs"] == 3 and s["Me_mm"]["median"] <= s["Me_mm"]["p95"] <= s["Me_mm"]["max"]
    assert {"diverged_frac", "ringing_frac", "worst"} <= set(s)
    for f in res["figures"]:
        assert Path(f).read_bytes()[:4] == b"\x89PNG"
    worst = s["worst"][0]
    cmd = shlex.split(worst["command"])
    assert cmd[:2] == ["ehss-rt", "simulate"]
    rep = subprocess.run([EXE, *cmd[1:], "--json"], capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    assert json.loads(rep.stdout)["Me_mm"] == pytest.approx(worst["Me_mm"], rel=1e-9)
