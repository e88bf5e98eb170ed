"""Indices on hand-made arrays."""

from __future__ import annotations

import math

import pytest

from ehss_rt.indices import tracking_indices


def test_indices_by_hand() -> None:
    t = [0.0, 0.1, 0.2, 0.3]
    xd = [0.0, 0.0, 0.0, 0.0]
    x = [0.001, -0.003, 0.0, 0.002]  # |e| = 1, 3, 0, 2 mm
    u = [1.0, -7.5, 2.0, 0.0]
    i = tracking_indices(t, x, xd, u)
    assert i.Me_mm == pytest.approx(3.0)
    assert i.mu_mm == pytest.approx(1.5)
    assert i.sigma_mm == pytest.approx(math.sqrt(((1 - 1.5) ** 2 + 1.5**2 + 1.5**2 + 0.5**2) / 4))
    assert i.u_max_V == 7.5
    assert i.du_mean_V == pytest.approx((8.5 + 9.5 + 2.0) / 3)
    assert i.n == 4
    assert i.Me_norm is None


def test_window_and_normalisation() -> None:
    t = [0.0, 1.0, 2.0, 3.0]
    x = [0.010, 0.001, 0.002, 0.003]
    xd = [0.0, 0.0, 0.0, 0.0]
    i = tracking_indices(t, x, xd, t_start=1.0, step_height=0.01)
    assert i.Me_mm == pytest.approx(3.0)  # the 10 mm start-up error is outside the window
    assert i.mu_mm == pytest.approx(2.0)
    assert i.Me_norm == pytest.approx(0.3)
    assert i.mu_norm == pytest.approx(0.2)
    assert math.isnan(i.u_max_V)


def test_bad_input_is_refused() -> None:
    with pytest.raises(ValueError, match="equally long"):
        tracking_indices([0, 1], [0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="no samples"):
        tracking_indices([0, 1], [0.0, 0.0], [0.0, 0.0], t_start=5.0)
    with pytest.raises(ValueError, match="not finite"):
        tracking_indices([0, 1], [0.0, math.nan], [0.0, 0.0])
