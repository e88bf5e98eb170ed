"""The velocity observer: pole placement, velocity error on a sine, noise gain on
quantised position, unknown load, bad samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_rt.controllers import ControllerConfig
from ehss_rt.estimator import DEFAULT_BANDWIDTH, StateEstimator, discretise, observer_gain
from ehss_rt.model import HydraulicParams
from ehss_rt.signals import State

DT = 0.001
P = HydraulicParams()


def _sine(t: float, load: float) -> tuple[float, float, float]:
    """x1 = 5 sin(2 pi t) mm (the paper's experiment signal) and the force x3 that
    drives it through eq. (4) against a load force `load`(t)."""
    w, a = 2 * math.pi, 0.005
    x1, x2, acc = a * math.sin(w * t), a * w * math.cos(w * t), -a * w * w * math.sin(w * t)
    return x1, x2, P.m * acc + P.K * x1 + P.B * x2 + load


@pytest.mark.parametrize("bw", [50.0, 200.0, 600.0])
def test_poles_at_bandwidth(bw: float) -> None:
    Phi, _ = discretise(P, DT)
    L = np.array(observer_gain(P, DT, bw))
    M = (np.eye(3) - np.outer(L, [1.0, 0.0, 0.0])) @ Phi
    # a triple pole is sensitive (eigenvalues split as eps^(1/3)): 1e-4 relative
    assert np.abs(np.linalg.eigvals(M)) == pytest.approx([math.exp(-bw * DT)] * 3, rel=1e-4)


def test_discretisation_is_exact_for_free_motion() -> None:
    # no force, no disturbance: Phi must propagate x1' = x2, x2' = -(K x1 + B x2)/m
    from scipy.linalg import expm

    A = np.array([[0, 1, 0], [-P.K / P.m, -P.B / P.m, 1], [0, 0, 0]])
    Phi, Gamma = discretise(P, DT)
    assert Phi == pytest.approx(expm(A * DT), rel=1e-12, abs=1e-15)
    # Gamma = int_0^dt expm(A s) ds B, B = [0, 1/m, 0]: dt/m in x2 to first order
    assert Gamma[1] == pytest.approx(DT / P.m, rel=1e-2)


def test_velocity_error_on_sine_with_constant_load() -> None:
    """Constant unknown load 300 N (a = -0.6 m/s^2 for the extended state): after the
    transient the velocity error is at rounding level against a 31 mm/s amplitude."""
    est, out = StateEstimator(P, DT), State()
    est.reset(0.0, _sine(0.0, 300.0)[2])
    worst = 0.0
    for k in range(3000):
        x1, x2, x3 = _sine(k * DT, 300.0)
        est.update(x1, x3, out)
        assert out.x1 == x1 and out.x3 == x3
        if k * DT > 0.5:
            worst = max(worst, abs(out.x2 - x2))
    assert worst < 1e-6  # measured 1.0e-7 m/s
    assert est.a_hat == pytest.approx(-300.0 / P.m, rel=1e-3)


def test_velocity_error_on_sine_with_varying_load() -> None:
    """A load the observer does not know, 500 N at 3 Hz (1 m/s^2 on the 500 kg): the
    extended state tracks it with a lag; the velocity error of a triple-pole ESO to an
    acceleration disturbance a sin(w t) is about 3 a w / bandwidth^2 (1.4 mm/s here)."""
    est, out = StateEstimator(P, DT), State()
    est.reset(0.0, _sine(0.0, 0.0)[2])
    worst = 0.0
    for k in range(3000):
        t = k * DT
        x1, x2, x3 = _sine(t, 500.0 * math.sin(6 * math.pi * t))
        est.update(x1, x3, out)
        if t > 0.5:
            worst = max(worst, abs(out.x2 - x2))
    predicted = 3 * 1.0 * 6 * math.pi / DEFAULT_BANDWIDTH**2
    assert 0.7 * predicted < worst < 1.2 * predicted  # measured 1.27e-3 m/s


def test_noise_gain_on_quantised_position() -> None:
    """1 um position quantisation (uniform error, std q/sqrt(12) = 0.29 um): velocity
    noise std, measured against the unquantised estimate, for the default bandwidth."""
    q = 1e-6
    clean, noisy, o1, o2 = StateEstimator(P, DT), StateEstimator(P, DT), State(), State()
    x3_0 = _sine(0.0, 0.0)[2]
    clean.reset(0.0, x3_0)
    noisy.reset(0.0, x3_0)
    diff = []
    for k in range(5000):
        x1, _, x3 = _sine(k * DT, 0.0)
        clean.update(x1, x3, o1)
        noisy.update(round(x1 / q) * q, x3, o2)
        if k > 500:
            diff.append(o2.x2 - o1.x2)
    std = float(np.std(diff))
    gain = std / (q / math.sqrt(12))  # (m/s) per m of position noise
    assert DEFAULT_BANDWIDTH == 200.0
    assert std < 6e-5  # measured 3.3e-5 m/s
    assert 20.0 < gain < 200.0  # measured ~114 1/s: about 0.6 x bandwidth


def test_noise_grows_with_bandwidth() -> None:
    q = 1e-6
    stds = []
    for bw in (100.0, 400.0):
        clean, noisy = StateEstimator(P, DT, bw), StateEstimator(P, DT, bw)
        o1, o2 = State(), State()
        clean.reset(0.0, 0.0)
        noisy.reset(0.0, 0.0)
        d = []
        for k in range(3000):
            x1, _, x3 = _sine(k * DT, 0.0)
            clean.update(x1, x3, o1)
            noisy.update(round(x1 / q) * q, x3, o2)
            d.append(o2.x2 - o1.x2)
        stds.append(float(np.std(d[300:])))
    assert stds[1] > 3 * stds[0]


def test_reset_starts_at_rest_without_transient() -> None:
    est, out = StateEstimator(P, DT), State()
    x3 = 1234.0  # a static force balanced by the unknown load
    est.reset(0.002, x3)
    for _ in range(200):
        est.update(0.002, x3, out)
        assert abs(out.x2) < 1e-12


def test_bad_sample_does_not_poison_the_state() -> None:
    est, out = StateEstimator(P, DT), State()
    est.reset(0.0, 0.0)
    for k in range(100):
        x1, _, x3 = _sine(k * DT, 0.0)
        est.update(x1, x3, out)
    saved = (est.x1_hat, est.x2_hat, est.a_hat)
    est.update(math.nan, 0.0, out)
    assert math.isnan(out.x2)  # the controller sees it and returns 0.0 + nonfinite
    est.update(0.0, math.inf, out)
    assert (est.x1_hat, est.x2_hat, est.a_hat) == saved
    x1, x2, x3 = _sine(100 * DT, 0.0)
    est.update(x1, x3, out)
    assert abs(out.x2 - x2) < 1e-3


def test_bandwidth_bounds() -> None:
    with pytest.raises(ValueError):
        StateEstimator(P, DT, 0.0)
    with pytest.raises(ValueError):
        StateEstimator(P, DT, 2500.0)  # bandwidth dt >= 2
    assert ControllerConfig().observer_bandwidth == DEFAULT_BANDWIDTH
