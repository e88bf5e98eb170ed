"""PID of the paper's eq. (47), with anti-windup and a filtered derivative.

    u = kp e + ki * integral(e) dt + kd * de/dt,    e = x1d - x1   [m]

Sign convention: e = x1d - x1 (the paper writes e1, but its eq. (12) defines
e1 = x1 - x1d; with that sign positive gains would push the piston away from the
reference). A positive u opens the valve towards chamber 1 (eq. (1)-(3): x_v = Ksv u,
P_L rises, x3 = P_L A pushes +x1), so e > 0 must give u > 0.

Discretisation at the fixed period dt:
- integral: explicit (forward) rectangle, I_k = I_{k-1} + e_k dt, with conditional
  integration as anti-windup: the step's integration is discarded when the unsaturated
  output exceeds u_max and e would push it further out (e u > 0);
- derivative: first-order low-pass D(s) = s / (Tf s + 1) on e, Tf = 1/(2 pi fc),
  discretised by backward Euler, D_k = (Tf D_{k-1} + e_k - e_{k-1}) / (Tf + dt), which is
  stable for every Tf >= 0. Default cutoff fc = 50 Hz: ten times below Nyquist at 1 kHz,
  far above the loop's bandwidth (a few Hz), so it only removes sensor noise.

The period's arithmetic is `kernels.pid_step` (numba-compiled where installed), which
the 1 kHz service and the offline batch share.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import BaseModel

from ehss_rt.controllers import kernels as K
from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.common import merge_gains
from ehss_rt.controllers.gains import PIDGains
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import RefSample, State

# The per-period maths, shared with the compiled batch (which runs it compiled). Here
# the same source runs as Python on a tuple: for these few lines the call into compiled
# code (~0.85 us) costs more than the arithmetic (0.60 us, `bench controllers`).
_kernel = K.pid_step.py_func


class PID(Controller):
    """eq. (47). State: I (integral of e [m s]), D (filtered de/dt [m/s]), e_prev [m]."""

    name: ClassVar[str] = "pid"
    Gains: ClassVar[type[BaseModel]] = PIDGains
    gains: PIDGains

    def __init__(
        self, gains: PIDGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0
    ) -> None:
        super().__init__(dt, u_max)
        self.nominal = nominal  # unused by PID; kept for a uniform constructor
        self._apply(PIDGains.model_validate(gains))
        self.I = 0.0
        self.D = 0.0
        self.e_prev = 0.0
        self._started = False

    def _apply(self, g: PIDGains) -> None:
        self.gains = g
        self.kp, self.ki, self.kd = g.kp, g.ki, g.kd
        self.Tf = 1.0 / (2.0 * math.pi * g.d_cutoff_hz)
        self.inv_Tf_dt = 1.0 / (self.Tf + self.dt)
        c = (g.kp, g.ki, g.kd, self.Tf, self.inv_Tf_dt, self.dt, self.u_max)
        assert len(c) == K.N_PID  # the layout of kernels.P_*
        self._c = np.array(c, dtype=np.float64)  # for the compiled batch
        self._ct = c  # for _kernel

    def set_gains(self, gains: BaseModel | dict) -> None:
        """New gains (a full PIDGains or a partial dict), bounded by PIDGains, applied
        without a bump: the integrator is re-preloaded so the output at the current
        error is unchanged (possible only if the new ki > 0)."""
        new = merge_gains(self.gains, gains)
        u_old = self.kp * self.e_prev + self.ki * self.I + self.kd * self.D
        self._apply(new)
        if self._started and self.ki > 0.0:
            self.I = (u_old - self.kp * self.e_prev - self.kd * self.D) / self.ki

    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        """Bumpless: D = 0, e_prev = current e, and I preloaded so that a step at the same
        (s, r) returns u0: u = kp e + ki (I + e dt) = u0."""
        e = r.xd - s.x1
        if not math.isfinite(e):
            e = 0.0
        self.e_prev = e
        self.D = 0.0
        if self.ki > 0.0 and math.isfinite(u0):
            self.I = (u0 - self.kp * e) / self.ki - e * self.dt
        else:
            self.I = 0.0
        self._started = True

    def _step(self, s: State, r: RefSample) -> float:
        e = r.xd - s.x1
        if not self._started:  # first call without reset(): start from I = 0, no kick
            self.e_prev = e if e - e == 0.0 else 0.0
            self._started = True
        u, self.I, self.D, self.e_prev = _kernel(self._ct, self.I, self.D, self.e_prev, s.x1, r.xd)
        return u
