"""Streamed setpoints: interpolation, hold on underrun, and refusals that carry their
code (stream_full, bad_args, trajectory_limits) and name the limit."""

from __future__ import annotations

import math

import pytest

from ehss_rt.reference.stream import StreamError, StreamReference
from ehss_rt.signals import RefSample


def test_stream_interpolates_and_holds_on_underrun() -> None:
    st = StreamReference(capacity=8)
    pts = st.validate([[0.1, 0.001], [0.2, 0.002]], -0.1, 0.1, 0.08, x_from=0.0)
    st.append(pts)
    st.start(0.0)
    r = RefSample()
    st.sample(0.05, r)
    assert r.xd == pytest.approx(0.0005) and r.xd1 == pytest.approx(0.01)
    st.sample(0.15, r)
    assert r.xd == pytest.approx(0.0015)
    st.sample(0.3, r)  # past the last point: hold it
    assert (r.xd, r.xd1, r.xd2) == (0.002, 0.0, 0.0)
    assert st.underruns == 1 and st.in_underrun
    st.sample(0.31, r)
    assert st.underruns == 1  # one underrun, not one per period
    st.append(st.validate([[0.4, 0.003]], -0.1, 0.1, 0.08))
    st.sample(0.35, r)  # resumes from the held point
    assert r.xd == pytest.approx(0.00275) and not st.in_underrun  # (0.2, 2 mm) -> (0.4, 3 mm)


def test_stream_refuses_bad_points_naming_the_limit() -> None:
    st = StreamReference(capacity=8)
    with pytest.raises(StreamError, match="stroke"):
        st.validate([[0.1, 0.5]], -0.1, 0.1, 0.08, x_from=0.0)
    with pytest.raises(StreamError, match="velocity"):
        st.validate([[0.01, 0.01]], -0.1, 0.1, 0.08, x_from=0.0)  # 1 m/s
    with pytest.raises(StreamError, match="not after"):
        st.validate([[0.2, 0.0], [0.1, 0.0]], -0.1, 0.1, 0.08, x_from=0.0)
    with pytest.raises(StreamError, match="non-finite"):
        st.validate([[0.1, math.nan]], -0.1, 0.1, 0.08, x_from=0.0)
    with pytest.raises(StreamError, match="at most"):
        st.validate([[0.1 * i, 0.0] for i in range(1, 6)], -0.1, 0.1, 0.08, x_from=0.0)
    st.append(st.validate([[0.1 * i, 0.0] for i in range(1, 5)], -0.1, 0.1, 0.08, 0.0))
    st.append(st.validate([[0.1 * i, 0.0] for i in range(5, 9)], -0.1, 0.1, 0.08))
    with pytest.raises(StreamError, match="stream_full"):
        st.validate([[1.0, 0.0]], -0.1, 0.1, 0.08)
    assert st.buffered == 8


@pytest.mark.parametrize(
    ("points", "code"),
    [
        ([[0.1, 0.5]], "trajectory_limits"),  # beyond the stroke
        ([[0.01, 0.01]], "trajectory_limits"),  # 1 m/s
        ([[0.1, math.nan]], "trajectory_limits"),
        ([[0.2, 0.0], [0.1, 0.0]], "bad_args"),  # time goes back
        ([[0.1, "x"]], "bad_args"),
        ([[0.1]], "bad_args"),
    ],
)
def test_stream_refusals_carry_their_code(points: list, code: str) -> None:
    with pytest.raises(StreamError) as ei:
        StreamReference(capacity=8).validate(points, -0.1, 0.1, 0.08, x_from=0.0)
    assert ei.value.code == code
