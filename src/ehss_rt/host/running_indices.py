"""The paper's indices (ehss_rt.indices) accumulated sample by sample, for recordings
that keep nothing in memory (`ehss-host run --record x.mcap`). Same definitions:
M_e = max |e|, mu = mean |e|, sigma = population std of |e| (Welford's update, which
agrees with numpy's to rounding), u_max, du_mean = mean |u_k - u_(k-1)|.
"""

from __future__ import annotations

import math
from typing import Any


class RunningIndices:
    def __init__(self, t_start: float = 0.0) -> None:
        self.t_start = t_start
        self.n = 0
        self.me = self.mean = self.m2 = 0.0
        self.me_full = 0.0
        self.u_max = self.du_sum = 0.0
        self.u_prev: float | None = None
        self.finite = True

    def add(self, t: float, x: float, xd: float, u: float) -> None:
        """One sample at run time `t` [s]; x, xd [m], u [V]."""
        ae = abs(x - xd) * 1e3  # mm
        if ae != ae or ae == math.inf:
            self.finite = False
            return
        self.me_full = max(self.me_full, ae)
        if t < self.t_start:
            return
        self.n += 1
        self.me = max(self.me, ae)
        d = ae - self.mean
        self.mean += d / self.n
        self.m2 += d * (ae - self.mean)
        self.u_max = max(self.u_max, abs(u))
        if self.u_prev is not None:
            self.du_sum += abs(u - self.u_prev)
        self.u_prev = u

    def as_dict(self) -> dict[str, Any]:
        """Like Indices.as_dict(); raises ValueError as tracking_indices does."""
        if not self.finite:
            raise ValueError("tracking error is not finite (x or ref NaN or infinite)")
        if self.n == 0:
            raise ValueError(f"no samples in the window [{self.t_start}, inf] s")
        return {"Me_mm": self.me, "mu_mm": self.mean,
                "sigma_mm": math.sqrt(self.m2 / self.n), "u_max_V": self.u_max, "n": self.n,
                "du_mean_V": self.du_sum / (self.n - 1) if self.n > 1 else 0.0,
                "Me_norm": None, "mu_norm": None, "sigma_norm": None,
                "Me_full_mm": self.me_full}
