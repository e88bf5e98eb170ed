"""Each controller in closed loop with a compact RK4 of the paper's plant eq. (5).

The plant here is written inside the test (4 RK4 substeps per 1 ms period, valve
sign(u), pressure drop floored at 0), so this file checks the controllers against the
paper's equations and nothing else; the project's full plant (spool lag, friction,
sensors) lives in sim_backend and is exercised by the study's own tests.
Bounds are measured values with margin (numbers in the comments), never timings.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import pytest

from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.dsc import DSC, DSCGains
from ehss_rt.controllers.nn import NNBackstepping, NNGains
from ehss_rt.controllers.pid import PID, PIDGains
from ehss_rt.controllers.proposed import Proposed, ProposedGains
from ehss_rt.estimator import StateEstimator
from ehss_rt.model import HydraulicParams, velocity_max
from ehss_rt.signals import RefSample, State

DT = 0.001
NOMINAL = HydraulicParams()
# the default "uncertain" flavour: 20-200 % parameter error, friction, varying load
UNCERTAIN = HydraulicParams(beta_e=0.7 * 7e8, B=2400.0, Ctl=1.2e-12, K=2250.0, Cd=0.558)


def load_uncertain(t: float, x2: float) -> float:
    return 300.0 * math.sin(2.0 * t) + 150.0 * math.tanh(x2 / 0.002) + 200.0


def rk4_period(
    p: HydraulicParams, x: tuple[float, float, float], u: float, fl: float, n: int = 4
) -> tuple[float, float, float]:
    """eq. (5) over one period DT with u and F_L held, n RK4 substeps."""
    a = 4.0 * p.beta_e * p.A**2 / p.Vt
    b = 4.0 * p.beta_e * p.Ctl / p.Vt
    c = 4.0 * p.beta_e * p.Cd * p.w * p.Ksv * u * p.A / p.Vt / math.sqrt(p.rho)
    sg = 1.0 if u > 0 else (-1.0 if u < 0 else 0.0)
    m, K, B, Ps, iA = p.m, p.K, p.B, p.Ps, 1.0 / p.A

    def f(x1: float, x2: float, x3: float) -> tuple[float, float, float]:
        dp = Ps - sg * x3 * iA
        return x2, (x3 - K * x1 - B * x2 - fl) / m, -a * x2 - b * x3 + c * math.sqrt(max(dp, 0.0))

    h = DT / n
    x1, x2, x3 = x
    for _ in range(n):
        k1 = f(x1, x2, x3)
        k2 = f(x1 + h / 2 * k1[0], x2 + h / 2 * k1[1], x3 + h / 2 * k1[2])
        k3 = f(x1 + h / 2 * k2[0], x2 + h / 2 * k2[1], x3 + h / 2 * k2[2])
        k4 = f(x1 + h * k3[0], x2 + h * k3[1], x3 + h * k3[2])
        x1 += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        x2 += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        x3 += h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
    return x1, x2, x3


def multisine(t: float, r: RefSample) -> None:
    """The paper's simulation signal 5 sin(5t) + 2 sin(12.5t) mm."""
    r.xd = 0.005 * math.sin(5 * t) + 0.002 * math.sin(12.5 * t)
    r.xd1 = 0.025 * math.cos(5 * t) + 0.025 * math.cos(12.5 * t)
    r.xd2 = -0.125 * math.sin(5 * t) - 0.3125 * math.sin(12.5 * t)


def run(
    ctrl: Controller,
    duration: float,
    plant: HydraulicParams = NOMINAL,
    load: Callable[[float, float], float] | None = None,
    ref: Callable[[float, RefSample], None] = multisine,
    observer: bool = False,
    quantum: float = 0.0,
) -> list[float]:
    """Closed loop; returns e(t) = x1d - x1 per period [m]."""
    x = (0.0, 0.0, 0.0)
    s, r = State(), RefSample()
    est = StateEstimator(NOMINAL, DT) if observer else None
    if est is not None:
        est.reset(0.0, 0.0)
    errs = []
    for k in range(round(duration / DT)):
        t = k * DT
        ref(t, r)
        y = round(x[0] / quantum) * quantum if quantum else x[0]
        if est is not None:
            est.update(y, x[2], s)
        else:
            s.x1, s.x2, s.x3 = y, x[1], x[2]
        u = ctrl.step(s, r)
        assert not ctrl.nonfinite
        errs.append(r.xd - x[0])
        x = rk4_period(plant, x, u, load(t, x[1]) if load else 0.0)
    return errs


def peak(errs: list[float], t0: float, t1: float) -> float:
    return max(abs(e) for e in errs[round(t0 / DT) : round(t1 / DT)])


# --- the paper's PID gains on the paper's plant ------------------------------------------


def test_paper_pid_gain_exceeds_the_linear_stability_limit() -> None:
    """Velocity-loop gain Kv = kp Kq / A against the valve-cylinder limit 2 zeta w_h,
    zeta from B and from the leakage Ctl (Merritt): 18.9 1/s against 14.8 1/s."""
    p = NOMINAL
    kv = 2000.0 * velocity_max(p) / 10.0
    zeta = p.B / (4 * p.A) * math.sqrt(p.Vt / (p.beta_e * p.m)) + p.Ctl / p.A * math.sqrt(
        p.beta_e * p.m / p.Vt
    )
    assert kv == pytest.approx(18.94, abs=0.01)
    assert zeta == pytest.approx(0.099, abs=0.001)
    assert kv > 2 * zeta * p.natural_frequency()


def _regulate(kp: float) -> list[float]:
    c = PID(PIDGains(kp=kp), NOMINAL, DT)
    return run(c, 6.0, ref=lambda t, r: setattr(r, "xd", 1e-5))


def test_paper_pid_small_signal_unstable_limit_cycle() -> None:
    """kp = 2000 V/m: a 10 um step grows into a ~1 mm limit cycle (the nonlinear
    flow-pressure damping of the opened valve bounds it); kp = 1500 decays."""
    e = _regulate(2000.0)
    assert peak(e, 5.0, 6.0) > 3e-4  # measured ~1.0e-3 m: grew 100x from 10 um
    assert peak(e, 5.0, 6.0) < 3e-3
    e = _regulate(1500.0)  # just inside the limit kp = 1567: slow decay
    assert peak(e, 5.0, 6.0) < 0.5 * peak(e, 1.0, 2.0)
    assert peak(e, 5.0, 6.0) < 2e-6  # measured 5e-7 m


def test_paper_pid_tracks_multisine_with_velocity_lag() -> None:
    """On the moving reference the open valve adds damping and the loop stays bounded;
    the error is the velocity lag v/Kv = 50 mm/s / 18.9 1/s = 2.6 mm."""
    e = run(PID(PIDGains(), NOMINAL, DT), 6.0)
    assert 1.5e-3 < peak(e, 3.0, 6.0) < 4e-3  # measured 2.56 mm


# --- the backstepping family --------------------------------------------------------------


BACKSTEPPING = {
    "dsc": lambda: DSC(DSCGains(), NOMINAL, DT),
    "nn": lambda: NNBackstepping(NNGains(), NOMINAL, DT),
    "proposed": lambda: Proposed(ProposedGains(), NOMINAL, DT),
}


@pytest.mark.parametrize("name", list(BACKSTEPPING))
def test_tracking_error_converges_nominal(name: str) -> None:
    """Paper's plant = nominal model, full state: the start-up error (x1d' = 50 mm/s at
    t = 0, u saturates) dies out; measured late peaks: dsc 0.039, nn 0.051, proposed 0.041
    mm (4-6 s), start-up 0.58-0.78 mm."""
    e = run(BACKSTEPPING[name](), 6.0)
    assert peak(e, 4.0, 6.0) < 0.08e-3
    assert peak(e, 4.0, 6.0) < 0.2 * peak(e, 0.0, 0.5)


def test_proposed_with_observer_and_quantised_position() -> None:
    """As the rig runs it: x2 from the estimator, position quantised to 1 um.
    Measured late peak 0.041 mm."""
    e = run(BACKSTEPPING["proposed"](), 6.0, observer=True, quantum=1e-6)
    assert peak(e, 4.0, 6.0) < 0.08e-3


@pytest.mark.slow
@pytest.mark.parametrize("layout", ["diagonal", "lattice"])
def test_nn_parts_learn_the_uncertainty(layout: str) -> None:
    """Model mismatch (beta_e -30 %, B x2, Ctl x3, K x1.5, Cd -10 %), Coulomb-like friction
    and a varying load, with the observer in the loop. The networks must learn what the
    nominal model misses: measured late peaks (6-10 s) dsc 1.76, nn 0.35, proposed
    0.29 mm on the diagonal networks, nn 0.24, proposed 0.19 mm on the lattice."""
    makers = {
        "dsc": BACKSTEPPING["dsc"],
        "nn": lambda: NNBackstepping(NNGains(), NOMINAL, DT, network_layout=layout),
        "proposed": lambda: Proposed(ProposedGains(), NOMINAL, DT, network_layout=layout),
    }
    peaks = {}
    for name, make in makers.items():
        e = run(make(), 10.0, plant=UNCERTAIN, load=load_uncertain, observer=True)
        peaks[name] = peak(e, 6.0, 10.0)
    assert peaks["dsc"] < 2.5e-3
    assert peaks["nn"] < 0.5 * peaks["dsc"]
    assert peaks["proposed"] < 0.5 * peaks["dsc"]
    assert peaks["proposed"] < 0.5e-3
