"""NN adaptive backstepping, the paper's baseline eq. (49), read consistently.

The paper prints only u = -k3 z3 - z2 + W3^T Phi3(X3). We read it as the DSC design of
dsc.py plus RBF networks (8)-(9) that estimate the lumped uncertainties d1, d2, d3 with
the classic Lyapunov tuning law, without the proposed design's compensation signals z_i
(16)(26)(36) and prediction models (19)(29)(39):

    e1 = x1 - x1d;  x2d = -d1_hat - k1 e1 + x1d';  alpha2 x2c' + x2c = x2d
    e2 = x2 - x2c;  x3d = (-d2_hat - k2 e2 - e1 + x2c' - f2_nom) / g2;  alpha3 x3c' + x3c = x3d
    e3 = x3 - x3c;  u = (-d3_hat - k3 e3 - g2 e2 + x3c' - f3_nom) / g3
    d_i_hat = s_i W_i_hat^T Phi_i(X_i),   W_i_hat' = gamma_i ((e_i / E_i) Phi_i - delta_i W_i_hat)

Inputs, centres, widths, output scales s_i and error scales E_i exactly as in
proposed.py (see there and docs/paper-notes.md). Gains default to the proposed
controller's k_i, alpha_i, gamma_i, delta_i. Explicit Euler at dt; reset() zeroes W.
"""

from __future__ import annotations

import math
from typing import ClassVar

from pydantic import BaseModel, ConfigDict, Field

from ehss_rt.controllers import rbf
from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.common import check_filter_constant, merge_gains
from ehss_rt.model import HydraulicParams, NominalCoeffs, force_max, velocity_max
from ehss_rt.signals import RefSample, State

exp = math.exp
sqrt = math.sqrt
isfinite = math.isfinite
nan = math.nan


class NNGains(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    k1: float = Field(40.0, gt=0.0, le=1e4, description="step-1 gain [1/s]")
    k2: float = Field(40.0, gt=0.0, le=1e4, description="step-2 gain [1/s]")
    k3: float = Field(40.0, gt=0.0, le=1e4, description="step-3 gain [1/s]")
    alpha2: float = Field(0.002, gt=5e-4, le=1.0, description="filter (14) time constant [s]")
    alpha3: float = Field(0.002, gt=5e-4, le=1.0, description="filter (24) time constant [s]")
    gamma1: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 1")
    gamma2: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 2")
    gamma3: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 3")
    delta1: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 1")
    delta2: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 2")
    delta3: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 3")
    x1_scale: float = Field(
        0.01, gt=0.0, le=10.0, description="position normalisation of RBF input / e1 [m]"
    )


class NNBackstepping(Controller):
    """eq. (49). State: x2c, x3c, W1_hat..W3_hat (7 each).

    The hot path keeps constants, states and the 21 weights in three tuples unpacked
    once per step (one bytecode each instead of ~70 attribute loads); the named
    attributes are properties over them.
    """

    name: ClassVar[str] = "nn"
    Gains: ClassVar[type[BaseModel]] = NNGains

    def __init__(
        self, gains: NNGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0
    ) -> None:
        super().__init__(dt, u_max)
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt}")
        self.nominal = nominal
        self.gains_source = "given"
        self.nom = NominalCoeffs(nominal)
        n = self.nom
        # physical scales (see module docstring)
        self.v_max = velocity_max(nominal, u_max)  # E2 and the x2 input scale [m/s]
        self.F_max = force_max(nominal)  # E3 and the x3 input scale [N]
        self.s1 = self.v_max  # d1 scale [m/s]
        self.s2 = self.F_max * n.c2  # d2 scale [m/s^2]
        self.s3 = n.kg3 * math.sqrt(n.Ps) * u_max  # d3 scale [N/s]
        self._apply(NNGains.model_validate(gains))
        self._clear()

    def _apply(self, g: NNGains) -> None:
        check_filter_constant("alpha2", g.alpha2, self.dt)
        check_filter_constant("alpha3", g.alpha3, self.dt)
        dt = self.dt
        n = self.nom
        self.gains = g
        # Euler step of W' = gamma ((q/E) Phi - delta W):  W <- W leak + (rate q) Phi,
        # leak = 1 - dt gamma delta, rate = dt gamma / E (E_i folded in)
        self._c = (
            *(g.k1, g.k2, g.k3, 1.0 / g.alpha2, 1.0 / g.alpha3),
            *(1.0 / g.x1_scale, 1.0 / self.v_max, 1.0 / self.F_max, self.s1, self.s2, self.s3),
            *(dt * g.gamma1 / g.x1_scale, dt * g.gamma2 / self.v_max),
            dt * g.gamma3 / self.F_max,
            *(1.0 - dt * g.gamma1 * g.delta1, 1.0 - dt * g.gamma2 * g.delta2),
            1.0 - dt * g.gamma3 * g.delta3,
            *(n.a21, n.a22, n.c2, n.a32, n.a33, n.Ps, n.inv_A, n.dp_min, n.kg3, dt),
            *rbf.exp_constants(1),
            *rbf.exp_constants(2),
            *rbf.exp_constants(3),
        )

    def set_gains(self, gains: BaseModel | dict) -> None:
        """Bounded by NNGains; filters and weights are kept (no reset)."""
        self._apply(merge_gains(self.gains, gains))

    # named views of the packed state (for tests, telemetry and the host link)
    @property
    def x2c(self) -> float:
        return self._s[0]

    @property
    def x3c(self) -> float:
        return self._s[1]

    @property
    def W1_hat(self) -> list[float]:
        return list(self._W[0:7])

    @property
    def W2_hat(self) -> list[float]:
        return list(self._W[7:14])

    @property
    def W3_hat(self) -> list[float]:
        return list(self._W[14:21])

    def set_weights(self, W1: list[float], W2: list[float], W3: list[float]) -> None:
        """Load weights (e.g. from a previous run); 7 finite values each."""
        w = tuple(float(v) for v in (*W1, *W2, *W3))
        if len(w) != 3 * rbf.N_NODES or not all(math.isfinite(v) for v in w):
            raise ValueError("need 3 x 7 finite weights")
        self._W = w

    def _clear(self) -> None:
        self._s = (0.0, 0.0)  # x2c, x3c
        self._W = (0.0,) * (3 * rbf.N_NODES)
        self._started = False

    def _reset(self, s: State, r: RefSample, u0: float) -> None:
        """Weights zeroed; x2c(0) = x2d(0), x3c(0) = x3d(0) (14)(24). u0 is not used."""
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
        f2 = -n.a21 * x1 - n.a22 * x2
        x3d = (-g.k2 * e2 - e1 - f2) / n.c2  # (23) with W2_hat = 0, x2c' = 0
        self._s = (x2d, x3d)
        self._started = True

    def _step(self, s: State, r: RefSample) -> float:
        if not self._started:
            self._reset(s, r, 0.0)
        (k1, k2, k3, ia2, ia3, iX1, iV, iF, s1, s2, s3,
         rt1, rt2, rt3, l1, l2, l3, a21, a22, c2, a32, a33, Ps, iA, dpmin, kg3, dt,
         qa, Ka0, Ka1, Ka2, qb, Kb0, Kb1, Kb2, qc, Kc0, Kc1, Kc2) = self._c  # fmt: skip
        x2c, x3c = self._s
        (w10, w11, w12, w13, w14, w15, w16,
         w20, w21, w22, w23, w24, w25, w26,
         w30, w31, w32, w33, w34, w35, w36) = self._W  # fmt: skip
        x1 = s.x1
        x2 = s.x2
        x3 = s.x3

        # RBF networks (8)-(9), normalised inputs; phi_j = E R^(j-3) K_j (rbf.py)
        xi1 = x1 * iX1
        xi2 = x2 * iV
        xi3 = x3 * iF
        sq1 = xi1 * xi1
        h = qa * xi1
        h = 100.0 if h > 100.0 else (-100.0 if h < -100.0 else h)
        E = exp(-qa * sq1)
        R = exp(h)
        Ri = 1.0 / R
        R2 = R * R
        Ri2 = Ri * Ri
        p10 = E * Ka0 * Ri2 * Ri
        p11 = E * Ka1 * Ri2
        p12 = E * Ka2 * Ri
        p13 = E
        p14 = E * Ka2 * R
        p15 = E * Ka1 * R2
        p16 = E * Ka0 * R2 * R
        d1_hat = s1 * (
            w10 * p10 + w11 * p11 + w12 * p12 + w13 * p13 + w14 * p14 + w15 * p15 + w16 * p16
        )
        sq2 = sq1 + xi2 * xi2
        h = qb * (xi1 + xi2)
        h = 100.0 if h > 100.0 else (-100.0 if h < -100.0 else h)
        E = exp(-qb * sq2)
        R = exp(h)
        Ri = 1.0 / R
        R2 = R * R
        Ri2 = Ri * Ri
        p20 = E * Kb0 * Ri2 * Ri
        p21 = E * Kb1 * Ri2
        p22 = E * Kb2 * Ri
        p23 = E
        p24 = E * Kb2 * R
        p25 = E * Kb1 * R2
        p26 = E * Kb0 * R2 * R
        d2_hat = s2 * (
            w20 * p20 + w21 * p21 + w22 * p22 + w23 * p23 + w24 * p24 + w25 * p25 + w26 * p26
        )
        h = qc * (xi1 + xi2 + xi3)
        h = 100.0 if h > 100.0 else (-100.0 if h < -100.0 else h)
        E = exp(-qc * (sq2 + xi3 * xi3))
        R = exp(h)
        Ri = 1.0 / R
        R2 = R * R
        Ri2 = Ri * Ri
        p30 = E * Kc0 * Ri2 * Ri
        p31 = E * Kc1 * Ri2
        p32 = E * Kc2 * Ri
        p33 = E
        p34 = E * Kc2 * R
        p35 = E * Kc1 * R2
        p36 = E * Kc0 * R2 * R
        d3_hat = s3 * (
            w30 * p30 + w31 * p31 + w32 * p32 + w33 * p33 + w34 * p34 + w35 * p35 + w36 * p36
        )

        # step 1
        e1 = x1 - r.xd  # (12)
        x2d = -d1_hat - k1 * e1 + r.xd1  # (13), sign as in proposed.py
        x2c_dot = (x2d - x2c) * ia2  # (14)
        # step 2
        e2 = x2 - x2c  # (22)
        f2 = -a21 * x1 - a22 * x2  # (7), nominal
        x3d = (-d2_hat - k2 * e2 - e1 + x2c_dot - f2) / c2  # (23), g1 = 1
        x3c_dot = (x3d - x3c) * ia3  # (24)
        # step 3
        e3 = x3 - x3c  # (32)
        f3 = -a32 * x2 - a33 * x3  # (7), nominal
        num = -d3_hat - k3 * e3 - c2 * e2 + x3c_dot - f3
        # g3 > 0 for either sign of u, so sign(u) = sign(num); drop floored at dp_min
        dp = Ps - x3 * iA if num > 0.0 else Ps + x3 * iA
        if not dp > dpmin:
            dp = dpmin
        g3 = kg3 * sqrt(dp)
        u = num / g3  # (49)

        # classic tuning law W' = gamma ((e_i / E_i) Phi - delta W), explicit Euler
        q1 = e1 * rt1
        q2 = e2 * rt2
        q3 = e3 * rt3
        if not isfinite(u + q1 + q2 + q3):
            return nan  # commit nothing: one bad sample cannot poison the weights

        self._W = (
            w10 * l1 + q1 * p10, w11 * l1 + q1 * p11, w12 * l1 + q1 * p12,
            w13 * l1 + q1 * p13, w14 * l1 + q1 * p14, w15 * l1 + q1 * p15,
            w16 * l1 + q1 * p16,
            w20 * l2 + q2 * p20, w21 * l2 + q2 * p21, w22 * l2 + q2 * p22,
            w23 * l2 + q2 * p23, w24 * l2 + q2 * p24, w25 * l2 + q2 * p25,
            w26 * l2 + q2 * p26,
            w30 * l3 + q3 * p30, w31 * l3 + q3 * p31, w32 * l3 + q3 * p32,
            w33 * l3 + q3 * p33, w34 * l3 + q3 * p34, w35 * l3 + q3 * p35,
            w36 * l3 + q3 * p36,
        )  # fmt: skip
        self._s = (x2c + dt * x2c_dot, x3c + dt * x3c_dot)  # (14), (24)
        return u
