"""The networks can approximate: the adaptive law alone, driven along a recorded
closed-loop trajectory, learns a known function of (x1, x2) on the lattice layout; the
diagonal layout cannot.

Trajectory: `simulate`'s run of the proposed controller (lattice networks) on
sim-multisine in the uncertain scenario (10 s, measured x1 and estimated x2),
normalised as the controllers normalise them (x1 / 10 mm, x2 / v_max), so it covers
what a network really sees.
Target: f = tanh(3 xi2) - 0.5 xi1, the shape of what the step-2 network must learn
(Coulomb friction in x2, a spring mismatch in x1). Law: eq. (20)'s gradient form with
the approximation error as its error signal, W' = gamma ((f - W^T Phi) Phi - delta W),
gamma = 50, delta = 0.001, explicit Euler at 1 ms, four passes. Residual: RMS of
(W^T Phi - f) over the trajectory with the learnt weights frozen, over RMS of f.
Measured: lattice (normalised node values, as the controllers use them) 0.175 (raw
Gaussians: 0.151), diagonal 2.59 (worse than W = 0: it fits S1 and S2, not x2).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from ehss_sim.study import RunCase, run_case

from ehss_rt.controllers import rbf
from ehss_rt.model import HydraulicParams, velocity_max


@pytest.fixture(scope="module")
def trajectory() -> tuple[np.ndarray, np.ndarray]:
    lattice = {"controller": {"network_layout": "lattice"}}  # the run the numbers came from
    res = run_case(RunCase("uncertain", "sim-multisine", "proposed", 10.0, lattice,
                           record_extra=True))  # fmt: skip
    xi1 = np.asarray(res.x_meas) / 0.01  # x1_scale
    xi2 = np.asarray(res.x2_hat) / velocity_max(HydraulicParams())
    assert xi2.max() > 0.8 and xi2.min() < -0.7 and abs(xi1).max() > 0.6  # it moves
    return xi1, xi2


def residual(
    phi: Callable[[Sequence[float]], list[float]], xi1: np.ndarray, xi2: np.ndarray
) -> float:
    f = np.tanh(3.0 * xi2) - 0.5 * xi1
    Phi = np.array([phi([a, b]) for a, b in zip(xi1, xi2, strict=True)])
    W = np.zeros(Phi.shape[1])
    dt, gamma, delta = 1e-3, 50.0, 1e-3
    for _ in range(4):
        for k in range(len(f)):
            W += dt * gamma * ((f[k] - W @ Phi[k]) * Phi[k] - delta * W)
    return math.sqrt(np.mean((Phi @ W - f) ** 2) / np.mean(f**2))


def test_lattice_learns_a_function_of_x1_and_x2(trajectory) -> None:  # type: ignore[no-untyped-def]
    assert residual(rbf.phi_lattice, *trajectory) < 0.2


def test_diagonal_layout_fails_the_same_test(trajectory) -> None:  # type: ignore[no-untyped-def]
    assert residual(rbf.phi_diagonal, *trajectory) > 0.5
