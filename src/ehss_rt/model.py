"""The valve-controlled cylinder of the paper, eq. (1)-(7), as parameters and the model
functions a model-based controller needs. Integration lives in sim_backend, not here.

States (paper, after eq. (4)): x1 = y [m], x2 = dy/dt [m/s], x3 = P_L * A [N].
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field


class HydraulicParams(BaseModel):
    """Parameters of eq. (1)-(5), SI units, defaults from the paper's Section 4.

    The paper prints Ctl = 4e-3; with Vt = 9e-5 m^3 that would bleed the load pressure
    away in microseconds. 4e-13 m^5/(N s) is the order of a real cylinder's leakage.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    m: float = Field(500.0, gt=0, description="moving mass [kg]")
    Vt: float = Field(9e-5, gt=0, description="total actuator volume [m^3]")
    rho: float = Field(900.0, gt=0, description="oil density [kg/m^3]")
    A: float = Field(3e-4, gt=0, description="piston area [m^2]")
    K: float = Field(1500.0, ge=0, description="load spring constant [N/m]")
    B: float = Field(1200.0, ge=0, description="viscous damping [N s/m]")
    Ctl: float = Field(4e-13, ge=0, description="total leakage coefficient [m^5/(N s)]")
    Ksv: float = Field(6e-7, gt=0, description="servo-valve gain [m/V], eq. (1)")
    Cd: float = Field(0.62, gt=0, description="discharge coefficient, eq. (2)")
    beta_e: float = Field(7e8, gt=0, description="effective bulk modulus [Pa]")
    Ps: float = Field(21e6, gt=0, description="supply pressure [Pa]")
    w: float = Field(0.05, gt=0, description="valve area gradient [m]")
    # Coulomb friction in eq. (4)'s force balance, m x'' = P_L A - K x - B x' - F_f - F_L,
    # F_f = Fc tanh(x'/v_s): the paper leaves it in d2; a nominal Fc (from `identify`)
    # moves the known part into f2 (eq. (7)). 0 = the paper's model.
    Fc: float = Field(0.0, ge=0, description="Coulomb friction force [N]")
    v_s: float = Field(1e-3, gt=0, description="friction smoothing velocity [m/s]: Fc*tanh(v/v_s)")

    def natural_frequency(self) -> float:
        """Small-signal hydraulic natural frequency sqrt(4 beta_e A^2 / (Vt m)) [rad/s]."""
        return math.sqrt(4.0 * self.beta_e * self.A**2 / (self.Vt * self.m))


# --- Nominal model functions of eq. (7), used by dsc / nn / proposed -------------------
# The lumped uncertainties d1, d2, d3 and the unknown load force F_L are what the
# controllers do NOT know, so the nominal f's below leave them out (d_i = 0, F_L = 0).


def g2_nominal(p: HydraulicParams) -> float:
    """g2 = 1/m, eq. (7)."""
    return 1.0 / p.m


def f2_nominal(p: HydraulicParams, x1: float, x2: float) -> float:
    """f2 = -(K/m) x1 - (B/m) x2 - (Fc/m) tanh(x2/v_s), eq. (7) with F_L = 0 and d2 = 0
    (both unknown) and the nominal Coulomb friction of eq. (4) (0 in the paper)."""
    return (-p.K * x1 - p.B * x2 - p.Fc * math.tanh(x2 / p.v_s)) / p.m


def f3_nominal(p: HydraulicParams, x2: float, x3: float) -> float:
    """f3 = -(4 beta_e A^2/Vt) x2 - (4 beta_e Ctl/Vt) x3, eq. (7) with d3 = 0."""
    return -4.0 * p.beta_e * p.A**2 / p.Vt * x2 - 4.0 * p.beta_e * p.Ctl / p.Vt * x3


def g3_nominal(p: HydraulicParams, x3: float, sign_u: float, dp_min: float = 0.0) -> float:
    """g3 = (4 beta_e Cd w Ksv A / Vt) sqrt((Ps - sign(u) x3/A) / rho), eq. (7).

    The paper prints sqrt((Ps - sign(u) x3)/(rho A)), which mixes N with Pa; since
    x3 = P_L A the valve pressure drop is Ps - sign(u) P_L = Ps - sign(u) x3/A, as in
    eq. (2)/(3). The pressure drop is floored at `dp_min` (>= 0) so the root never sees
    a negative argument (a load pressure beyond supply, e.g. from sensor noise).
    """
    dp = p.Ps - sign_u * x3 / p.A
    if not dp > dp_min:  # also catches NaN
        dp = dp_min
    return 4.0 * p.beta_e * p.Cd * p.w * p.Ksv * p.A / p.Vt * math.sqrt(dp / p.rho)


def velocity_max(p: HydraulicParams, u_max: float = 10.0) -> float:
    """No-load piston speed at full valve opening, Cd w Ksv u_max sqrt(Ps/rho) / A [m/s]."""
    return p.Cd * p.w * p.Ksv * u_max * math.sqrt(p.Ps / p.rho) / p.A


def force_max(p: HydraulicParams) -> float:
    """Largest hydraulic force, Ps A [N] (chamber pressures within [0, Ps])."""
    return p.Ps * p.A


class NominalCoeffs:
    """The constants of eq. (7) computed once, so a controller's hot path multiplies
    plain floats instead of re-deriving them from HydraulicParams every period.

    f2 = -a21 x1 - a22 x2 - a2f tanh(x2 * inv_vs); g2 = c2; f3 = -a32 x2 - a33 x3;
    g3 = kg3 * sqrt(max(Ps - sign(u) x3 * inv_A, dp_min)), kg3 includes 1/sqrt(rho).
    """

    __slots__ = ("Ps", "a2f", "a21", "a22", "a32", "a33", "c2", "dp_min", "inv_A", "inv_vs",
                 "kg3")  # fmt: skip

    def __init__(self, p: HydraulicParams, dp_min_frac: float = 0.01) -> None:
        self.a21 = p.K / p.m
        self.a22 = p.B / p.m
        self.a2f = p.Fc / p.m  # eq. (4)'s Coulomb friction per unit mass [m/s^2]
        self.inv_vs = 1.0 / p.v_s
        self.c2 = 1.0 / p.m
        self.a32 = 4.0 * p.beta_e * p.A**2 / p.Vt
        self.a33 = 4.0 * p.beta_e * p.Ctl / p.Vt
        self.kg3 = 4.0 * p.beta_e * p.Cd * p.w * p.Ksv * p.A / p.Vt / math.sqrt(p.rho)
        self.Ps = p.Ps
        self.inv_A = 1.0 / p.A
        # Floor of the valve pressure drop when a controller divides by g3: 1 % of Ps
        # keeps 1/g3 finite (the saturation then limits u) near a stalled chamber.
        self.dp_min = dp_min_frac * p.Ps

    def f2(self, x1: float, x2: float) -> float:
        """f2 of eq. (7), as f2_nominal."""
        return -self.a21 * x1 - self.a22 * x2 - self.a2f * math.tanh(x2 * self.inv_vs)
