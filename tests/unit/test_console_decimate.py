"""Min/max decimation: every peak survives, bins are aligned to loop time, NaN shows."""

from __future__ import annotations

import math

import numpy as np

from ehss_rt.host.console.decimate import minmax_bins, to_json_list


def test_a_one_sample_spike_survives_tenfold_decimation() -> None:
    t = np.arange(10_000) * 1e-3  # 10 s at 1 kHz onto 1,000 columns
    x = np.sin(2 * np.pi * t)
    x[4321] = 7.0  # one 1 ms spike
    k, mm = minmax_bins(t, {"x": x}, 0.01, 0, 1000)
    lo, hi = mm["x"]
    assert len(k) == 1000 and k[0] == 0 and k[-1] == 999
    assert hi.max() == 7.0 and k[np.argmax(hi)] == 432
    assert lo.min() == x.min() and np.all(lo <= hi)
    # picking every tenth sample would have lost it
    assert x[::10].max() < 1.01


def test_only_the_asked_bins_and_empty_bins_are_skipped() -> None:
    t = np.r_[np.arange(0, 50) * 1e-3, np.arange(80, 120) * 1e-3]  # a gap 50..80 ms
    v = t * 100.0
    k, mm = minmax_bins(t, {"v": v}, 0.01, 2, 11)
    assert k.tolist() == [2, 3, 4, 8, 9, 10]  # bins 5-7 had no sample; 11 not asked
    lo, hi = mm["v"]
    assert math.isclose(lo[0], 2.0) and math.isclose(hi[0], 2.9)


def test_nan_makes_its_bin_nan_and_json_null() -> None:
    t = np.arange(30) * 1e-3
    v = np.zeros(30)
    v[15] = np.nan
    _, mm = minmax_bins(t, {"v": v}, 0.01, 0, 3)
    lo, hi = mm["v"]
    assert np.isnan(lo[1]) and np.isnan(hi[1]) and lo[0] == 0.0 and lo[2] == 0.0
    assert to_json_list(hi) == [0.0, None, 0.0]


def test_no_samples_gives_no_bins() -> None:
    k, mm = minmax_bins(np.arange(5) * 1e-3, {"v": np.zeros(5)}, 0.01, 3, 9)
    assert k.size == 0 and mm["v"][0].size == 0
