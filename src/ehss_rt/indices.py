"""Tracking performance indices of the paper's Tables 1-2, from plain arrays, so the
host application can compute them on recorded telemetry exactly as `compare` does.

With the tracking error e_k = x1_k - x1d_k over the N samples of the evaluation window:

    M_e   = max_k |e_k|                                   maximum tracking error
    mu    = (1/N) sum_k |e_k|                             average tracking error
    sigma = sqrt((1/N) sum_k (|e_k| - mu)^2)              std of |e| (population, ddof=0)

reported in mm. Square references also get the paper's "normalised" indices (Table 2):
each of M_e, mu, sigma divided by the step height H = 2 x amplitude (dimensionless), so
that a square of any amplitude gives comparable numbers. The paper does not define its
normalisation; dividing by the step height is our choice (docs/paper-notes.md).

Control activity: u_max = max |u| [V] and du_mean = mean |u_k - u_(k-1)| [V per sample]
over the window, which shows a valve command that chatters (Fig. 10's "smoothness").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Indices:
    Me_mm: float  # max |e| [mm]
    mu_mm: float  # mean |e| [mm]
    sigma_mm: float  # std of |e| [mm]
    u_max_V: float  # max |u| [V] (NaN when u was not given)
    n: int  # samples in the window
    du_mean_V: float = math.nan  # mean |u_k - u_(k-1)| [V per sample] (NaN without u)
    Me_norm: float | None = None  # M_e / step height (square references only)
    mu_norm: float | None = None
    sigma_norm: float | None = None

    def as_dict(self) -> dict[str, float | int | None]:
        return asdict(self)


def tracking_indices(
    t: Sequence[float] | np.ndarray,
    x: Sequence[float] | np.ndarray,
    xd: Sequence[float] | np.ndarray,
    u: Sequence[float] | np.ndarray | None = None,
    *,
    t_start: float = 0.0,
    t_end: float = math.inf,
    step_height: float | None = None,
) -> Indices:
    """Indices over the samples with t_start <= t <= t_end. x, xd in metres, u in volts.

    Raises ValueError for mismatched lengths, an empty window or non-finite errors
    (a run that blew up must not report a small number).
    """
    t_a = np.asarray(t, dtype=float)
    x_a = np.asarray(x, dtype=float)
    xd_a = np.asarray(xd, dtype=float)
    if not (t_a.shape == x_a.shape == xd_a.shape) or t_a.ndim != 1:
        raise ValueError(
            f"t, x, xd must be 1-D and equally long: {t_a.shape}, {x_a.shape}, {xd_a.shape}"
        )
    sel = (t_a >= t_start) & (t_a <= t_end)
    if not sel.any():
        raise ValueError(f"no samples in the window [{t_start}, {t_end}] s")
    abs_e = np.abs(x_a[sel] - xd_a[sel]) * 1e3  # mm
    if not np.all(np.isfinite(abs_e)):
        raise ValueError("tracking error is not finite (the run diverged)")
    Me = float(abs_e.max())
    mu = float(abs_e.mean())
    sigma = float(abs_e.std())  # ddof = 0
    if u is not None:
        u_a = np.asarray(u, dtype=float)
        if u_a.shape != t_a.shape:
            raise ValueError(f"u must be as long as t: {u_a.shape} vs {t_a.shape}")
        u_sel = u_a[sel]
        u_max = float(np.max(np.abs(u_sel)))
        du_mean = float(np.mean(np.abs(np.diff(u_sel)))) if u_sel.size > 1 else 0.0
    else:
        u_max = du_mean = math.nan
    norm: tuple[float | None, float | None, float | None] = (None, None, None)
    if step_height is not None:
        if not step_height > 0.0:
            raise ValueError(f"step_height must be > 0, got {step_height}")
        h_mm = step_height * 1e3
        norm = (Me / h_mm, mu / h_mm, sigma / h_mm)
    return Indices(Me, mu, sigma, u_max, int(sel.sum()), du_mean, *norm)
