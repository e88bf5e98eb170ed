"""One source, two runs: the numba-compiled kernel of the RBF laws and the same
function run as plain Python (`.py_func`) agree to rounding, per step and in closed loop."""

from __future__ import annotations

import math

import pytest
from ehss_sim.study import RunCase, run_case

from ehss_rt import jit
from ehss_rt.controllers import kernels, proposed, rbf
from ehss_rt.controllers.nn import NNBackstepping, NNGains
from ehss_rt.controllers.proposed import Proposed, ProposedGains
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import RefSample, State

P = HydraulicParams()
compiled = pytest.mark.skipif(
    not jit.COMPILED, reason="numba not importable (or EHSS_RT_NO_JIT set): nothing to compare"
)


def _inputs(k: int) -> tuple[State, RefSample]:
    t = k * 1e-3
    s = State(0.004 * math.sin(3 * t) + 3e-4 * math.sin(40 * t),
              0.012 * math.cos(3 * t) + 0.01 * math.cos(40 * t), 400.0 * math.sin(2 * t))
    return s, RefSample(0.004 * math.sin(3 * t), 0.012 * math.cos(3 * t))


@compiled
@pytest.mark.parametrize("layout", rbf.LAYOUTS)
@pytest.mark.parametrize("cls", [Proposed, NNBackstepping])
def test_compiled_equals_python_per_step(
    cls: type, layout: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    gains = ProposedGains() if cls is Proposed else NNGains()
    fast = cls(gains, P, 1e-3, network_layout=layout)
    slow = cls(gains, P, 1e-3, network_layout=layout)
    py = kernels.rbf_backstepping_step.py_func
    for k in range(600):
        s, r = _inputs(k)
        uf = fast._step(s, r)
        monkeypatch.setattr(proposed, "_kernel", py)
        # the Python kernel calls the layout's network kernel as Python too
        monkeypatch.setattr(kernels, "diagonal_phi", kernels.diagonal_phi.py_func)
        monkeypatch.setattr(kernels, "lattice_phi", kernels.lattice_phi.py_func)
        us = slow._step(s, r)
        monkeypatch.undo()
        assert uf == pytest.approx(us, rel=1e-12, abs=1e-12), k
    assert fast._W.tolist() == pytest.approx(slow._W.tolist(), rel=1e-10, abs=1e-18)


@compiled
def test_compiled_equals_python_in_closed_loop(monkeypatch: pytest.MonkeyPatch) -> None:
    case = RunCase("uncertain", "sim-multisine", "proposed", 1.0)
    fast = run_case(case)
    monkeypatch.setattr(proposed, "_kernel", kernels.rbf_backstepping_step.py_func)
    slow = run_case(case)
    assert list(fast.u) == pytest.approx(list(slow.u), rel=1e-9, abs=1e-9)
    assert fast.indices["Me_mm"] == pytest.approx(slow.indices["Me_mm"], rel=1e-9)


def test_nonfinite_commits_nothing() -> None:
    c = Proposed(ProposedGains(), P, 1e-3)
    for k in range(50):
        c.step(*_inputs(k))
    W, s = c._W.copy(), c._s.copy()
    assert math.isnan(kernels.rbf_backstepping_step(c._c, c._s, c._W, math.nan, 0, 0, 0, 0))
    assert (c._W == W).all() and (c._s == s).all()
