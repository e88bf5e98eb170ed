"""The host app's own checks before anything is sent: --param values and names, and a
stream's first point against where the axis holds."""

from __future__ import annotations

import math

import pytest

from ehss_rt.channel.client import ChannelError
from ehss_rt.host.params import ParamError, accepted, parse_params
from ehss_rt.host.stream import plan


def test_numbers_and_lists_are_taken() -> None:
    assert parse_params("sine", ["amplitude=0.002", "frequency=2"]) == {
        "amplitude": 0.002, "frequency": 2.0}
    assert parse_params("multisine", ["amplitudes=[0.001, 0.002]"]) == {
        "amplitudes": [0.001, 0.002]}


@pytest.mark.parametrize("value", ["nan", "inf", "-inf", "abc", "", "[1, nan]", "[]",
                                   "[true]", "1e999"])
def test_a_value_that_is_no_finite_number_is_refused(value: str) -> None:
    with pytest.raises(ParamError, match="finite number"):
        parse_params("sine", [f"amplitude={value}"])


def test_an_unknown_name_is_answered_with_the_accepted_ones_and_units() -> None:
    with pytest.raises(ParamError) as exc:
        parse_params("exp-square", ["amplitde=0.002"])
    assert "has no parameter 'amplitde'" in str(exc.value)
    assert "amplitude [m], period [s], rise_time [s], t0 [s], offset [m]" in str(exc.value)
    assert accepted("constant") == {"value": "m"}


def test_an_unknown_reference_lists_the_known() -> None:
    with pytest.raises(ParamError, match="sim-multisine"):
        parse_params("sinus", [])


def test_a_reachable_first_point_is_sent_as_it_is() -> None:
    pts = [[0.5, 0.001], [1.0, 0.002]]
    assert plan(pts, 0.0, 0.08, approach=False) == (pts, 0.0)


def test_an_unreachable_first_point_is_refused_with_the_fix() -> None:
    with pytest.raises(ChannelError) as exc:
        plan([[0.0, 0.003], [1.0, 0.003]], 0.0, 0.08, approach=False)
    assert exc.value.code == "trajectory_start"
    assert "no sooner than t = 0.0375 s" in exc.value.message
    assert "--approach" in exc.value.message


def test_the_approach_stays_within_half_the_velocity_limit() -> None:
    pts, span = plan([[0.0, 0.003], [1.0, 0.004]], -0.001, 0.08, approach=True)
    assert span == pytest.approx(max(0.2, math.pi * 0.004 / 0.08))
    assert pts[-2] == [pytest.approx(span), 0.003] and pts[-1][0] == pytest.approx(1 + span)
    last_t, last_x = 0.0, -0.001
    for t, x in pts:
        assert t > last_t and abs(x - last_x) / (t - last_t) <= 0.08 * 0.51
        last_t, last_x = t, x
