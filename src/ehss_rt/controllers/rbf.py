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


def exp_constants(n_inputs: int) -> tuple[float, float, float, float]:
    """(q, K0, K1, K2) for the hot-path form used by the controllers:

        phi_j = E * R^(j-3) * K_j,  E = exp(-q S2),  R = exp(q S1),  K_j = exp(-kappa_j)

    (since 2 q c_j S1 = (j-3) q S1 for c_j = (j-3)/2), i.e. two exp() per network
    instead of seven. K0, K1, K2 belong to |c| = 1.5, 1, 0.5 (K for c = 0 is 1).
    The controllers clip q S1 to +-100: beyond that E underflows to 0 first, so the
    clip changes nothing but keeps R^3 finite.
    """
    q, kap = node_constants(n_inputs)
    return q, math.exp(-kap[0]), math.exp(-kap[1]), math.exp(-kap[2])
