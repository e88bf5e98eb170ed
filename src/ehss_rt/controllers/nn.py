"""NN adaptive backstepping, the paper's baseline eq. (49), read consistently.

The paper prints only u = -k3 z3 - z2 + W3^T Phi3(X3). We read it as the DSC design of
dsc.py plus RBF networks (8)-(9) that estimate the lumped uncertainties d1, d2, d3 with
the classic Lyapunov tuning law, without the proposed design's compensation signals z_i
(16)(26)(36) and prediction models (19)(29)(39):

    e1 = x1 - x1d;  x2d = -d1_hat - k1 e1 + x1d';  alpha2 x2c' + x2c = x2d
    e2 = x2 - x2c;  x3d = (-d2_hat - k2 e2 - e1 + x2c' - f2_nom) / g2;  alpha3 x3c' + x3c = x3d
    e3 = x3 - x3c;  u = (-d3_hat - k3 e3 - g2 e2 + x3c' - f3_nom) / g3
    d_i_hat = s_i W_i_hat^T Phi_i(X_i),   W_i_hat' = gamma_i ((e_i / E_i) Phi_i - delta_i W_i_hat)

This is the proposed law with those parts switched off, so one implementation serves
both: NNBackstepping is `proposed.RBFBackstepping` with `compensated = False` (z_i = 0,
v_i = e_i, gamma_zi = 0, prediction models not stepped, no saturation term of (36)).
Inputs, centres, widths, output scales s_i and error scales E_i, the Euler steps, reset()
(zeroes W) and set_gains are therefore exactly those of proposed.py (see there and
docs/paper-notes.md). Gains default to the proposed controller's k_i, alpha_i, gamma_i,
delta_i.
"""

from __future__ import annotations

from typing import ClassVar

from pydantic import BaseModel

from ehss_rt.controllers.gains import NNGains
from ehss_rt.controllers.proposed import RBFBackstepping


class NNBackstepping(RBFBackstepping):
    """eq. (49): `RBFBackstepping` without compensation signals and prediction models.
    State: x2c, x3c, W1_hat..W3_hat (7 each); set_gains keeps filters and weights."""

    name: ClassVar[str] = "nn"
    Gains: ClassVar[type[BaseModel]] = NNGains
    compensated: ClassVar[bool] = False
