"""PID eq. (47): hand-checked steps, derivative filter, anti-windup, reset, NaN."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from ehss_rt.controllers.pid import PID, PIDGains
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import RefSample, State

DT = 0.001


def make(**kw: float) -> PID:
    return PID(PIDGains(**kw), HydraulicParams(), DT)


def test_paper_gains_are_the_defaults() -> None:
    g = PIDGains()
    assert (g.kp, g.ki, g.kd) == (2000.0, 500.0, 0.5)


def test_two_steps_by_hand() -> None:
    c = make()
    tf = 1.0 / (2.0 * math.pi * 50.0)
    # step 1: e = 1 mm, fresh controller: D = 0, I = e dt
    u1 = c.step(State(x1=0.0), RefSample(xd=0.001))
    assert u1 == pytest.approx(2000 * 0.001 + 500 * 1e-6, rel=1e-12)
    # step 2: e = 2 mm: D = (e - e_prev)/(Tf + dt) (backward Euler of s/(Tf s + 1))
    u2 = c.step(State(x1=0.0), RefSample(xd=0.002))
    d = 0.001 / (tf + DT)
    assert u2 == pytest.approx(2000 * 0.002 + 500 * 3e-6 + 0.5 * d, rel=1e-12)


def test_sign_convention_positive_error_gives_positive_u() -> None:
    c = make()
    assert c.step(State(x1=0.0), RefSample(xd=1e-4)) > 0.0
    c = make()
    assert c.step(State(x1=1e-4), RefSample(xd=0.0)) < 0.0


def test_derivative_filter_is_first_order_with_cutoff() -> None:
    # a unit ramp in e: D -> 1 with time constant Tf (63 % after Tf)
    fc = 20.0
    c = make(kp=0.0, ki=0.0, kd=1.0, d_cutoff_hz=fc)
    tf = 1.0 / (2 * math.pi * fc)
    n = round(tf / DT)
    u = 0.0
    for k in range(n + 1):
        u = c.step(State(x1=0.0), RefSample(xd=k * DT))
    # backward Euler of a first-order lag, after n steps: 1 - (Tf/(Tf+dt))^n
    assert u == pytest.approx(1.0 - (tf / (tf + DT)) ** n, rel=1e-9)
    assert 0.6 < u < 0.67


def test_anti_windup_stops_integration_while_saturated() -> None:
    c = make(kp=2000.0, ki=500.0, kd=0.0)
    for _ in range(5000):  # 5 s at e = 10 mm: u_unsat = 20 V > 10 V
        assert c.step(State(x1=0.0), RefSample(xd=0.01)) == 10.0
    assert c.I == 0.0  # never integrated while pushing further into saturation
    # error reverses: the output leaves saturation at once (no windup to unwind)
    u = c.step(State(x1=0.0), RefSample(xd=-0.001))
    assert u == pytest.approx(-2.0 - 500 * 1e-6, rel=1e-9)


def test_integrates_when_error_pulls_out_of_saturation() -> None:
    c = make(kp=2000.0, ki=500.0, kd=0.0)
    c.I = 0.05  # ki I = 25 V: saturated positive
    u = c.step(State(x1=0.0), RefSample(xd=-1e-3))  # e < 0 drives u back: integrate
    integral = c.I
    assert integral == pytest.approx(0.05 - 1e-6)
    assert u == 10.0


def test_nan_input_gives_zero_and_flag_and_leaves_state() -> None:
    c = make()
    c.step(State(x1=0.0), RefSample(xd=0.001))
    saved = (c.I, c.D, c.e_prev)
    assert c.step(State(x1=math.nan), RefSample(xd=0.001)) == 0.0
    assert c.nonfinite
    assert (c.I, c.D, c.e_prev) == saved
    c.reset(State(x1=0.0), RefSample(xd=0.001), 1.0)
    assert not c.nonfinite
    assert math.isfinite(c.step(State(x1=0.0), RefSample(xd=0.001)))


def test_inf_input_gives_zero() -> None:
    c = make()
    assert c.step(State(x1=math.inf), RefSample()) == 0.0
    assert c.nonfinite


@pytest.mark.parametrize("u0", [-10.0, -3.2, 0.0, 4.7])
def test_reset_is_bumpless(u0: float) -> None:
    c = make()
    for k in range(50):
        c.step(State(x1=0.0), RefSample(xd=0.002 * math.sin(k * 0.01)))
    s, r = State(x1=0.0012), RefSample(xd=0.0015)
    c.reset(s, r, u0)
    assert c.step(s, r) == pytest.approx(u0, abs=1e-9)


def test_saturation() -> None:
    c = make()
    assert c.step(State(x1=0.0), RefSample(xd=1.0)) == 10.0
    c = PID(PIDGains(), HydraulicParams(), DT, u_max=2.5)
    assert c.step(State(x1=1.0), RefSample(xd=0.0)) == -2.5


def test_set_gains_bounded_and_bumpless() -> None:
    c = make()
    s, r = State(x1=0.0), RefSample(xd=0.001)
    for _ in range(20):
        u_before = c.step(s, r)
    c.set_gains({"kp": 1000.0})
    assert c.gains.kp == 1000.0 and c.gains.ki == 500.0
    # same state: the output continues from where it was (plus one step of integration)
    assert c.step(s, r) == pytest.approx(u_before + 500 * 0.001 * DT, abs=1e-9)
    with pytest.raises(ValidationError):
        c.set_gains({"kp": -1.0})
    with pytest.raises(ValidationError):
        c.set_gains({"kp": 1e9})
    with pytest.raises(ValidationError):
        c.set_gains({"bogus": 1.0})
    assert c.gains.kp == 1000.0
