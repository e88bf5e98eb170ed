"""Min/max decimation of the 1 kHz stream into time bins, one bin per pixel column.

A scope that shows 10,000 samples on 1,000 pixels must not pick every tenth sample (a
1 ms spike would vanish): each column gets the minimum and the maximum of its samples,
and the page draws a line through both, so every peak stays visible.

Bins are aligned to loop time (bin k covers [k dt, (k+1) dt)), so a client can be sent
only the bins completed since its last frame and append them.
"""

from __future__ import annotations

import math

import numpy as np

SERIES = ("ref", "x", "e", "u", "p1", "p2")  # the plotted telemetry fields


def minmax_bins(t: np.ndarray, cols: dict[str, np.ndarray], dt: float, k_from: int,
                k_to: int) -> tuple[np.ndarray, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Bins k_from <= k < k_to of the samples (t ascending): (k of each non-empty bin,
    {series: (min, max)}). NaN samples (a faulted sensor) make their bin NaN: shown, not
    hidden."""
    k = np.floor(t / dt).astype(np.int64)
    sel = (k >= k_from) & (k < k_to)
    k = k[sel]
    if k.size == 0:
        empty = np.empty(0)
        return np.empty(0, np.int64), {s: (empty, empty) for s in cols}
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    out = {}
    for name, v in cols.items():
        v = v[sel]
        out[name] = (np.minimum.reduceat(v, starts), np.maximum.reduceat(v, starts))
    return k[starts], out


def to_json_list(a: np.ndarray, digits: int = 7) -> list[float | None]:
    """Floats rounded for the wire, NaN/inf as null (JSON has no NaN)."""
    return [round(v, digits) if math.isfinite(v) else None for v in a.tolist()]
