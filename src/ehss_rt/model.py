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

    def natural_frequency(self) -> float:
        """Small-signal hydraulic natural frequency sqrt(4 beta_e A^2 / (Vt m)) [rad/s]."""
        return math.sqrt(4.0 * self.beta_e * self.A**2 / (self.Vt * self.m))
