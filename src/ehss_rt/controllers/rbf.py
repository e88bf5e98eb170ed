"""Gaussian RBF networks of eq. (8)-(9), with the centres and widths the paper omits.

    f(X) = W^T Phi(X),   phi_j(X) = exp(-||X - c_j||^2 / (2 sigma_j^2))

Choices (the paper gives none; see docs/paper-notes.md):
- inputs are normalised first, xi = x / scale (position by `x1_scale`, velocity by the
  nominal no-load speed at u_max, force by Ps A), so every input lies mostly in [-1, 1]
  whatever the units;
- 7 nodes per network with centres on the diagonal of the normalised input space,
  c_j = c_j [1, ..., 1] with c_j in {-1.5, -1, ..., 1.5} (evenly spaced, spacing 0.5),
  the usual choice for small adaptive RBF controllers;
- width sigma_n = 0.5 sqrt(n) for an n-input network: along the diagonal neighbouring
  nodes are 0.5 sqrt(n) apart, so a node has fallen to exp(-1/2) at its neighbour's
  centre and the network output is smooth between nodes.

The controllers evaluate eq. (9) unrolled in plain floats, using
||xi - c_j 1||^2 = S2 - 2 c_j S1 + n c_j^2 with S1 = sum(xi), S2 = sum(xi^2);
`phi_reference` below is the literal eq. (9) the unit tests compare them with.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

N_NODES = 7
CENTRES: tuple[float, ...] = (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)
SPACING = 0.5


def width(n_inputs: int) -> float:
    """sigma for an n-input network (same for every node)."""
    return SPACING * math.sqrt(n_inputs)


def phi_reference(xi: Sequence[float], sigma: float | None = None) -> list[float]:
    """eq. (9) literally: phi_j = exp(-||xi - c_j||^2 / (2 sigma^2)), c_j = c_j [1..1]."""
    n = len(xi)
    s = width(n) if sigma is None else sigma
    out = []
    for c in CENTRES:
        d2 = sum((x - c) ** 2 for x in xi)
        out.append(math.exp(-d2 / (2.0 * s * s)))
    return out


def node_constants(n_inputs: int) -> tuple[float, tuple[float, ...]]:
    """(q, kappa) for the unrolled form phi_j = exp(q (2 c_j S1 - S2) - kappa_j),
    q = 1/(2 sigma^2), kappa_j = q n c_j^2."""
    s = width(n_inputs)
    q = 1.0 / (2.0 * s * s)
    return q, tuple(q * n_inputs * c * c for c in CENTRES)
