"""Gaussian RBF networks of eq. (8)-(9), with the centres and widths the paper omits.

    f(X) = W^T Phi(X),   phi_j(X) = exp(-||X - c_j||^2 / (2 sigma^2))

Inputs are normalised first, xi = x / scale (position by `x1_scale`, velocity by the
nominal no-load speed at u_max, force by Ps A), so every input lies mostly in [-1, 1]
whatever the units. Two layouts, chosen by ``[controller] network_layout`` and always
the same for both NN laws (nn, proposed and their -tuned variants):

- ``"diagonal"`` (default): 7 centres c_j [1, ..., 1] on the diagonal, c_j in
  {-1.5, -1, ..., 1.5}, width 0.5 sqrt(n) for n inputs (21 weights). Phi depends only on
  sum(xi) and sum(xi^2), so Phi([0.3, -0.7]) == Phi([-0.7, 0.3]): no function of x2
  apart from x1 can be represented; the networks act as smooth adaptive bias
  estimators. Measured best in closed loop (docs/paper-notes.md, README "The networks").
- ``"lattice"``: a tensor grid, every combination of CENTRES = {-1, -0.5, 0, 0.5, 1}
  per input (X1: 5, X2: 25, X3: 125 nodes, 155 weights), one width SIGMA = 0.5 = the
  spacing: the covering layout of Sanner & Slotine's and Ge & Wang's adaptive RBF
  designs, which can approximate any smooth f(x1, ..., xn) on the covered box
  (tests/unit/test_rbf_approximation.py; the diagonal layout fails that test). The node
  values are normalised to a partition of unity (`phi_lattice`): with raw Gaussians of
  width = spacing the learnt weights grew large and of alternating sign between nodes
  and nn / proposed tracked 17x / 7x worse in the uncertain scenario (measured,
  docs/paper-notes.md); normalised, each output is a convex blend of nearby weights.

A Gaussian of the Euclidean distance factorises over inputs,
phi_(i,j,k) = g(xi1 - c_i) g(xi2 - c_j) g(xi3 - c_k) with g(d) = exp(-d^2/(2 sigma^2)):
the lattice kernel computes 5 one-dimensional Gaussians per input and the 155 node
values as products. Node order: the last input varies fastest (itertools.product);
`phi_reference` / `phi_diagonal` are the literal eq. (9) the unit tests compare with.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

CENTRES: tuple[float, ...] = (-1.0, -0.5, 0.0, 0.5, 1.0)  # per input, normalised
N_C = len(CENTRES)
SIGMA = 0.5  # width of every node (= the lattice spacing)
N_INPUTS = (1, 2, 3)  # X1 = [x1], X2 = [x1, x2], X3 = [x1, x2, x3]
N_NODES: tuple[int, ...] = tuple(N_C**n for n in N_INPUTS)  # (5, 25, 125)
# where W_i_hat lives in the one flat weight vector of a controller
OFFSETS: tuple[int, ...] = (0, N_NODES[0], N_NODES[0] + N_NODES[1])
N_WEIGHTS = sum(N_NODES)


def energy_ratio(n_inputs: int) -> float:
    """rho_n = Phi^T Phi at the origin of the n-input normalised lattice (`phi_lattice`)
    over Phi^T Phi on the diagonal layout (~1.77 for every network there): the adaptive
    laws divide gamma_i by it, so that the paper's gamma_i gives every network the
    adaptation speed gamma s Phi^T Phi / E it has on the diagonal layout (0.162, 0.0466,
    0.0134 for 1, 2, 3 inputs)."""
    g = [math.exp(-(c * c) / (2.0 * SIGMA * SIGMA)) for c in CENTRES]
    one = sum(x * x for x in g) / sum(g) ** 2  # normalised Phi^T Phi, 1 input
    diag = sum(math.exp(-4.0 * c * c) for c in DIAGONAL_CENTRES)  # (c-c_j)^2 n/(2 0.25 n)
    return one**n_inputs / diag


def phi_reference(xi: Sequence[float], sigma: float = SIGMA) -> list[float]:
    """eq. (9) literally over the lattice: phi_j = exp(-||xi - c_j||^2 / (2 sigma^2))."""
    out = []
    for c in itertools.product(CENTRES, repeat=len(xi)):
        d2 = sum((x - cj) ** 2 for x, cj in zip(xi, c, strict=True))
        out.append(math.exp(-d2 / (2.0 * sigma * sigma)))
    return out


def phi_lattice(xi: Sequence[float]) -> list[float]:
    """The lattice's node values as the controllers use them: eq. (9) normalised to a
    partition of unity, phi_j / sum_k phi_k (Moody & Darken's normalised RBF). On the
    tensor grid the sum factorises over inputs, so the kernel normalises the 1-D
    Gaussians instead (same values, no extra cost)."""
    p = phi_reference(xi)
    s = sum(p)
    return [v / s for v in p]


# --- the diagonal layout ---------------------------------------------------------------
DIAGONAL_CENTRES: tuple[float, ...] = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)
N_DIAG = len(DIAGONAL_CENTRES)


def phi_diagonal(xi: Sequence[float]) -> list[float]:
    """eq. (9) literally over the diagonal layout: 7 centres c_j [1, ..., 1], width
    0.5 sqrt(n) for n inputs."""
    s2 = 0.25 * len(xi)
    return [
        math.exp(-sum((x - c) ** 2 for x in xi) / (2.0 * s2)) for c in DIAGONAL_CENTRES
    ]


# --- the choice ------------------------------------------------------------------------
LAYOUTS = ("diagonal", "lattice")  # kernels.rbf_backstepping_step's c[C_LAYOUT] = index


@dataclass(frozen=True)
class Layout:
    """Where W_i_hat lives in a controller's flat weight vector, and rho_i, the factor
    the adaptive laws divide gamma_i by (1 on the diagonal layout, whose Phi^T Phi is
    ~1.77 for every network; energy_ratio on the lattice, so the paper's gamma_i gives
    the same adaptation speed gamma Phi^T Phi)."""

    name: str
    code: float  # index in LAYOUTS, the kernel's switch
    n_nodes: tuple[int, int, int]
    rho: tuple[float, float, float]

    @property
    def offsets(self) -> tuple[int, int, int]:
        return (0, self.n_nodes[0], self.n_nodes[0] + self.n_nodes[1])

    @property
    def n_weights(self) -> int:
        return sum(self.n_nodes)


def layout(name: str) -> Layout:
    if name == "diagonal":
        return Layout(name, 0.0, (N_DIAG, N_DIAG, N_DIAG), (1.0, 1.0, 1.0))
    if name == "lattice":
        rho = (energy_ratio(1), energy_ratio(2), energy_ratio(3))
        return Layout(name, 1.0, (N_NODES[0], N_NODES[1], N_NODES[2]), rho)
    raise ValueError(f"network_layout: unknown {name!r}; known: {', '.join(LAYOUTS)}")


def phi(name: str, xi: Sequence[float]) -> list[float]:
    """eq. (9) literally for `name`'s layout (the tests' reference)."""
    return phi_diagonal(xi) if name == "diagonal" else phi_lattice(xi)
