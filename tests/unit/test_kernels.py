"""One source, two runs: the numba-compiled kernel of the RBF laws and the same
function run as plain Python (`.py_func`) agree to rounding, per step and in closed loop."""

from __future__ import annotations

import math

import kernels_before
import numpy as np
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
    assert math.isnan(kernels.rbf_backstepping_step(c._c, c._s, c._W, c._P, math.nan, 0, 0,
                                                    0, 0))
    assert (c._W == W).all() and (c._s == s).all()


def _drive(k: int) -> tuple[float, float, float, float, float]:
    """Fixed inputs wide enough to leave the networks' centres and saturate u."""
    t = k * 1e-3
    return (0.02 * math.sin(2.1 * t) + 1e-3 * math.sin(37 * t), 0.3 * math.cos(5 * t),
            3e4 * math.sin(1.3 * t), 0.02 * math.sin(2.1 * t + 0.3), 0.04 * math.cos(2.1 * t))


# the lattice (more centres) takes ~10 s a case on a loaded machine: `slow`, the
# diagonal layout keeps the same code paths in the inner loop
@pytest.mark.parametrize("layout", [pytest.param(n, marks=pytest.mark.slow) if n == "lattice"
                                    else n for n in rbf.LAYOUTS])
@pytest.mark.parametrize("cls", [Proposed, NNBackstepping])
@pytest.mark.parametrize("run", ["compiled", "python"])
def test_kernel_equals_the_allocating_one(cls: type, layout: str, run: str) -> None:
    """The preallocated kernel (scratch P, max |W| kept in s[S_PEAK]) gives the previous
    implementation's u, state and weights to 1e-12 on the same inputs, and the peak it
    keeps is numpy's max |W| of the same weights (tests/unit/kernels_before.py)."""
    if run == "compiled" and not jit.COMPILED:
        pytest.skip("numba not importable (or EHSS_RT_NO_JIT set): the Python run covers it")
    gains = ProposedGains() if cls is Proposed else NNGains()
    new = cls(gains, P, 1e-3, network_layout=layout)
    c, s_old, W_old = new._c, np.zeros(8), np.zeros(new.layout.n_weights)
    s0, r0 = _inputs(0)
    new._reset(s0, r0, 0.0)
    s_old[:] = new._s[:8]
    step = kernels.rbf_backstepping_step if run == "compiled" else \
        kernels.rbf_backstepping_step.py_func
    if run == "python":  # the Python kernel calls the layout's network kernel as Python
        kernels_phi = (kernels.diagonal_phi, kernels.lattice_phi)
        kernels.diagonal_phi = kernels.diagonal_phi.py_func
        kernels.lattice_phi = kernels.lattice_phi.py_func
    try:
        for k in range(3000):
            x1, x2, x3, xd, xd1 = _drive(k)
            u_new = step(c, new._s, new._W, new._P, x1, x2, x3, xd, xd1)
            u_old = kernels_before.rbf_backstepping_step(c, s_old, W_old, x1, x2, x3, xd, xd1)
            assert u_new == pytest.approx(u_old, rel=1e-12, abs=1e-12), k
            assert np.allclose(new._s[:8], s_old, rtol=1e-12, atol=1e-15), k
            assert np.allclose(new._W, W_old, rtol=1e-12, atol=1e-15), k
            assert new.adaptive_peak() == float(np.max(np.abs(new._W))), k
    finally:
        if run == "python":
            kernels.diagonal_phi, kernels.lattice_phi = kernels_phi
    assert new.adaptive_peak() > 0.0


def test_peak_is_inf_for_a_non_finite_weight() -> None:
    """A weight update that overflows (inf) or is undefined (NaN) leaves an inf peak for
    the divergence check. (An inf weight can only come from such an update: a
    non-finite network output commits nothing.)"""
    for leak, w0 in ((1e308, 10.0), (math.inf, 0.0)):  # 10 x 1e308 = inf; 0 x inf = NaN
        c = Proposed(ProposedGains(), P, 1e-3)
        c.step(*_inputs(0))
        c._W[0] = w0
        c._c[kernels.C_L1] = leak
        u = kernels.rbf_backstepping_step(c._c, c._s, c._W, c._P, *_drive(1))
        assert math.isfinite(u) and not math.isfinite(c._W[0])
        assert c.adaptive_peak() == math.inf
