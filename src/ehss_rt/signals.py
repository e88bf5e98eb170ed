"""The small records a controller exchanges with the estimator and the reference.

Mutable and slotted: the loop keeps one of each and updates it in place every period.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(slots=True)
class State:
    """The state a controller sees (paper's notation, after eq. (4)).

    x1 = y [m] measured; x2 = dy/dt [m/s] estimated (see ehss_rt.estimator);
    x3 = P_L * A = (p1 - p2) * A [N] measured.
    """

    x1: float = 0.0
    x2: float = 0.0
    x3: float = 0.0


@dataclass(slots=True)
class RefSample:
    """The reference at one instant: x1d and its first three time derivatives."""

    xd: float = 0.0  # [m]
    xd1: float = 0.0  # [m/s]
    xd2: float = 0.0  # [m/s^2]
    xd3: float = 0.0  # [m/s^3]
