"""Smooth periodic references: constant, sine, multi-sine (the paper's Section 4 and 5
signals). Exact derivatives, no numerical differentiation."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ehss_rt.reference.base import Reference
from ehss_rt.signals import RefSample


class Constant(Reference):
    """x1d(t) = value."""

    name = "constant"

    def __init__(self, value: float = 0.0) -> None:
        self.value = float(value)

    def sample(self, t: float, out: RefSample) -> None:
        out.xd, out.xd1, out.xd2, out.xd3 = self.value, 0.0, 0.0, 0.0

    def bounds(self, duration: float) -> tuple[float, float, float, float]:
        return self.value, self.value, 0.0, 0.0


class MultiSine(Reference):
    """x1d(t) = offset + sum_i a_i sin(w_i t + phi_i); a_i [m], w_i [rad/s]."""

    name = "multisine"

    def __init__(
        self,
        amplitudes: Sequence[float],
        omegas: Sequence[float],
        phases: Sequence[float] | None = None,
        offset: float = 0.0,
    ) -> None:
        phases = list(phases) if phases is not None else [0.0] * len(amplitudes)
        if not (len(amplitudes) == len(omegas) == len(phases)) or not amplitudes:
            raise ValueError("amplitudes, omegas and phases need the same, non-zero length")
        for w in omegas:
            if not (math.isfinite(w) and w >= 0.0):
                raise ValueError(f"omegas must be finite and >= 0, got {w}")
        self.terms = [
            (float(a), float(w), float(p))
            for a, w, p in zip(amplitudes, omegas, phases, strict=True)
        ]
        self.offset = float(offset)

    def sample(self, t: float, out: RefSample) -> None:
        sin, cos = math.sin, math.cos
        x = self.offset
        x1 = x2 = x3 = 0.0
        for a, w, p in self.terms:
            th = w * t + p
            s, c = sin(th), cos(th)
            aw = a * w
            x += a * s
            x1 += aw * c
            aw2 = aw * w
            x2 -= aw2 * s
            x3 -= aw2 * w * c
        out.xd, out.xd1, out.xd2, out.xd3 = x, x1, x2, x3

    def sample_array(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """`sample`'s x1d and x1d' for many times at once (same terms, same order)."""
        x = np.full(len(t), self.offset)
        x1 = np.zeros(len(t))
        for a, w, p in self.terms:
            th = w * t + p
            x += a * np.sin(th)
            x1 += (a * w) * np.cos(th)
        return x, x1

    def bounds(self, duration: float) -> tuple[float, float, float, float]:
        """Conservative (sum of term amplitudes): never narrower than the true range."""
        amp = sum(abs(a) for a, _, _ in self.terms)
        vmax = sum(abs(a) * w for a, w, _ in self.terms)
        amax = sum(abs(a) * w * w for a, w, _ in self.terms)
        return self.offset - amp, self.offset + amp, vmax, amax


class Sine(MultiSine):
    """x1d(t) = offset + amplitude sin(2 pi frequency t + phase); amplitude [m], [Hz]."""

    name = "sine"

    def __init__(
        self, amplitude: float, frequency: float, phase: float = 0.0, offset: float = 0.0
    ) -> None:
        super().__init__([amplitude], [2.0 * math.pi * frequency], [phase], offset)
