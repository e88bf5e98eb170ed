"""References: values, exact derivatives against finite differences, square prefilter
continuity, waypoint interpolation, registry and config validation."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from ehss_rt.reference import REFERENCE_NAMES, ReferenceConfig, build_reference
from ehss_rt.reference.square import smoothstep7
from ehss_rt.signals import RefSample


def _sample(ref, t: float) -> tuple[float, float, float, float]:
    r = RefSample()
    ref.sample(t, r)
    return r.xd, r.xd1, r.xd2, r.xd3


def _check_derivatives(ref, times, h: float = 1e-6) -> None:
    """Each derivative equals the central difference of the one below it."""
    for t in times:
        lo, mid, hi = _sample(ref, t - h), _sample(ref, t), _sample(ref, t + h)
        for k in range(3):
            fd = (hi[k] - lo[k]) / (2 * h)
            scale = max(abs(mid[k + 1]), abs(fd), 1e-9)
            assert abs(fd - mid[k + 1]) <= 1e-5 * scale + 1e-9, (ref.name, t, k, fd, mid)


SPECS = [
    {"name": "sim-multisine"},
    {"name": "sim-square"},
    {"name": "exp-sine"},
    {"name": "exp-square"},
    {"name": "exp-multisine"},
    {"name": "sine", "params": {"amplitude": 0.002, "frequency": 3.0, "phase": 0.3}},
    {"name": "multisine", "params": {"amplitudes": [0.001, 0.002], "omegas": [2.0, 7.0]}},
    {"name": "square", "params": {"amplitude": 0.003, "period": 1.0, "rise_time": 0.2}},
    {"name": "constant", "params": {"value": 0.004}},
    {"name": "waypoints", "rate_hz": 20.0, "points": [0.0, 0.001, 0.003, 0.002, -0.001, 0.0]},
]


@pytest.mark.parametrize("spec", SPECS, ids=[s["name"] for s in SPECS])
def test_derivatives_match_finite_differences(spec) -> None:
    ref = build_reference(spec)
    # avoid the waypoint knots (x''' jumps there) and the square's edge ends exactly
    times = [0.0137 + 0.0731 * i for i in range(60)]
    _check_derivatives(ref, times)


def test_paper_signals_values() -> None:
    ms = build_reference({"name": "sim-multisine"})
    t = 0.37
    assert _sample(ms, t)[0] == pytest.approx(5e-3 * math.sin(5 * t) + 2e-3 * math.sin(12.5 * t))
    es = build_reference({"name": "exp-sine"})
    assert _sample(es, 0.25)[0] == pytest.approx(5e-3)
    em = build_reference({"name": "exp-multisine"})
    t = 3.3
    want = (
        5e-3 * math.sin(0.1 * math.pi * t)
        + 4e-3 * math.sin(0.25 * math.pi * t)
        + 3e-3 * (math.sin(0.45 * math.pi * t))
    )
    assert _sample(em, t)[0] == pytest.approx(want)


def test_square_levels_and_edges() -> None:
    sq = build_reference({"name": "sim-square"})  # +-5 mm, period 4 s, edges 0.4 s from 0.5 s
    assert _sample(sq, 0.0) == (-5e-3, 0.0, 0.0, 0.0)
    assert _sample(sq, 2.0)[0] == pytest.approx(5e-3)
    assert _sample(sq, 0.7)[0] == pytest.approx(0.0, abs=1e-12)  # mid-edge
    assert _sample(sq, 4.0)[0] == pytest.approx(-5e-3)
    assert sq.step_height == pytest.approx(1e-2)
    lo, hi, vmax, _amax = sq.bounds(8.0)
    assert (lo, hi) == (pytest.approx(-5e-3), pytest.approx(5e-3))
    assert vmax == pytest.approx(35 / 16 * 1e-2 / 0.4)
    assert _sample(sq, 0.7)[1] == pytest.approx(vmax)  # peak speed mid-edge


def test_square_prefilter_is_c3_continuous() -> None:
    """At both ends of every edge, value and three derivatives are continuous."""
    sq = build_reference({"name": "sim-square"})
    eps = 1e-9
    for edge in (0.5, 2.5, 4.5):
        for t in (edge, edge + 0.4):
            a, b = _sample(sq, t - eps), _sample(sq, t + eps)
            for k, tol in enumerate((1e-12, 1e-7, 1e-5, 1e-3)):
                assert abs(a[k] - b[k]) < tol, (t, k, a, b)
    # the smoothstep itself: ends at 0 and 1 with zero first three derivatives
    assert smoothstep7(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(1.0) == (1.0, 0.0, 0.0, 0.0)
    s, *_ = smoothstep7(0.5)
    assert s == pytest.approx(0.5)
    for r in (1e-6, 1 - 1e-6):
        assert all(abs(d) < 1e-3 for d in smoothstep7(r)[1:])


def test_sampled_derivatives_are_bounded_by_bounds() -> None:
    for spec in SPECS:
        ref = build_reference(spec)
        lo, hi, vmax, amax = ref.bounds(10.0)
        for i in range(2001):
            x, v, a, _ = _sample(ref, i * 0.005)
            assert lo - 1e-12 <= x <= hi + 1e-12, spec
            assert abs(v) <= vmax * 1.001 + 1e-12, spec
            assert abs(a) <= amax * 1.01 + 1e-12, spec


def test_waypoints_pass_through_points_and_hold() -> None:
    pts = [0.0, 0.002, 0.001, 0.004, 0.004, -0.002]
    w = build_reference({"name": "waypoints", "rate_hz": 10.0, "points": pts})
    for i, p in enumerate(pts):
        assert _sample(w, i / 10.0)[0] == pytest.approx(p, abs=1e-15)
    assert _sample(w, -1.0) == (0.0, 0.0, 0.0, 0.0)
    assert _sample(w, 5.0) == (-0.002, 0.0, 0.0, 0.0)
    # C2 at the knots: velocity and acceleration continuous across each knot
    eps = 1e-9
    for i in range(len(pts)):
        a, b = _sample(w, i / 10 - eps), _sample(w, i / 10 + eps)
        assert abs(a[1] - b[1]) < 1e-6 and abs(a[2] - b[2]) < 1e-3, i
    # streaming more points keeps the old knots
    w.extend([0.0, 0.001])
    assert _sample(w, 0.3)[0] == pytest.approx(0.004)
    assert _sample(w, 0.7)[0] == pytest.approx(0.001)
    one = build_reference({"name": "waypoints", "rate_hz": 5.0, "points": [0.003]})
    assert _sample(one, 1.0) == (0.003, 0.0, 0.0, 0.0)


def test_registry_names_and_errors() -> None:
    for name in REFERENCE_NAMES:
        spec = {"name": name}
        if name == "waypoints":
            spec |= {"rate_hz": 10.0, "points": [0.0, 0.001]}
        build_reference(spec)
    with pytest.raises(ValueError, match=r"reference\.name"):
        build_reference({"name": "zigzag"})
    with pytest.raises(ValueError, match=r"reference\.params.*rise_time"):
        build_reference({"name": "sim-square", "params": {"rise_time": 3.0}})
    with pytest.raises(ValueError, match=r"reference\.params.*bogus"):
        build_reference({"name": "sine", "params": {"bogus": 1}})
    with pytest.raises(ValueError, match=r"reference\.rate_hz"):
        build_reference({"name": "waypoints", "points": [0.0]})
    with pytest.raises(ValueError, match=r"reference\.points"):
        build_reference({"name": "waypoints", "rate_hz": 10.0, "points": [0.0, math.nan]})
    with pytest.raises(ValueError, match=r"reference\.points"):
        build_reference({"name": "waypoints", "rate_hz": 10.0, "points": "0.1"})
    with pytest.raises(ValueError, match=r"reference\.params\.amplitude"):
        build_reference({"name": "sine", "params": {"amplitude": math.inf}})
    with pytest.raises(ValueError, match=r"reference\.params\.omegas"):
        build_reference({"name": "multisine", "params": {"omegas": [1.0, "x"]}})
    with pytest.raises(ValueError, match=r"reference\.params"):
        build_reference({"name": "sine", "params": [1, 2]})
    with pytest.raises(ValueError, match=r"reference\.name"):
        build_reference({"name": ["sine"]})
    with pytest.raises(ValueError, match=r"reference\.rate_hz"):
        build_reference({"name": "waypoints", "rate_hz": math.nan, "points": [0.0]})


def test_reference_config_validates_and_builds() -> None:
    cfg = ReferenceConfig(name="waypoints", rate_hz=50.0, points=[0.0, 0.001])
    assert build_reference(cfg).name == "waypoints"
    assert ReferenceConfig().name == "sim-multisine"
    with pytest.raises(ValidationError, match="rise_time"):
        ReferenceConfig(name="exp-square", params={"rise_time": -1.0})
    from ehss_rt.config import ConfigError, config_from_dict

    with pytest.raises(ConfigError, match=r"reference"):
        config_from_dict({"reference": {"name": "nope"}})


def test_waypoint_files_parse_without_the_cli() -> None:
    """reference.waypoints reads a waypoint file's text (CLI and console alike): one column
    at a given rate, two evenly spaced columns, a header row, and clear errors."""
    from ehss_rt.reference.waypoints import WaypointError, parse_waypoints

    assert parse_waypoints("x\n0.0\n0.001 # up\n\n0.002\n", 50.0) == {
        "name": "waypoints", "rate_hz": 50.0, "points": [0.0, 0.001, 0.002]}
    spec = parse_waypoints("t,x\n0.5,0.0\n0.6,0.001\n0.7,0.0\n", None)
    assert spec["rate_hz"] == pytest.approx(10.0) and spec["t0"] == 0.5
    assert spec["points"] == [0.0, 0.001, 0.0]
    with pytest.raises(WaypointError) as info:
        parse_waypoints("0.0\n0.001\n", None)
    assert info.value.needs_rate and "needs the rate" in str(info.value)
    with pytest.raises(WaypointError, match=r"up\.txt:3: not numbers"):
        parse_waypoints("0 0\n0.1 0.001\nabc\n", None, source="up.txt")
    with pytest.raises(WaypointError, match="evenly spaced"):
        parse_waypoints("0 0\n0.1 0.001\n0.3 0.0\n", None)
    with pytest.raises(WaypointError, match="no data rows"):
        parse_waypoints("# nothing\n", 10.0)
    with pytest.raises(WaypointError, match="at least two"):
        parse_waypoints("0 0\n", None)
