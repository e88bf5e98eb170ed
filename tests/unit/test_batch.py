"""The compiled batch (ehss_sim.batch) is run_case, sample for sample: every controller
kind, both scenarios, a square (start from rest) and a multisine, noise on."""

from __future__ import annotations

import pytest
from ehss_sim.batch import run_case_compiled
from ehss_sim.study import RunCase, run_case


@pytest.mark.parametrize("controller", ["pid", "dsc-tuned", "nn", "proposed"])
@pytest.mark.parametrize(("scenario", "reference"),
                         [("uncertain", "sim-multisine"), ("nominal", "exp-square")])
def test_compiled_batch_equals_run_case(controller: str, scenario: str, reference: str) -> None:
    case = RunCase(scenario, reference, controller, 1.5, t_start=0.2, record_extra=True)
    a, b = run_case(case), run_case_compiled(case)
    assert list(b.y) == pytest.approx(list(a.y), rel=1e-9, abs=1e-12)
    assert list(b.u) == pytest.approx(list(a.u), rel=1e-9, abs=1e-9)
    assert list(b.x2_hat) == pytest.approx(list(a.x2_hat), rel=1e-9, abs=1e-12)
    assert list(b.xd) == list(a.xd) and list(b.t) == list(a.t)
    for k in ("Me_mm", "mu_mm", "sigma_mm", "du_mean_V"):
        assert b.indices[k] == pytest.approx(a.indices[k], rel=1e-9), k
    assert b.indices["nonfinite"] == a.indices["nonfinite"] is False


def test_compiled_batch_equals_run_case_on_the_lattice() -> None:
    """The other network layout ([controller] network_layout) through the same loop."""
    over = {"controller": {"network_layout": "lattice"}}
    case = RunCase("uncertain", "sim-multisine", "proposed", 1.0, over)
    a, b = run_case(case), run_case_compiled(case)
    assert list(b.u) == pytest.approx(list(a.u), rel=1e-9, abs=1e-9)


def test_compiled_batch_with_the_supervisor_limit_binding() -> None:
    """A slew limit that binds: the batch applies Supervisor.limit as run_case does."""
    over = {"supervisor": {"slew_v_per_s": 200.0}}  # 0.2 V per period
    case = RunCase("uncertain", "exp-sine", "proposed", 1.0, over)
    a, b = run_case(case), run_case_compiled(case)
    assert list(b.u) == pytest.approx(list(a.u), rel=1e-9, abs=1e-9)
    du = max(abs(x - y) for x, y in zip(list(a.u)[1:], list(a.u)[:-1], strict=True))
    assert du <= 0.2 + 1e-12  # it did bind


@pytest.mark.parametrize("name", ["sim-multisine", "sim-square", "exp-sine", "exp-square",
                                  "exp-multisine", "constant"])
def test_sample_array_equals_sample(name: str) -> None:
    import numpy as np

    from ehss_rt.reference import build_reference
    from ehss_rt.signals import RefSample

    ref = build_reference({"name": name})
    t = np.arange(0, 12001) * 1e-3
    xd, xd1 = ref.sample_array(t)
    r = RefSample()
    for k in range(0, len(t), 7):
        ref.sample(float(t[k]), r)
        assert xd[k] == pytest.approx(r.xd, rel=1e-12, abs=1e-15), k
        assert xd1[k] == pytest.approx(r.xd1, rel=1e-12, abs=1e-14), k


def test_a_rig_config_runs_at_its_loop_rate() -> None:
    """`tune --config` / `simulate --config` on a 200 Hz rig: the runs step at 5 ms, as
    the rig's loop will (gains found at 1 ms are not the gains for 5 ms)."""
    over = {"loop": {"rate_hz": 200.0}}
    case = RunCase("nominal", "exp-sine", "pid", 1.0, over, record_extra=True)
    assert case.dt == 0.005
    assert RunCase("nominal", "exp-sine", "pid", 1.0).dt == 0.001  # the default loop
    a, b = run_case(case), run_case_compiled(case)
    assert a.steps == b.steps == 200
    assert list(b.t)[:2] == pytest.approx([0.005, 0.010])
    assert list(b.u) == pytest.approx(list(a.u), rel=1e-9, abs=1e-9)
