"""Backstepping with dynamic surface control, the paper's baseline eq. (48).

The paper prints only the last line, u = -(k3 z3 + f3 + g2 z2 + S2/tau2)/g3. Written out
with the paper's own steps (12)-(14), (22)-(24), (32) on the nominal model (7), without
the NN terms, compensation signals and prediction models of the proposed design:

    e1  = x1 - x1d                                            (12)
    x2d = -k1 e1 + x1d'                                       (13) without W1_hat
    alpha2 x2c' + x2c = x2d                                   (14)
    e2  = x2 - x2c                                            (22)
    x3d = (-k2 e2 - g1 e1 + x2c' - f2_nom) / g2               (23) without W2_hat
    alpha3 x3c' + x3c = x3d                                   (24)
    e3  = x3 - x3c                                            (32)
    u   = (-k3 e3 - g2 e2 + x3c' - f3_nom) / g3               (48); S2/tau2 is x3c'

g1 = 1; f2_nom, f3_nom, g2, g3 from eq. (7) with the nominal parameters (F_L = 0,
d_i = 0); f2_nom carries [nominal] Fc, eq. (4)'s Coulomb friction (model.f2_nominal).
V = (e1^2 + e2^2 + e3^2)/2 gives V' = -sum k_i e_i^2 + (filter errors).
g3 > 0 for every sign, so sign(u) = sign(numerator) resolves g3's sign(u) exactly.
The filters are integrated by explicit Euler at dt (alpha > dt/2 is enforced). The
period is `kernels.dsc_step` (numba-compiled where installed), shared with the batch.
"""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
from pydantic import BaseModel

from ehss_rt.controllers import kernels as K
from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.common import check_filter_constant, merge_gains
from ehss_rt.controllers.gains import DSCGains
from ehss_rt.model import HydraulicParams, NominalCoeffs
from ehss_rt.signals import RefSample, State

_kernel = K.dsc_step  # the per-period maths (48), shared with the compiled batch


class DSC(Controller):
    """eq. (48). State: x2c, x3c (the command filters (14), (24))."""

    name: ClassVar[str] = "dsc"
    Gains: ClassVar[type[BaseModel]] = DSCGains
    gains: DSCGains

    def __init__(
        self, gains: DSCGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0
    ) -> None:
        super().__init__(dt, u_max)
        self.nominal = nominal
        self.nom = NominalCoeffs(nominal)
        self._apply(DSCGains.model_validate(gains))
        self.x2c = 0.0
        self.x3c = 0.0
        self._started = False

    def _apply(self, g: DSCGains) -> None:
        check_filter_constant("alpha2", g.alpha2, self.dt)
        check_filter_constant("alpha3", g.alpha3, self.dt)
        self.gains = g
        self.k1, self.k2, self.k3 = g.k1, g.k2, g.k3
        self.inv_alpha2 = 1.0 / g.alpha2
        self.inv_alpha3 = 1.0 / g.alpha3
        n, dt = self.nom, self.dt
        c = (g.k1, g.k2, g.k3, self.inv_alpha2, self.inv_alpha3, n.a21, n.a22, n.c2, n.a32,
             n.a33, n.Ps, n.inv_A, n.dp_min, n.kg3, dt, n.a2f, n.inv_vs)  # fmt: skip
        assert len(c) == K.N_DSC  # the layout of kernels.D_*
        self._c = np.array(c, dtype=np.float64)

    def set_gains(self, gains: BaseModel | dict) -> None:
        """Bounded by DSCGains; the filter states are kept, so a new k_i reaches u
        through the filters (14)/(24) rather than as a step in the virtual controls."""
        self._apply(merge_gains(self.gains, gains))

    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        """Filters start at the current virtual controls, x2c = x2d, x3c = x3d (the
        paper's x2c(0) = x2d(0), x3c(0) = x3d(0)), so x2c' = x3c' = 0 at the first step.
        u0 is not used: the law has no integrator to preload."""
        n = self.nom
        x1, x2 = s.x1, s.x2
        e1 = x1 - r.xd
        x2d = -self.k1 * e1 + r.xd1
        e2 = x2 - x2d
        f2 = n.f2(x1, x2)  # (7)
        x3d = (-self.k2 * e2 - e1 - f2) / n.c2
        if math.isfinite(x2d + x3d):
            self.x2c, self.x3c = x2d, x3d
        else:
            self.x2c = self.x3c = 0.0
        self._started = True

    def _step(self, s: State, r: RefSample) -> float:
        if not self._started:
            self._reset(s, r, 0.0)
        u, self.x2c, self.x3c = _kernel(self._c, self.x2c, self.x3c, s.x1, s.x2, s.x3, r.xd, r.xd1)
        return u
