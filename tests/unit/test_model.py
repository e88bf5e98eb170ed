"""Nominal model functions of eq. (7), hand-checked with the paper's numbers."""

from __future__ import annotations

import math

import pytest

from ehss_rt.model import (
    HydraulicParams,
    NominalCoeffs,
    f2_nominal,
    f3_nominal,
    force_max,
    g2_nominal,
    g3_nominal,
    velocity_max,
)

P = HydraulicParams()


def test_defaults_are_the_papers() -> None:
    assert (P.m, P.Vt, P.rho, P.A, P.K, P.B) == (500.0, 9e-5, 900.0, 3e-4, 1500.0, 1200.0)
    assert (P.Ksv, P.Cd, P.beta_e, P.Ps, P.w, P.Ctl) == (6e-7, 0.62, 7e8, 21e6, 0.05, 4e-13)
    assert P.natural_frequency() == pytest.approx(74.83, abs=0.01)


def test_f2_g2() -> None:
    # f2 = -(K x1 + B x2)/m = -(1500*0.01 + 1200*0.02)/500 = -0.078
    assert f2_nominal(P, 0.01, 0.02) == pytest.approx(-0.078, rel=1e-12)
    assert g2_nominal(P) == pytest.approx(0.002)


def test_f3() -> None:
    # 4 beta_e A^2/Vt = 4*7e8*9e-8/9e-5 = 2.8e6 N s/m; 4 beta_e Ctl/Vt = 1.12e-3/9e-5 1/s
    assert f3_nominal(P, 0.01, 0.0) == pytest.approx(-2.8e4, rel=1e-12)
    assert f3_nominal(P, 0.0, 1000.0) == pytest.approx(-1000.0 * 1.12e-3 / 9e-5, rel=1e-12)


def test_g3_uses_pressure_not_force() -> None:
    # at x3 = 0: 4 beta_e Cd w Ksv A / Vt * sqrt(Ps/rho)
    k = 4 * 7e8 * 0.62 * 0.05 * 6e-7 * 3e-4 / 9e-5
    assert g3_nominal(P, 0.0, 1.0) == pytest.approx(k * math.sqrt(21e6 / 900), rel=1e-12)
    # x3 = 3000 N is P_L = 10 MPa: drop 11 MPa for u > 0, 31 MPa for u < 0
    assert g3_nominal(P, 3000.0, 1.0) == pytest.approx(k * math.sqrt(11e6 / 900), rel=1e-12)
    assert g3_nominal(P, 3000.0, -1.0) == pytest.approx(k * math.sqrt(31e6 / 900), rel=1e-12)


def test_g3_argument_is_floored() -> None:
    # P_L beyond supply (x3 = 7000 N is 23.3 MPa): the root never sees a negative number
    assert g3_nominal(P, 7000.0, 1.0) == 0.0
    assert g3_nominal(P, 7000.0, 1.0, dp_min=1e5) > 0.0
    assert g3_nominal(P, math.nan, 1.0) == 0.0


def test_scales() -> None:
    # Cd w Ksv u_max sqrt(Ps/rho) / A = 0.0947 m/s, Ps A = 6300 N
    assert velocity_max(P) == pytest.approx(0.0947, abs=1e-4)
    assert force_max(P) == pytest.approx(6300.0)


def test_coeffs_match_functions() -> None:
    n = NominalCoeffs(P)
    x1, x2, x3 = 0.003, -0.02, 1500.0
    assert -n.a21 * x1 - n.a22 * x2 == pytest.approx(f2_nominal(P, x1, x2), rel=1e-12)
    assert -n.a32 * x2 - n.a33 * x3 == pytest.approx(f3_nominal(P, x2, x3), rel=1e-12)
    g3 = n.kg3 * math.sqrt(n.Ps - x3 * n.inv_A)
    assert g3 == pytest.approx(g3_nominal(P, x3, 1.0), rel=1e-12)
    assert n.dp_min == pytest.approx(0.01 * P.Ps)
