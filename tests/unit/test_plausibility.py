"""The frozen-sensor check (ehss_rt.plausibility) on samples made by the
nominal model's own equations (2)-(3): a healthy moving piston, a piston held against
a stop with the valve open (the flow only compresses the oil), and a frozen position
whose counter keeps coming."""

from __future__ import annotations

import math

from ehss_rt.model import HydraulicParams
from ehss_rt.plausibility import MotionPlausibility

P = HydraulicParams()
DT = 1e-3


def _check(**kw: float) -> MotionPlausibility:
    return MotionPlausibility(P, DT, window=30, min_motion_m=0.15e-3, ratio=0.2, **kw)


def _flow_velocity(u: float, pl: float) -> float:
    """Q_L / A of eq. (2) with no compression and no leakage (steady motion)."""
    dp = P.Ps - pl if u > 0 else P.Ps + pl
    return P.Cd * P.w * P.Ksv * u * math.sqrt(dp / P.rho) / P.A


def test_healthy_motion_never_trips_and_frozen_trips_within_the_window() -> None:
    chk = _check()
    u, pl = 3.0, 2e6
    v = _flow_velocity(u, pl) - P.Ctl * pl / P.A  # eq. (3) at constant P_L
    x = 0.0
    for _ in range(500):
        x += v * DT
        assert not chk.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)
    assert chk.closest == 0.0  # the measured path matched the flow every window
    x_frozen = x
    k = next((k for k in range(1, 100)
              if chk.update(x_frozen, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)), None)
    assert k is not None and k <= 30 and "position sensor frozen" in chk.describe()


def test_piston_against_a_stop_with_the_valve_open_does_not_trip() -> None:
    chk = _check()
    u, pl, x = 2.0, 0.0, 0.1
    for _ in range(400):
        q = _flow_velocity(u, pl) * P.A  # all the flow compresses the oil, eq. (3)
        pl += 4.0 * P.beta_e / P.Vt * (q - P.Ctl * pl) * DT
        if pl > 0.95 * P.Ps:
            break
        assert not chk.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)


def test_a_softer_oil_than_the_model_within_the_factor_does_not_trip() -> None:
    chk = _check(model_factor=3.0)
    soft = 0.6 * P.beta_e  # the uncertain scenario's -40 %
    u, pl, x = 2.0, 0.0, 0.1
    for _ in range(300):
        q = _flow_velocity(u, pl) * P.A
        pl += 4.0 * soft / P.Vt * (q - P.Ctl * pl) * DT
        assert not chk.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)
    exact = _check(model_factor=1.0)  # the same samples with no tolerance: a trip
    pl = 0.0
    tripped = False
    for _ in range(300):
        q = _flow_velocity(u, pl) * P.A
        pl += 4.0 * soft / P.Vt * (q - P.Ctl * pl) * DT
        tripped |= exact.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)
    assert tripped


def test_the_check_is_off_where_its_window_is_too_few_periods_and_health_says_why() -> None:
    from ehss_rt.config import config_from_dict
    from ehss_rt.service import Service
    from ehss_rt.supervisor import FROZEN_MIN_PERIODS

    fast = Service(config_from_dict({"loop": {"mode": "lockstep"}}))
    assert fast.sup.motion is not None
    assert fast.health()["frozen_sensor_check"] == "on (30 periods)"
    slow = Service(config_from_dict({"loop": {"mode": "lockstep", "rate_hz": 20.0},
                                     "controller": {"name": "pid", "observer_bandwidth": 20.0}}))
    assert slow.sup.motion is None
    why = slow.health()["frozen_sensor_check"]
    assert why.startswith("off") and f">= {FROZEN_MIN_PERIODS}" in why


def test_an_exactly_repeated_value_trips_once_the_valve_implies_min_motion() -> None:
    """The run check: a frozen value at 3 V (~60 mm/s here) trips after 0.15 mm of implied
    motion, a few periods, long before the 30-period window could."""
    chk = _check()
    u, pl = 3.0, 2e6
    v = _flow_velocity(u, pl) - P.Ctl * pl / P.A
    x = 0.0
    for _ in range(100):
        x += v * DT
        assert not chk.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)
    k = next(k for k in range(1, 100) if chk.update(x, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u))
    assert k == max(3, math.ceil(0.15e-3 / (v * DT) + 1e-9)), (k, v)
    assert f"in the last {k} periods" in chk.describe()


def test_a_quantised_slow_piston_repeats_its_value_without_tripping() -> None:
    """0.2 mm/s with a 1 um quantum: x repeats for 4-5 periods at a time while the flow
    implies exactly that motion; the run check sees < 1 quantum implied per run."""
    chk = _check()
    pl = 0.0  # no load: no leakage, whose factor-3 uncertainty would imply 0 motion
    u = 3.0 * 0.2e-3 / (_flow_velocity(3.0, pl) - P.Ctl * pl / P.A)  # about 0.2 mm/s
    v = _flow_velocity(u, pl) - P.Ctl * pl / P.A
    y = 0.0
    for _ in range(3000):
        y += v * DT
        assert not chk.update(round(y / 1e-6) * 1e-6, (P.Ps + pl) / 2, (P.Ps - pl) / 2, u)
    assert 0.0 < chk.closest < 0.01e-3


def _implied_corners(chk: MotionPlausibility, F: float, L: float, D: float) -> float:
    """min |F - l L - c D| as the four corners of the box give it (the loop the closed
    form replaced)."""
    s = [F - lc * L - cc * D for lc in chk._l for cc in chk._c]
    lo, hi = min(s), max(s)
    if lo <= 0.0 <= hi:
        return 0.0
    return lo if lo > 0.0 else -hi


def test_implied_closed_form_equals_the_corners() -> None:
    """The closed form picks the same corners, so the same floats, for every sign of F, L
    and D (zeros included) and for a model factor of 1 (a point, not a box)."""
    import random

    rng = random.Random(7)
    for factor in (1.0, 1.5, 3.0):
        chk = _check(model_factor=factor)
        kl, kc = chk._l[1], chk._c[1]
        for _ in range(20000):
            L = rng.choice([0.0, -0.0, rng.uniform(-3e7, 3e7)])
            D = rng.choice([0.0, rng.uniform(-2e7, 2e7)])
            # F near the leakage and compression terms, so the box often straddles 0
            F = rng.choice([0.0, rng.uniform(-1, 1) * (abs(kl * L) + abs(kc * D) + 1e-6)])
            assert chk.implied(F, L, D) == _implied_corners(chk, F, L, D), (F, L, D)
