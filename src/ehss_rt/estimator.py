"""Velocity estimate x2 from measured position x1 and load force x3 = P_L A.

The rig measures position and chamber pressures only; every controller here except PID
needs x2. A linear extended-state observer (ESO) on the mechanical half of eq. (5):

    x1' = x2
    x2' = (x3 - K x1 - B x2) / m + a       (x3 measured: a known input)
    a'  = 0                                (a: everything the nominal model misses,
                                            F_L/m, friction, parameter error)

discretised exactly for the state (Phi = expm(A dt), by a converged Taylor series at
construction) with the force entering as a first-order hold (mean of the previous and
this period's x3), and run as a *current* estimator (predict, then correct with this
period's position), so the velocity returned for sample k already uses y_k:

    xh-_k = Phi xh_{k-1} + Gamma (x3_{k-1} + x3_k) / 2
    xh_k  = xh-_k + L (y_k - x1h-_k)

(Explicit Euler here would lag the velocity by dt/2 times the acceleration, ~0.1 mm/s
on the paper's sine; the exact Phi removes that.)

L places the three poles of the error dynamics (I - L C) Phi at z = exp(-bandwidth dt)
(the discrete image of a triple pole at s = -bandwidth), by Ackermann's formula at
construction. One update is `eso_update_k` on a flat constant vector: the compiled batch
runs it numba-compiled, this class (the service) the same source as Python (faster for
a call this small).

Default bandwidth 200 rad/s: above the hydraulic natural frequency (75 rad/s) and the
backstepping loops (k_i = 40 1/s), yet 1 um position quantisation gives only ~10 um/s
of velocity noise (see tests/unit/test_estimator.py).
"""

from __future__ import annotations

import math

import numpy as np

from ehss_rt.jit import njit
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import State

DEFAULT_BANDWIDTH = 200.0  # [rad/s]


@njit("UniTuple(float64, 5)(float64[::1], float64, float64, float64, float64, float64, "
      "float64)")  # fmt: skip
def eso_update_k(
    c: np.ndarray, p: float, v: float, a: float, x3_prev: float, x1_meas: float, x3_meas: float
) -> tuple[float, float, float, float, float]:
    """One period on c = (Phi rows of x1, x2 (6), Gamma (2), L (3)): predict over the
    last dt, correct with this period's position. Returns the committed state
    (x1_hat, x2_hat, a_hat, x3_prev), unchanged when anything is non-finite, and the
    velocity to report."""
    F = 0.5 * (x3_prev + x3_meas)  # first-order hold of the force
    # prediction, xh- = Phi xh + Gamma F
    pp = c[0] * p + c[1] * v + c[2] * a + c[6] * F
    vp = c[3] * p + c[4] * v + c[5] * a + c[7] * F
    # correction with this period's position
    e = x1_meas - pp
    pn = pp + c[8] * e
    vn = vp + c[9] * e
    an = a + c[10] * e
    if math.isfinite(pn + vn + an + x3_meas):  # a bad sample does not poison the state
        return pn, vn, an, x3_meas, vn
    return p, v, a, x3_prev, vn


# The service runs the same source as Python on a tuple: the call into compiled code
# (~0.9 us) costs more than these few lines (0.8 us); the compiled batch runs it compiled.
_update = eso_update_k.py_func


def discretise(nominal: HydraulicParams, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(Phi, Gamma) = (expm(A dt), int_0^dt expm(A s) ds B) by Taylor series (A dt is
    small: 20 terms are exact to rounding)."""
    b = nominal.B / nominal.m
    k = nominal.K / nominal.m
    A = np.array([[0.0, 1.0, 0.0], [-k, -b, 1.0], [0.0, 0.0, 0.0]])
    B = np.array([0.0, 1.0 / nominal.m, 0.0])
    Phi = np.eye(3)
    S = np.eye(3) * dt  # int_0^dt expm(A s) ds
    term = np.eye(3)
    for n in range(1, 20):
        term = term @ (A * dt) / n
        Phi = Phi + term
        S = S + term * dt / (n + 1)
    return Phi, S @ B


def observer_gain(nominal: HydraulicParams, dt: float, bandwidth: float) -> tuple[float, ...]:
    """L = (l1, l2, l3) of the current estimator, poles of (I - L C) Phi at exp(-bw dt)."""
    Phi, _ = discretise(nominal, dt)
    C = np.array([[1.0, 0.0, 0.0]])
    # (I - L C) Phi = Phi - L (C Phi): observer form for the pair (Phi, C Phi)
    Cp = C @ Phi
    Ob = np.vstack([Cp, Cp @ Phi, Cp @ Phi @ Phi])
    z0 = math.exp(-bandwidth * dt)
    # desired characteristic polynomial (z - z0)^3 evaluated at Phi (Ackermann)
    M = Phi - z0 * np.eye(3)
    L = M @ M @ M @ np.linalg.solve(Ob, np.array([0.0, 0.0, 1.0]))
    return float(L[0]), float(L[1]), float(L[2])


class StateEstimator:
    """ESO for x2 (see module docstring). `update` fills out.x1 = measured position,
    out.x2 = estimated velocity, out.x3 = measured force P_L A."""

    def __init__(
        self, nominal: HydraulicParams, dt: float, bandwidth: float = DEFAULT_BANDWIDTH
    ) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if not (bandwidth > 0.0 and bandwidth * dt < 2.0):
            raise ValueError(f"bandwidth must be in (0, 2/dt) = (0, {2 / dt}) rad/s")
        self.dt = dt
        self.bandwidth = bandwidth
        self.nominal = nominal
        self.l1, self.l2, self.l3 = observer_gain(nominal, dt, bandwidth)
        Phi, Gamma = discretise(nominal, dt)
        # rows of x1, x2 of Phi; Gamma (a's row is [0 0 1], Gamma 0 there); L
        self._c = np.array([*Phi[:2, :].ravel(), Gamma[0], Gamma[1], self.l1, self.l2,
                            self.l3], dtype=np.float64)  # fmt: skip
        self._ct = tuple(self._c.tolist())  # the same numbers for _update (the array: batch)
        self._K = nominal.K
        self._im = 1.0 / nominal.m
        self.x1_hat = 0.0
        self.x2_hat = 0.0
        self.a_hat = 0.0  # lumped acceleration disturbance [m/s^2]
        self._x3_prev = 0.0

    def reset(self, x1: float, x3: float) -> None:
        """Start at rest at the measured position, with the measured force taken as in
        equilibrium with the nominal spring (a_hat absorbs the rest), so there is no
        velocity transient: a = -(x3 - K x1)/m."""
        if not math.isfinite(x1 + x3):
            x1 = x3 = 0.0
        self.x1_hat = x1
        self.x2_hat = 0.0
        self.a_hat = -(x3 - self._K * x1) * self._im
        self._x3_prev = x3

    def update(self, x1_meas: float, x3_meas: float, out: State) -> None:
        """One period: predict over the last dt, correct with this period's position."""
        self.x1_hat, self.x2_hat, self.a_hat, self._x3_prev, v = _update(
            self._ct, self.x1_hat, self.x2_hat, self.a_hat, self._x3_prev, x1_meas, x3_meas
        )
        out.x1 = x1_meas
        out.x2 = v
        out.x3 = x3_meas
