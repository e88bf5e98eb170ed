"""The paper's controller: RBF-NN adaptive backstepping with dynamic surface control,
eq. (11)-(40), with the typos fixed consistently with the Lyapunov function (41).

Plant in the form (6) with nominal model functions (7) and unknown lumped terms d_i:

    x1' = x2 + d1,   x2' = g2 x3 + f2_nom + d2,   x3' = g3 u + f3_nom + d3.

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

Explicit Euler at dt for filters, compensation signals, prediction models and weights.
sign(u) in g3: g3 > 0 for either sign, so sign(u) = sign(numerator) exactly.
A non-finite input or result commits nothing (the base class returns 0.0 and flags it);
reset() zeroes the weights (deterministic restart; a fresh and a reset controller
behave identically).
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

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


class NetworkGains(BaseModel):
    """The gains both RBF backstepping laws have: backbone k_i, alpha_i (13)(14)(23)(24),
    networks gamma_i, delta_i, x1_scale (20)(30)(40), or (49) for the NN baseline.
    Defaults: the paper's Section 4 values (k_i 40, alpha_i 0.002, gamma_i 20,
    delta_i 0.001)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    k1: float = Field(40.0, gt=0.0, le=1e4, description="step-1 gain [1/s]")
    k2: float = Field(40.0, gt=0.0, le=1e4, description="step-2 gain [1/s]")
    k3: float = Field(40.0, gt=0.0, le=1e4, description="step-3 gain [1/s]")
    alpha2: float = Field(0.002, gt=5e-4, le=1.0, description="filter (14) time constant [s]")
    alpha3: float = Field(0.002, gt=5e-4, le=1.0, description="filter (24) time constant [s]")
    gamma1: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 1 (20)")
    gamma2: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 2 (30)")
    gamma3: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 3 (40)")
    delta1: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 1 (20)")
    delta2: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 2 (30)")
    delta3: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 3 (40)")
    x1_scale: float = Field(
        0.01, gt=0.0, le=10.0, description="position normalisation of RBF input / e1 [m]"
    )


class ProposedGains(NetworkGains):
    """NetworkGains plus the compensation's: beta_i 2, gamma_zi 0.5 (the paper's
    Section 4 values) and the saturation term of (36)."""

    beta1: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (19) [1/s]")
    beta2: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (29) [1/s]")
    beta3: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (39) [1/s]")
    gamma_z1: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (20)")
    gamma_z2: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (30)")
    gamma_z3: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (40)")
    saturation_compensation: bool = Field(
        True, description="add g3 (u_sat - u) to (36) so saturation does not wind up W"
    )


class RBFBackstepping(Controller):

    """The law above, shared by `Proposed` and `nn.NNBackstepping` (not registered itself).

    `compensated` (class attribute, fixed per subclass): True runs z_i (16)(26)(36), the
    prediction models (19)(29)(39) and the adaptive laws on v_i + gamma_zi zb_i
    (20)(30)(40); False leaves z_i = x_i_hat = 0, unstepped, and adapts on e_i (49).
    State: x2c, x3c, z1..z3, x1_hat..x3_hat, W1_hat..W3_hat (7 each).

    The hot path keeps constants (_c), states (_s) and the 21 weights (_W) in three
    tuples unpacked once per step (one bytecode each instead of ~70 attribute loads);
    the named attributes are properties over them. The constants only the compensation
    reads are a fourth tuple (_cz), unpacked in its branch alone. The switch is one
    local bool, tested twice.
    """

    gains: NetworkGains

    compensated: ClassVar[bool] = True

    def __init__(
        self, gains: NetworkGains, nominal: HydraulicParams, dt: float, u_max: float = 10.0
    ) -> None:
        super().__init__(dt, u_max)
        self.nominal = nominal
        self.nom = NominalCoeffs(nominal)
        n = self.nom
        # physical scales (see module docstring)
        self.v_max = velocity_max(nominal, u_max)  # E2 and the x2 input scale [m/s]
        self.F_max = force_max(nominal)  # E3 and the x3 input scale [N]
        self.s1 = self.v_max  # d1 scale [m/s]
        self.s2 = self.F_max * n.c2  # d2 scale [m/s^2]
        self.s3 = n.kg3 * math.sqrt(n.Ps) * u_max  # d3 scale [N/s]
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
        # Euler step of W' = gamma ((q/E) Phi - delta W):  W <- W leak + (rate q) Phi,
        # leak = 1 - dt gamma delta, rate = dt gamma / E (E_i folded in)
        self._cz = self._compensation_gains(g)  # read by the compensated branch only
        self._c = (
            self.compensated,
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
        """Bounded by the class's Gains; filters, compensation signals, prediction models
        and weights are kept, so the change enters through the filters without a reset."""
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

    def _clear(self) -> None:
        self._s = (0.0,) * 8  # x2c, x3c, z1, z2, z3, x1_hat, x2_hat, x3_hat
        self._W = (0.0,) * (3 * rbf.N_NODES)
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
        f2 = -n.a21 * x1 - n.a22 * x2
        x3d = (-g.k2 * e2 - e1 - f2) / n.c2  # (23) with W2_hat = 0, x2c' = 0
        if self.compensated:
            self._s = (x2d, x3d, 0.0, 0.0, 0.0, x1, x2, x3)
        else:
            self._s = (x2d, x3d, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._started = True

    def _step(self, s: State, r: RefSample) -> float:
        if not self._started:
            self._reset(s, r, 0.0)
        (comp, k1, k2, k3, ia2, ia3, iX1, iV, iF, s1, s2, s3,
         rt1, rt2, rt3, l1, l2, l3, a21, a22, c2, a32, a33, Ps, iA, dpmin, kg3, dt,
         qa, Ka0, Ka1, Ka2, qb, Kb0, Kb1, Kb2, qc, Kc0, Kc1, Kc2) = self._c  # fmt: skip
        x2c, x3c, z1, z2, z3, xh1, xh2, xh3 = self._s
        (w10, w11, w12, w13, w14, w15, w16,
         w20, w21, w22, w23, w24, w25, w26,
         w30, w31, w32, w33, w34, w35, w36) = self._W  # fmt: skip
        x1 = s.x1
        x2 = s.x2
        x3 = s.x3

        # RBF networks (8)-(9), normalised inputs; phi_j = E R^(j-3) K_j (rbf.py), the
        # product E K_j computed once for the pair of nodes at +-c_j (same rounding)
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
        EK = E * Ka0
        p10 = EK * Ri2 * Ri
        p16 = EK * R2 * R
        EK = E * Ka1
        p11 = EK * Ri2
        p15 = EK * R2
        EK = E * Ka2
        p12 = EK * Ri
        p14 = EK * R
        p13 = E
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
        EK = E * Kb0
        p20 = EK * Ri2 * Ri
        p26 = EK * R2 * R
        EK = E * Kb1
        p21 = EK * Ri2
        p25 = EK * R2
        EK = E * Kb2
        p22 = EK * Ri
        p24 = EK * R
        p23 = E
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
        EK = E * Kc0
        p30 = EK * Ri2 * Ri
        p36 = EK * R2 * R
        EK = E * Kc1
        p31 = EK * Ri2
        p35 = EK * R2
        EK = E * Kc2
        p32 = EK * Ri
        p34 = EK * R
        p33 = E
        d3_hat = s3 * (
            w30 * p30 + w31 * p31 + w32 * p32 + w33 * p33 + w34 * p34 + w35 * p35 + w36 * p36
        )

        # step 1
        e1 = x1 - r.xd  # (12)
        x2d = -d1_hat - k1 * e1 + r.xd1  # (13), sign fixed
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
        u = num / g3  # (49) when not compensated

        if comp:
            # compensated errors (17)(27)(37), prediction errors (18)(28)(38) -> (20)(30)(40)
            b1, b2, b3, gz1, gz2, gz3, satc = self._cz
            zb1 = x1 - xh1
            zb2 = x2 - xh2
            zb3 = x3 - xh3
            q1 = (e1 - z1 + gz1 * zb1) * rt1
            q2 = (e2 - z2 + gz2 * zb2) * rt2
            q3 = (e3 - z3 + gz3 * zb3) * rt3
        else:  # (49): the classic tuning law on e_i (v_i = e_i, no zb_i)
            q1 = e1 * rt1
            q2 = e2 * rt2
            q3 = e3 * rt3
        if not isfinite(u + q1 + q2 + q3):
            return nan  # commit nothing: one bad sample cannot poison the weights

        # adaptive laws (20)(30)(40), explicit Euler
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
        if not comp:  # (49): only the filters (14)(24); z_i, x_i_hat stay 0, unstepped
            self._s = (x2c + dt * x2c_dot, x3c + dt * x3c_dot, z1, z2, z3, xh1, xh2, xh3)
            return u
        um = self.u_max
        u_sat = um if u > um else (-um if u < -um else u)  # the command actually applied
        self._s = (
            x2c + dt * x2c_dot,  # (14)
            x3c + dt * x3c_dot,  # (24)
            z1 + dt * (-k1 * z1 + z2 + (x2c - x2d)),  # (16)
            z2 + dt * (-k2 * z2 - z1 + c2 * z3 + c2 * (x3c - x3d)),  # (26)
            z3 + dt * (-k3 * z3 - c2 * z2 + satc * g3 * (u_sat - u)),  # (36)
            xh1 + dt * (d1_hat + x2 + b1 * zb1),  # (19)
            xh2 + dt * (d2_hat + c2 * x3 + f2 + b2 * zb2),  # (29)
            xh3 + dt * (d3_hat + g3 * u_sat + f3 + b3 * zb3),  # (39)
        )
        return u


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
