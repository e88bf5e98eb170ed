"""The paper's controller: RBF-NN adaptive backstepping with dynamic surface control,
eq. (11)-(40), with the typos fixed consistently with the Lyapunov function (41).

Plant in the form (6) with nominal model functions (7) and unknown lumped terms d_i:

    x1' = x2 + d1,   x2' = g2 x3 + f2_nom + d2,   x3' = g3 u + f3_nom + d3.

f2_nom = -(K/m) x1 - (B/m) x2 - (Fc/m) tanh(x2/v_s): eq. (7) plus the Coulomb friction of
eq. (4) when [nominal] Fc > 0 (identified by `ehss-rt identify`; 0, the paper's f2, by
default): the known part of the friction leaves d2, so W2_hat learns only the rest.

Each d_i is estimated by an RBF network (8)-(9), d_i_hat = s_i W_i_hat^T Phi_i(X_i),
X1 = [x1], X2 = [x1, x2], X3 = [x1, x2, x3] (normalised, see rbf.py), s_i a physical
scale (below). Per step, as implemented (g1 = 1):

    e1 = x1 - x1d                                                        (12)
    x2d = -d1_hat - k1 e1 + x1d'                     (13), sign fixed so (15) holds
    alpha2 x2c' + x2c = x2d                                              (14)
    e2 = x2 - x2c                                                        (22)
    x3d = (-d2_hat - k2 e2 - g1 e1 + x2c' - f2_nom) / g2                 (23)
    alpha3 x3c' + x3c = x3d                                              (24), (34)
    e3 = x3 - x3c                                                        (32)
    u = (-d3_hat - k3 e3 - g2 e2 + x3c' - f3_nom) / g3                   (never printed)
    z1' = -k1 z1 + g1 z2 + g1 (x2c - x2d)            (16), duplicated z2 removed
    z2' = -k2 z2 - g1 z1 + g2 z3 + g2 (x3c - x3d)                        (26)
    z3' = -k3 z3 - g2 z2 [+ g3 (u_sat - u)]                              (36)
    v_i = e_i - z_i                                                      (17)(27)(37)
    zb_i = x_i - x_i_hat                                                 (18)(28)(38)
    x1_hat' = d1_hat + g1 x2 + beta1 zb1                                 (19)
    x2_hat' = d2_hat + g2 x3 + f2_nom + beta2 zb2                        (29)
    x3_hat' = d3_hat + g3 u_sat + f3_nom + beta3 zb3                     (39)
    W_i_hat' = gamma_i [((v_i + gamma_zi zb_i) / E_i) Phi_i - delta_i W_i_hat]  (20)(30)(40)

With these, v1' = -k1 v1 + v2 + ~d1, v2' = -k2 v2 - v1 + g2 v3 + ~d2, v3' = -k3 v3 - g2 v2
+ ~d3: the cross terms cancel in V = sum v_i^2/2 + ... (41), as (43) states.

Units (documented choices, see docs/paper-notes.md):
- E_i normalises the error fed to the adaptive law: E1 = x1_scale [m], E2 = v_max [m/s],
  E3 = F_max = Ps A [N]; W_i is then dimensionless and the paper's gamma/delta act on
  O(1) numbers. This is the law (20) for the weighted Lyapunov term
  s_i E_i W~^T W~ / (2 gamma_i) instead of W~^T W~ / (2 gamma_i).
- s_i scales the network output to the size of the term it estimates: s1 = v_max
  [m/s], s2 = F_max/m [m/s^2], s3 = g3(x3 = 0) u_max [N/s] (the largest x_i' the
  nominal model can produce).
- The optional "+ g3 (u_sat - u)" in (36) (default on) is the same device as the
  (x3c - x3d) terms of (16)/(26): it keeps the known saturation error out of v3, so the
  weights do not wind up while the valve is saturated.

One implementation serves two controllers: `RBFBackstepping` below is this law with the
compensation signals and prediction models as a construction-time switch
(`compensated`). `Proposed` switches them on; `nn.NNBackstepping`, the paper's baseline
(49), switches them off: z_i = 0 so v_i = e_i, no prediction error (gamma_zi = 0) and
the prediction models (19)(29)(39) are not stepped, which leaves the classic law
W_i_hat' = gamma_i ((e_i / E_i) Phi_i - delta_i W_i_hat).

RBF networks: the layout of rbf.py named by ``[controller] network_layout`` (diagonal:
7 nodes per network, the default; lattice: 5, 25 and 125 nodes for X1, X2, X3); the
per-period maths is kernels.rbf_backstepping_step (one source, numba-compiled where
installed, see ehss_rt/jit.py). Explicit Euler at dt for filters, compensation signals,
prediction models and weights.
sign(u) in g3: g3 > 0 for either sign, so sign(u) = sign(numerator) exactly.
A non-finite input or result commits nothing (the base class returns 0.0 and flags it);
reset() zeroes the weights (deterministic restart; a fresh and a reset controller
behave identically).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel

from ehss_rt.controllers import kernels as K
from ehss_rt.controllers import rbf
from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.common import check_filter_constant, merge_gains
from ehss_rt.controllers.gains import NetworkGains, ProposedGains
from ehss_rt.model import HydraulicParams, NominalCoeffs, force_max, velocity_max
from ehss_rt.signals import RefSample, State

_kernel = K.rbf_backstepping_step


class RBFBackstepping(Controller):

    """The law above, shared by `Proposed` and `nn.NNBackstepping` (not registered itself).

    `compensated` (class attribute, fixed per subclass): True runs z_i (16)(26)(36), the
    prediction models (19)(29)(39) and the adaptive laws on v_i + gamma_zi zb_i
    (20)(30)(40); False leaves z_i = x_i_hat = 0, unstepped, and adapts on e_i (49).
    State: x2c, x3c, z1..z3, x1_hat..x3_hat (`_s`), W1_hat..W3_hat on the layout of
    rbf.py (7 + 7 + 7 or 5 + 25 + 125 weights, `_W`); constants in `_c`. The per-period maths is
    `kernels.rbf_backstepping_step` on these three float64 arrays (numba-compiled where
    installed), the one implementation the service and the offline runs share.
    """

    gains: NetworkGains

    compensated: ClassVar[bool] = True

    def __init__(
        self, gains: NetworkGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0,
        network_layout: str = "diagonal",
    ) -> None:  # fmt: skip
        super().__init__(dt, u_max)
        self.layout = rbf.layout(network_layout)  # fixed for the object's life
        self.nominal = nominal
        self.nom = NominalCoeffs(nominal)
        n = self.nom
        # physical scales (see module docstring)
        self.v_max = velocity_max(nominal, u_max)  # E2 and the x2 input scale [m/s]
        self.F_max = force_max(nominal)  # E3 and the x3 input scale [N]
        self.s1 = self.v_max  # d1 scale [m/s]
        self.s2 = self.F_max * n.c2  # d2 scale [m/s^2]
        self.s3 = n.kg3 * math.sqrt(n.Ps) * u_max  # d3 scale [N/s]
        self._s = np.zeros(K.N_STATE)
        self._W = np.zeros(self.layout.n_weights)
        self._P = np.zeros(K.N_SCRATCH)  # the kernel's scratch (node values)
        g = self.Gains.model_validate(gains)
        assert isinstance(g, NetworkGains)  # every Gains of this family is one
        self._apply(g)
        self._clear()

    def _compensation_gains(self, g: Any) -> tuple[float, ...]:
        """(beta1..3, gamma_z1..3, saturation term on/off) of (19)-(40); unused when
        the compensation is off, hence zeros there (NNGains has no such fields)."""
        if not self.compensated:
            return (0.0,) * 7
        return (
            *(g.beta1, g.beta2, g.beta3, g.gamma_z1, g.gamma_z2, g.gamma_z3),
            1.0 if g.saturation_compensation else 0.0,
        )

    def _apply(self, g: NetworkGains) -> None:
        """g: the class's Gains (ProposedGains or NNGains, both NetworkGains)."""
        check_filter_constant("alpha2", g.alpha2, self.dt)
        check_filter_constant("alpha3", g.alpha3, self.dt)
        dt = self.dt
        n = self.nom
        self.gains = g
        # Euler step of W' = (gamma/rho) ((q/E) Phi - delta W):  W <- W leak + (rate q) Phi,
        # leak = 1 - dt gamma delta / rho, rate = dt gamma / (E rho): E_i and the
        # layout's rho_i (1 on the diagonal, the lattice's energy ratio) folded in
        rho = self.layout.rho
        c = (
            1.0 if self.compensated else 0.0,
            *(g.k1, g.k2, g.k3, 1.0 / g.alpha2, 1.0 / g.alpha3),
            *(1.0 / g.x1_scale, 1.0 / self.v_max, 1.0 / self.F_max, self.s1, self.s2, self.s3),
            dt * g.gamma1 / (g.x1_scale * rho[0]),
            dt * g.gamma2 / (self.v_max * rho[1]),
            dt * g.gamma3 / (self.F_max * rho[2]),
            *((1.0, 1.0, 1.0) if g.leakage == "e" else (  # e-mod: leak in the kernel
                1.0 - dt * g.gamma1 * g.delta1 / rho[0],
                1.0 - dt * g.gamma2 * g.delta2 / rho[1],
                1.0 - dt * g.gamma3 * g.delta3 / rho[2],
            )),
            *(n.a21, n.a22, n.c2, n.a32, n.a33, n.Ps, n.inv_A, n.dp_min, n.kg3, dt),
            *self._compensation_gains(g),
            self.u_max,
            self.layout.code,
            n.a2f,  # eq. (4)'s nominal Coulomb friction in f2 (7)
            n.inv_vs,
            *(g.w_max,) * 3,
            *((g.delta1, g.delta2, g.delta3) if g.leakage == "e" else (0.0, 0.0, 0.0)),
            g.dead_zone,
            1.0 if g.freeze_on_saturation else 0.0,
        )
        assert len(c) == K.N_CONST  # the layout of kernels.C_*
        self._c = np.array(c, dtype=np.float64)

    def set_gains(self, gains: BaseModel | dict) -> None:
        """Bounded by the class's Gains; filters, compensation signals, prediction models
        and weights are kept, so the change enters through the filters without a reset."""
        self._apply(merge_gains(self.gains, gains))

    # named views of the packed state (for tests, telemetry and the host link)
    @property
    def x2c(self) -> float:
        return float(self._s[0])

    @property
    def x3c(self) -> float:
        return float(self._s[1])

    @property
    def W1_hat(self) -> list[float]:
        o = self.layout.offsets
        return self._W[o[0] : o[1]].tolist()

    @property
    def W2_hat(self) -> list[float]:
        o = self.layout.offsets
        return self._W[o[1] : o[2]].tolist()

    @property
    def W3_hat(self) -> list[float]:
        return self._W[self.layout.offsets[2] :].tolist()

    def adaptive_peak(self) -> float:
        """max |W_i_hat| over the three networks (20)(30)(40); inf if one is non-finite.
        The kernel keeps it while it updates the weights (kernels.S_PEAK)."""
        return float(self._s[K.S_PEAK])

    def _clear(self) -> None:
        self._s[:] = 0.0  # x2c, x3c, z1, z2, z3, x1_hat, x2_hat, x3_hat, max |W_hat|
        self._W[:] = 0.0
        self._started = False

    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        """Weights zeroed; z_i(0) = 0 (16)(26)(36); x_i_hat(0) = x_i (19)(29)(39) (0 when
        not compensated); x2c(0) = x2d(0), x3c(0) = x3d(0) (14)(24), so x2c' = x3c' = 0
        at the first step. u0 is not used (no integrator to preload; the law is static
        once filters start)."""
        self._clear()
        n = self.nom
        g = self.gains
        x1, x2, x3 = s.x1, s.x2, s.x3
        xd, xd1 = r.xd, r.xd1
        if not math.isfinite(x1 + x2 + x3 + xd + xd1):
            x1 = x2 = x3 = xd = xd1 = 0.0
        e1 = x1 - xd
        x2d = -g.k1 * e1 + xd1  # (13) with W1_hat = 0
        e2 = x2 - x2d
        f2 = n.f2(x1, x2)  # (7)
        x3d = (-g.k2 * e2 - e1 - f2) / n.c2  # (23) with W2_hat = 0, x2c' = 0
        self._s[0] = x2d
        self._s[1] = x3d
        if self.compensated:
            self._s[5:8] = (x1, x2, x3)
        self._started = True

    def _step(self, s: State, r: RefSample) -> float:
        if not self._started:
            self._reset(s, r, 0.0)
        return _kernel(self._c, self._s, self._W, self._P, s.x1, s.x2, s.x3, r.xd, r.xd1)


class Proposed(RBFBackstepping):
    """eq. (11)-(40): `RBFBackstepping` with the compensation signals and prediction
    models on. State: x2c, x3c, z1..z3, x1_hat..x3_hat, W1_hat..W3_hat (7 each)."""

    name: ClassVar[str] = "proposed"
    Gains: ClassVar[type[BaseModel]] = ProposedGains
    compensated: ClassVar[bool] = True

    @property
    def z(self) -> tuple[float, float, float]:
        """(z1, z2, z3), eq. (16)(26)(36)."""
        return self._s[2], self._s[3], self._s[4]

    @property
    def x_hat(self) -> tuple[float, float, float]:
        """(x1_hat, x2_hat, x3_hat), eq. (19)(29)(39)."""
        return self._s[5], self._s[6], self._s[7]
