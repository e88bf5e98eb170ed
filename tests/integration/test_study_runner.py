"""The closed-loop runner and tuning search in-process (short runs)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor

import pytest
from ehss_sim.study import CONTROLLERS, SUITES, RunCase, build_config, run_case, suite_cases
from ehss_sim.tuning import Candidate, evaluate, tune_controller

from ehss_rt.config import ConfigError


def test_run_is_deterministic_and_tracks() -> None:
    case = RunCase("uncertain", "exp-sine", "pid", 1.5, t_start=1.0, record_extra=True)
    a, b = run_case(case), run_case(case)
    assert a.indices == b.indices  # seeded noise: the same run twice
    assert len(a.t) == 1500 and a.t[1] - a.t[0] == pytest.approx(1e-3)
    assert a.indices["Me_mm"] < 5.0  # tracks a 5 mm sine, if not well
    # the controller saw the sensor, not the truth: measured x is quantised to 1 um
    assert all(abs(x / 1e-6 - round(x / 1e-6)) < 1e-6 for x in a.x_meas[:200])
    assert any(abs(x - y) > 5e-7 for x, y in zip(a.x_meas, a.y, strict=True))


def test_suite_cases_cover_the_matrix() -> None:
    cases = suite_cases("all")
    assert len(cases) == 2 * len(SUITES["all"]) * len(CONTROLLERS)
    assert {c.t_start for c in cases if c.reference == "sim-square"} == {0.0}


def test_overlay_errors_name_the_key() -> None:
    with pytest.raises(ConfigError, match=r"plant\.beta_e"):
        build_config("uncertain", {"plant": {"beta_e": "soft"}})
    cfg = build_config("uncertain", {"plant": {"B": 5000.0}})
    assert cfg.plant.B == 5000.0 and cfg.plant.Fc == 300.0  # preset kept, one key changed
    assert cfg.nominal.B == 1200.0


def test_tuning_improves_or_keeps_the_start_in_parallel() -> None:
    with ProcessPoolExecutor(2) as ex:
        res = tune_controller("pid", ex, n_init=3, rounds=1, batch=2, duration_scale=0.15)
    assert res["evaluations"] == 1 + 3 + 2
    assert res["objective_mm"] <= res["start_objective_mm"]
    assert set(res["gains"]) >= {"kp", "ki", "kd"}


def test_bad_candidate_is_penalised_not_raised() -> None:
    c = Candidate("dsc", {"alpha2": 1e-5}, duration_scale=0.05)  # below dt/2: rejected
    assert evaluate(c) >= 1e6
