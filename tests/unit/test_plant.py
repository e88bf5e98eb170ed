"""The simulated plant: RK4 against solve_ivp, natural frequency, limits, sensors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ehss_sim.plant import Plant, derivatives, make_rhs
from hypothesis import given, settings
from hypothesis import strategies as st

from ehss_rt.rig import Measurement
from ehss_rt.scenario import (
    DisturbanceConfig,
    LoadStep,
    PlantConfig,
    SensorConfig,
    scenario_sections,
)

integrate = pytest.importorskip("scipy.integrate", reason="scipy (test dependency) missing")


def _uncertain_plant() -> tuple[PlantConfig, DisturbanceConfig]:
    s = scenario_sections("uncertain")
    return PlantConfig(**s["plant"]), DisturbanceConfig(**s["disturbance"])


@pytest.mark.parametrize("lag", [0.0, 3e-3])
def test_rk4_matches_solve_ivp(lag: float) -> None:
    """1 ms RK4 steps under a varying input equal a tight-tolerance adaptive solution."""
    p, d = _uncertain_plant()
    p = p.model_copy(update={"tau_v": lag})
    # smooth input held per 1 ms period, piecewise-constant: integrate each period
    # separately with solve_ivp so both see the very same zero-order-hold input
    plant = Plant(p, d, SensorConfig())
    plant.reset(0.0)
    x = [plant.y, plant.v, plant.PL, plant.xv]
    rhs = make_rhs(p, d)
    dt = 1e-3
    for k in range(400):
        u = 3.0 * math.sin(2 * math.pi * 2.0 * k * dt) + 0.5
        t0 = k * dt
        sol = integrate.solve_ivp(
            lambda t, z, u=u: rhs(t, *z, u),
            (t0, t0 + dt),
            x,
            method="DOP853",
            rtol=1e-11,
            atol=[1e-13, 1e-12, 1e-3, 1e-15],
        )
        x = list(sol.y[:, -1])
        if lag == 0.0:
            x[3] = p.Ksv * u  # static valve: xv is algebraic
        plant.step(u, dt)
    assert plant.t == pytest.approx(0.4, abs=1e-12)
    assert plant.y == pytest.approx(x[0], rel=1e-6, abs=1e-10)
    assert plant.v == pytest.approx(x[1], rel=1e-5, abs=1e-8)
    assert plant.PL == pytest.approx(x[2], rel=1e-5, abs=10.0)  # noqa: SIM300
    assert abs(plant.y) > 3e-4  # the test moved the piston


def test_derivatives_is_the_plant_rhs() -> None:
    p, d = _uncertain_plant()
    f = make_rhs(p, d)
    s = (0.01, 0.02, 1.0e6, 1e-7)
    assert derivatives(1.3, s, 2.0, p, d) == f(1.3, *s, 2.0)


def test_natural_frequency_eigenvalues_and_time_domain() -> None:
    p = PlantConfig()
    wn = math.sqrt(4 * p.beta_e * p.A**2 / (p.Vt * p.m))
    assert wn == pytest.approx(74.8, abs=0.05)
    assert p.natural_frequency() == pytest.approx(wn)
    # numerical Jacobian at rest (u = 0): oscillatory pair at ~wn
    z0 = np.array([0.0, 0.0, 0.0, 0.0])
    J = np.zeros((3, 3))
    for j in range(3):
        h = [1e-6, 1e-4, 1e2][j]
        zp, zm = z0.copy(), z0.copy()
        zp[j] += h
        zm[j] -= h
        J[:, j] = (np.array(derivatives(0, zp, 0.0, p)[:3]) - derivatives(0, zm, 0.0, p)[:3]) / (
            2 * h
        )
    c = 4 * p.beta_e / p.Vt
    J_lin = np.array(
        [[0, 1, 0], [-p.K / p.m, -p.B / p.m, p.A / p.m], [0, -c * p.A, -c * p.Ctl]]
    )  # eq. (3)-(4) linearised at rest with the valve shut
    np.testing.assert_allclose(J, J_lin, rtol=1e-6, atol=1e-9)
    w_eig = max(abs(np.linalg.eigvals(J).imag))
    assert w_eig == pytest.approx(wn, rel=5e-3)  # B and K shift it by ~0.2 %
    # time domain, undamped (B = K = Ctl = 0): release a pressure offset with the valve
    # shut; y oscillates about PL0 A / (4 beta_e A^2 / Vt) at wn
    p0 = p.model_copy(update={"B": 0.0, "K": 0.0, "Ctl": 0.0})
    plant = Plant(p0)
    plant.reset(0.0)
    plant.PL = 1e5
    y_eq = plant.PL * p.A / (4 * p.beta_e * p.A**2 / p.Vt)
    ts, ys = [0.0], [-y_eq]
    for _ in range(1000):
        plant.step(0.0, 1e-3)
        ts.append(plant.t)
        ys.append(plant.y - y_eq)
    cross = [  # upward zero crossings, linearly interpolated
        ts[i - 1] + (ts[i] - ts[i - 1]) * (-ys[i - 1]) / (ys[i] - ys[i - 1])
        for i in range(1, len(ys))
        if ys[i - 1] < 0 <= ys[i]
    ]
    period = (cross[-1] - cross[0]) / (len(cross) - 1)
    assert 2 * math.pi / period == pytest.approx(wn, rel=2e-3)


def test_end_stops_hold_the_piston() -> None:
    p = PlantConfig(y_min=-0.01, y_max=0.01)
    plant = Plant(p)
    plant.reset(0.0)
    for _ in range(3000):
        plant.step(10.0, 1e-3)
    assert 0.01 < plant.y < 0.01 + 1e-4  # stiff stop: < 0.1 mm penetration at full force
    assert abs(plant.v) < 1e-3
    for _ in range(3000):
        plant.step(-10.0, 1e-3)
    assert -0.01 - 1e-4 < plant.y < -0.01


def test_pressures_stay_in_range_and_split_symmetrically() -> None:
    p = PlantConfig(y_min=-0.005, y_max=0.005)
    plant = Plant(p, sensor=SensorConfig())
    plant.reset(0.0)
    m = Measurement()
    for k in range(4000):
        plant.step(10.0 if (k // 1000) % 2 == 0 else -10.0, 1e-3)
        assert -p.Ps <= plant.PL <= p.Ps
        plant.measure(m)
        assert 0.0 <= m.p1 <= p.Ps and 0.0 <= m.p2 <= p.Ps
        assert m.p1 - m.p2 == pytest.approx(plant.PL, abs=1e-6)
        assert m.p1 + m.p2 == pytest.approx(p.Ps)
    # a huge external load drives PL to its clip and the chamber pressure to Ps / 0
    plant = Plant(p, DisturbanceConfig(F0=-5e5))
    plant.reset(0.0)
    plant.PL = -p.Ps
    for _ in range(200):
        plant.step(-10.0, 1e-3)
        assert plant.PL >= -p.Ps  # noqa: SIM300
    plant.measure(m)
    assert m.p1 >= 0.0 and m.p2 <= p.Ps


@settings(max_examples=40, deadline=None)
@given(
    us=st.lists(
        st.one_of(st.floats(-50.0, 50.0), st.sampled_from([math.inf, -math.inf, math.nan])),
        min_size=1,
        max_size=60,
    ),
    scenario=st.sampled_from(["nominal", "uncertain"]),
)
def test_any_input_keeps_the_state_finite_and_in_range(us: list[float], scenario: str) -> None:
    """Whatever the valve is sent (out of range, inf, NaN), the state stays finite,
    |PL| <= Ps, the piston within a hair of its stops and the pressures in [0, Ps]."""
    s = scenario_sections(scenario)
    p = PlantConfig(**s["plant"]).model_copy(update={"y_min": -0.002, "y_max": 0.002})
    plant = Plant(p, DisturbanceConfig(**s["disturbance"]), SensorConfig(**s["sensor"]))
    plant.reset(0.0)
    m = Measurement()
    for u in us:
        for _ in range(20):
            plant.step(u, 1e-3)
        assert all(math.isfinite(z) for z in (plant.y, plant.v, plant.PL, plant.xv))
        assert abs(plant.PL) <= p.Ps
        assert -0.0025 < plant.y < 0.0025
        assert abs(plant.xv) <= p.Ksv * p.u_max * (1 + 1e-9)
        plant.measure(m)
        assert 0.0 <= m.p1 <= p.Ps and 0.0 <= m.p2 <= p.Ps


def test_friction_opposes_motion() -> None:
    p = PlantConfig(Fc=300.0, B=0.0, K=0.0)
    up = derivatives(0.0, (0.0, 0.01, 0.0, 0.0), 0.0, p)
    down = derivatives(0.0, (0.0, -0.01, 0.0, 0.0), 0.0, p)
    assert up[1] == pytest.approx(-300.0 / p.m, rel=1e-6)
    assert down[1] == pytest.approx(300.0 / p.m, rel=1e-6)
    assert derivatives(0.0, (0.0, 0.0, 0.0, 0.0), 0.0, p)[1] == 0.0


def test_load_force_steps_and_sinusoid() -> None:
    d = DisturbanceConfig(F0=100.0, F_amp=50.0, F_freq=1.0, steps=[LoadStep(t=0.5, dF=200.0)])
    plant = Plant(PlantConfig(), d)
    assert plant.load_force(0.25) == pytest.approx(150.0)
    assert plant.load_force(0.75) == pytest.approx(100.0 - 50.0 + 200.0)


def test_spool_lag_is_first_order() -> None:
    p = PlantConfig(tau_v=3e-3, y_min=-1, y_max=1)
    plant = Plant(p)
    plant.reset()
    for _ in range(3):
        plant.step(5.0, 1e-3)
    assert plant.xv == pytest.approx(p.Ksv * 5.0 * (1 - math.exp(-1.0)), rel=1e-3)


def test_sensor_quantisation_and_noise_are_seeded() -> None:
    sens = SensorConfig(x_quant=1e-6, p_quant=5e3, x_noise_std=2e-6, p_noise_std=2e4, seed=3)
    a, b = Plant(PlantConfig(), sensor=sens), Plant(PlantConfig(), sensor=sens)
    a.reset(1.2345678e-3)
    b.reset(1.2345678e-3)
    ma, mb = Measurement(), Measurement()
    xs = []
    for _ in range(200):
        a.measure(ma)
        b.measure(mb)
        assert (ma.x, ma.p1, ma.p2) == (mb.x, mb.p1, mb.p2)  # same seed, same samples
        assert ma.x / 1e-6 == pytest.approx(round(ma.x / 1e-6), abs=1e-6)
        assert ma.p1 / 5e3 == pytest.approx(round(ma.p1 / 5e3), abs=1e-6)
        assert math.isnan(ma.force)
        xs.append(ma.x)
    assert 1e-6 < np.std(xs) < 4e-6  # the noise is there, at its size
    assert np.mean(xs) == pytest.approx(1.2345678e-3, abs=1e-6)
    # without noise, quantisation alone rounds to the nearest step
    c = Plant(PlantConfig(), sensor=SensorConfig(x_quant=1e-6))
    c.reset(1.2344e-3)
    c.measure(ma)
    assert ma.x == pytest.approx(1.234e-3, abs=1e-12)
    assert ma.seq == 0
    c.measure(ma)
    assert ma.seq == 1


def test_reset_balances_static_load() -> None:
    plant = Plant(PlantConfig(Ctl=0.0), DisturbanceConfig(F0=600.0))  # no leakage bleed
    plant.reset(0.002)
    plant.step(0.0, 1e-3)
    assert abs(plant.v) < 1e-9


def test_bad_plant_config_names_the_key() -> None:
    from ehss_rt.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=r"plant\.beta_e"):
        config_from_dict({"plant": {"beta_e": -1.0}})
    with pytest.raises(ConfigError, match=r"sensor\.x_noise"):
        config_from_dict({"sensor": {"x_noise": 1.0}})
