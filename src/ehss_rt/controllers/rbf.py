"""Gaussian RBF networks of eq. (8)-(9), with the centres and widths the paper omits.

    f(X) = W^T Phi(X),   phi_j(X) = exp(-||X - c_j||^2 / (2 sigma^2))

Choices (the paper gives none; compared in docs/paper-notes.md):
- inputs are normalised first, xi = x / scale (position by `x1_scale`, velocity by the
  nominal no-load speed at u_max, force by Ps A), so every input lies mostly in [-1, 1]
  whatever the units;
- centres on a **lattice** (tensor grid) covering the normalised input space: every
  combination of CENTRES = {-1, -0.5, 0, 0.5, 1} per input, so an n-input network has
  5^n nodes (X1: 5, X2: 25, X3: 125; 155 weights in all). This is the covering layout
  of Sanner & Slotine's and Ge & Wang's adaptive RBF designs: it can approximate any
  smooth f(x1, ..., xn) on the covered box, unlike centres on the diagonal
  c_j [1, ..., 1], where Phi depends only on sum(xi) and sum(xi^2), so
  Phi([0.3, -0.7]) == Phi([-0.7, 0.3]) and no function of x2 apart from x1 can be
  represented (kept below as `phi_diagonal` for the comparison test);
- one width sigma = 0.5 = the lattice spacing for every node and input: a node has
  fallen to exp(-1/2) at a neighbour's centre and the output is smooth between nodes.

A Gaussian of the Euclidean distance factorises over inputs,
phi_(i,j,k) = g(xi1 - c_i) g(xi2 - c_j) g(xi3 - c_k) with g(d) = exp(-d^2/(2 sigma^2)):
the kernels (kernels.py) compute 5 one-dimensional Gaussians per input (15 exp() in
all) and the 155 node values as products. Node order: the last input varies fastest
(index = (i n_c + j) n_c + k), as itertools.product; `phi_reference` is the literal
eq. (9) the unit tests compare the kernels with.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

CENTRES: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)  # per input, normalised
N_C = len(CENTRES)
SIGMA = 0.5  # width of every node (= the lattice spacing)
N_INPUTS = (1, 2, 3)  # X1 = [x1], X2 = [x1, x2], X3 = [x1, x2, x3]
N_NODES: tuple[int, ...] = tuple(N_C**n for n in N_INPUTS)  # (5, 25, 125)
# where W_i_hat lives in the one flat weight vector of a controller
OFFSETS: tuple[int, ...] = (0, N_NODES[0], N_NODES[0] + N_NODES[1])
N_WEIGHTS = sum(N_NODES)


def energy_ratio(n_inputs: int) -> float:
    """rho_n = Phi^T Phi at the origin of the n-input lattice over that of the 1-input
    one (1, 1.77, 3.14): the adaptive laws divide gamma_i by it, so that the paper's
    gamma_i gives every network the adaptation speed gamma s Phi^T Phi / E it had on
    the 7-node diagonal layout (Phi^T Phi ~ 1.77 there for every network)."""
    one = sum(math.exp(-(c * c) / (SIGMA * SIGMA)) for c in CENTRES)  # Phi^T Phi, 1 input
    return one ** (n_inputs - 1)


def phi_reference(xi: Sequence[float], sigma: float = SIGMA) -> list[float]:
    """eq. (9) literally over the lattice: phi_j = exp(-||xi - c_j||^2 / (2 sigma^2))."""
    out = []
    for c in itertools.product(CENTRES, repeat=len(xi)):
        d2 = sum((x - cj) ** 2 for x, cj in zip(xi, c, strict=True))
        out.append(math.exp(-d2 / (2.0 * sigma * sigma)))
    return out


# --- the former layout, for the comparison (docs/paper-notes.md, tests) ---------------
DIAGONAL_CENTRES: tuple[float, ...] = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)


def phi_diagonal(xi: Sequence[float]) -> list[float]:
    """The layout used until issue 10: 7 centres c_j [1, ..., 1] on the diagonal,
    width 0.5 sqrt(n) for n inputs."""
    s2 = 0.25 * len(xi)
    return [
        math.exp(-sum((x - c) ** 2 for x in xi) / (2.0 * s2)) for c in DIAGONAL_CENTRES
    ]
