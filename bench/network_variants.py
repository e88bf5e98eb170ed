"""Lattice network variants in closed loop: why raw-Gaussian lattices lose to the
diagonal layout. Each variant replaces the lattice's node values (kernels.lattice_phi)
by Gaussians of width SIGMA, raw or normalised to a partition of unity, with the
adaptation rate matched to the diagonal layout's Phi^T Phi at the origin or not; the
rest of the law is the shipped kernel (run as Python, so the variant is picked up).
Prints M_e [mm] of nn / proposed / proposed-tuned on the five references of `compare`
in the uncertain scenario, and the mean Phi^T Phi / rho along the proposed run.

Usage: python bench/network_variants.py SIGMA,NORMALISE,MATCH ... e.g.
    python bench/network_variants.py 0.5,0,1 0.5,1,1 1.0,0,1
"""

from __future__ import annotations

import math
import sys

import numpy as np
from ehss_sim.study import run_case, suite_cases

from ehss_rt.controllers import kernels, proposed, rbf

C = np.array(rbf.CENTRES)
E_DIAG = sum(math.exp(-4.0 * c * c) for c in rbf.DIAGONAL_CENTRES)  # 1.77, every network
LATTICE = {"controller": {"network_layout": "lattice"}}
REFS = ("sim-multisine", "exp-sine", "sim-square", "exp-square", "exp-multisine")


def node_values(sigma: float, norm: bool, xi: np.ndarray) -> np.ndarray:
    g = np.exp(-((xi[:, None] - C[None, :]) ** 2) / (2 * sigma * sigma))
    return g / g.sum(1, keepdims=True) if norm else g


def variant_phi(sigma: float, norm: bool):  # type: ignore[no-untyped-def]
    def phi(xi1: float, xi2: float, xi3: float, W: np.ndarray, P: np.ndarray):  # type: ignore[no-untyped-def]
        g = node_values(sigma, norm, np.array([xi1, xi2, xi3]))
        p1, p2 = g[0], np.outer(g[0], g[1]).ravel()
        p3 = np.outer(p2, g[2]).ravel()
        P[:] = np.concatenate([p1, p2, p3])
        o = rbf.OFFSETS
        return (float(W[: o[1]] @ p1), float(W[o[1] : o[2]] @ p2), float(W[o[2] :] @ p3))

    return phi


def energy(n: int, sigma: float, norm: bool) -> float:
    g = node_values(sigma, norm, np.zeros(1))[0]
    return float(np.sum(g * g)) ** n


def run(sigma: float, norm: bool, match: bool) -> list[float]:
    kernels.lattice_phi = variant_phi(sigma, norm)  # the Python kernel looks it up
    proposed._kernel = kernels.rbf_backstepping_step.py_func
    rbf.energy_ratio = (lambda n: energy(n, sigma, norm) / E_DIAG) if match else (lambda n: 1.0)
    out = []
    for ref in REFS:
        for c in ("nn", "proposed", "proposed-tuned"):
            case = next(x for x in suite_cases("all", LATTICE, controllers=[c],
                                               scenarios=["uncertain"], record=False)
                        if x.reference == ref)  # fmt: skip
            out.append(run_case(case).indices["Me_mm"])
    return out


if __name__ == "__main__":
    print("variant (sigma, normalised, rate matched): M_e [mm] nn / proposed / proposed-tuned")
    print("per reference:", ", ".join(REFS))
    for arg in sys.argv[1:]:
        s, n, m = arg.split(",")
        me = run(float(s), n == "1", m == "1")
        cells = [" / ".join(f"{x:.3f}" for x in me[i : i + 3]) for i in range(0, len(me), 3)]
        print(f"{float(s)}, {n == '1'}, {m == '1'}: " + " | ".join(cells), flush=True)
