"""A trajectory must start where the axis is: `start` (and `load_trajectory` while active)
refuses one whose x1d(0) is farther than supervisor.start_tolerance_m from the measured
position, unless an approach move is asked for; the approach is a smooth quintic from
rest that hands over with the trajectory's position, velocity and acceleration."""

from __future__ import annotations

import itertools

import pytest
from service_doubles import make_service, samples, wait_until

from ehss_rt.reference import build_reference
from ehss_rt.reference.approach import plan_approach
from ehss_rt.service import ServiceError
from ehss_rt.signals import RefSample
from ehss_rt.supervisor import SupervisorConfig

FAR = {"spec": {"name": "constant", "params": {"value": 0.005}}, "duration": 2.0}


@pytest.fixture
def svc():
    s = make_service(controller={"name": "dsc"})
    yield s
    s.stop()


def test_default_tolerance_is_half_a_millimetre() -> None:
    assert SupervisorConfig().start_tolerance_m == 0.5e-3


def test_far_start_refused_on_load_while_active(svc) -> None:
    svc.call("activate")
    with pytest.raises(ServiceError) as ei:
        svc.call("load_trajectory", FAR)
    e = ei.value
    assert e.code == "trajectory_start"
    assert "5.000 mm" in e.message and "0.5 mm" in e.message  # distance and tolerance
    assert "start_tolerance_m" in e.message and "approach" in e.message
    st = svc.status()
    assert st["trajectory"] is None and st["reference"]["mode"] == "hold"


def test_far_start_refused_on_start_and_nothing_moves(svc) -> None:
    svc.call("load_trajectory", FAR)  # inactive: nothing to compare with yet
    svc.call("activate")
    with pytest.raises(ServiceError) as ei:
        svc.call("start")
    assert ei.value.code == "trajectory_start" and "5.000 mm" in ei.value.message
    st = svc.status()
    assert st["state"] == "active" and st["reference"]["mode"] == "hold"
    k = svc.telemetry.head
    cols = samples(svc, k, k + 200)
    assert max(abs(r) for r in cols["ref"]) < 1e-5  # still holding near 0
    assert max(abs(x) for x in cols["x"]) < 1e-5


def test_within_tolerance_starts_as_is(svc) -> None:
    svc.call("activate")
    near = {"spec": {"name": "constant", "params": {"value": 0.0003}}, "duration": 1.0}
    svc.call("load_trajectory", near)
    assert svc.call("start")["approach_s"] == 0.0


def test_tolerance_is_configurable() -> None:
    s = make_service(controller={"name": "dsc"}, supervisor={"start_tolerance_m": 0.01})
    try:
        s.call("activate")
        s.call("load_trajectory", FAR)
        assert s.call("start")["approach_s"] == 0.0
    finally:
        s.stop()


@pytest.mark.parametrize("where", ["start", "load"])
def test_approach_move_reaches_a_far_start_smoothly(svc, where: str) -> None:
    if where == "load":  # while active: the load itself asks for the approach
        svc.call("activate")
        svc.call("load_trajectory", {**FAR, "approach": True})
    else:  # loaded while inactive, `start` asks for it
        svc.call("load_trajectory", FAR)
        svc.call("activate")
    st = svc.call("start", {"approach": True} if where == "start" else {})
    T = st["approach_s"]
    assert 0.2 <= T < 1.0 and st["duration"] == pytest.approx(2.0 + T)
    k0 = svc.telemetry.head
    n = round((T + 0.3) / svc.period)
    cols = samples(svc, k0, k0 + n)
    ref, x = cols["ref"], cols["x"]
    dt = svc.period
    steps = [abs(b - a) for a, b in itertools.pairwise(ref)]
    assert max(steps) <= 0.08 * dt * 1.01  # never faster than velocity_max
    assert ref[-1] == pytest.approx(0.005, abs=1e-9)  # on the trajectory after T
    assert abs(x[-1] - 0.005) < 1e-4  # and the axis followed
    assert max(abs(xi - ri) for xi, ri in zip(x, ref, strict=True)) < 5e-4
    assert wait_until(lambda: svc.status()["trajectory"]["active"])


def test_approach_hands_over_with_the_trajectory_velocity() -> None:
    """exp-sine starts at 0 with 31 mm/s: the approach from 2 mm ends on x1d(0) with the
    same velocity and acceleration, within velocity_max and accel_max."""
    inner = build_reference({"name": "exp-sine"})
    r0 = RefSample()
    inner.sample(0.0, r0)
    ap = plan_approach(inner, 0.002, 0.08, 10.0)
    lo, hi, vmax, amax = ap.approach_bounds()
    assert vmax <= 0.08 and amax <= 10.0
    assert lo > -0.1 and hi < 0.1  # inside the stroke
    a, b = RefSample(), RefSample()
    ap.sample(ap.T * (1.0 - 1e-9), a)
    ap.sample(ap.T, b)
    assert a.xd == pytest.approx(b.xd, abs=1e-9)
    assert a.xd1 == pytest.approx(r0.xd1, rel=1e-6)
    assert a.xd2 == pytest.approx(r0.xd2, abs=1e-5)
    ap.sample(0.0, a)
    assert (a.xd, a.xd1, a.xd2) == (pytest.approx(0.002), 0.0, 0.0)  # from rest


def test_approach_refused_when_limits_cannot_be_met() -> None:
    inner = build_reference({"name": "constant", "params": {"value": 0.05}})
    with pytest.raises(ValueError, match="approach"):
        plan_approach(inner, -0.05, 1e-4, 1e-4)
