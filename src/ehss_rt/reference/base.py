"""A reference trajectory: x1d(t) and the derivatives backstepping needs."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from ehss_rt.signals import RefSample


class Reference(ABC):
    """Subclasses implement `sample`, filling `out` in place (no allocation per period)."""

    name: str = "abstract"

    @abstractmethod
    def sample(self, t: float, out: RefSample) -> None:
        """Write x1d(t) and its first three derivatives into `out`."""

    def end_time(self) -> float | None:
        """When a finite reference ends [s] (its start offset plus its length), after
        which it holds its last point; None for one that runs until stopped."""
        return None

    def sample_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x1d, x1d') at every time of `t`, for the compiled offline batch. This default
        calls `sample`; subclasses with a closed form vectorise it (equal to rounding,
        tests/unit/test_batch.py)."""
        r = RefSample()
        xd, xd1 = np.empty(len(t)), np.empty(len(t))
        for k in range(len(t)):
            self.sample(float(t[k]), r)
            xd[k], xd1[k] = r.xd, r.xd1
        return xd, xd1

    def bounds(self, duration: float) -> tuple[float, float, float, float]:
        """(min position, max position, max |velocity|, max |acceleration|) over
        [0, duration], for limit checks before a trajectory is accepted. Sampled at 1 kHz
        unless a subclass knows better."""
        r = RefSample()
        lo = hi = vmax = amax = 0.0
        n = max(1, int(duration * 1000))
        for i in range(n + 1):
            self.sample(i * duration / n, r)
            lo, hi = min(lo, r.xd), max(hi, r.xd)
            vmax, amax = max(vmax, abs(r.xd1)), max(amax, abs(r.xd2))
        return lo, hi, vmax, amax
