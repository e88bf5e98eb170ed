"""The identification experiment's excitation: its design (``[controller.sysid]``) and
the signal, pure maths (the `sysid` law plays it, the fit replays it).

The cylinder integrates (eq. (3)-(4): a valve opening is a velocity), so the experiment
runs closed loop: a low-gain position loop holds the axis around where it was activated
while a designed excitation on the valve command excites valve, oil column and load:

    u(t) = kp (x1d - x1) + r(t) e(t),            e(t) = sum_k a sin(2 pi f_k t + phi_k)

- e(t): a periodic multisine (period `period_s`, so every line is an exact harmonic
  f_k = n_k / period_s), `lines` harmonics log-spaced over [f_lo, f_hi] with equal
  amplitudes (flat in valve flow, i.e. in velocity) and phases chosen for a low crest
  factor (peak / rms; see `multisine`): the more rms per volt of peak, the more
  information per unit of stroke and command. The default band 0.5-40 Hz spans the position
  loop (~0.5 Hz), the hydraulic natural frequency (8-14 Hz over the robustness box) and
  a 5 ms spool lag's corner (32 Hz); the peak of e(t) is scaled to `amplitude` volts.
- r(t): a linear amplitude ramp over `ramp_s`, full amplitude until `duration_s`, then 0.

The pre-start check of a design against the supervisor's limits is ehss_rt.ident.design_check.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class SysidGains(BaseModel):
    """``[controller.sysid]``: the identification experiment (module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(300.0, ge=0.0, le=1e4, description="centring position loop gain [V/m]")
    amplitude: float = Field(3.0, ge=0.0, le=10.0, description="peak of the multisine [V]")
    f_lo: float = Field(0.5, gt=0.0, le=500.0, description="lowest excited frequency [Hz]")
    f_hi: float = Field(40.0, gt=0.0, le=500.0, description="highest excited frequency [Hz]")
    lines: int = Field(24, ge=1, le=400, description="number of excited harmonics")
    period_s: float = Field(4.0, gt=0.0, le=100.0, description="multisine period [s]")
    ramp_s: float = Field(2.0, ge=0.0, le=100.0, description="amplitude ramp at the start [s]")
    duration_s: float = Field(30.0, gt=0.0, le=3600.0, description="excitation length [s]")

    @model_validator(mode="after")
    def _band(self) -> SysidGains:
        if not self.f_lo < self.f_hi:
            raise ValueError(f"f_lo ({self.f_lo} Hz) must be below f_hi ({self.f_hi} Hz)")
        if self.f_lo * self.period_s < 1.0 - 1e-9:
            raise ValueError(
                f"f_lo ({self.f_lo} Hz) is below the multisine's fundamental "
                f"1/period_s = {1.0 / self.period_s:g} Hz"
            )
        return self


@dataclass(frozen=True)
class Multisine:
    """The lines of e(t): harmonics n_k of 1/period_s, amplitude a [V], phases [rad]."""

    harmonics: np.ndarray
    freqs: np.ndarray  # [Hz]
    amp: float  # amplitude of every line [V]
    phases: np.ndarray
    period_s: float
    crest: float  # peak / rms of e(t)

    def signal(self, t: np.ndarray) -> np.ndarray:
        w = 2.0 * np.pi * self.freqs
        return self.amp * np.sin(np.outer(t, w) + self.phases).sum(axis=1)


def _crest(phases: np.ndarray, grid: np.ndarray, n: int) -> tuple[float, np.ndarray]:
    spec = np.zeros(n // 2 + 1, complex)
    spec[grid] = np.exp(1j * (phases - np.pi / 2))  # sin(w t + phi) = cos(w t + phi - pi/2)
    e = np.fft.irfft(spec, n)
    return float(np.max(np.abs(e)) / np.sqrt(np.mean(e**2))), e


def multisine(g: SysidGains) -> Multisine:
    """The design's multisine, peak scaled to g.amplitude. Phases: Schroeder's as the
    start, then crest-factor reduction by clipping (Van der Ouderaa et al. 1988): clip
    the period at 0.8 of its peak, keep the phases the clipped signal has at the excited
    lines, repeat; the lowest crest factor seen wins (deterministic)."""
    n_lo = max(1, math.ceil(g.f_lo * g.period_s - 1e-9))
    n_hi = max(n_lo, math.floor(g.f_hi * g.period_s + 1e-9))
    grid = np.unique(np.round(np.geomspace(n_lo, n_hi, g.lines)).astype(int))
    K = len(grid)
    k = np.arange(1, K + 1)
    phases = -np.pi * k * (k - 1) / K
    n = 1 << max(12, math.ceil(math.log2(4 * int(grid[-1]) + 1)))
    best, _ = _crest(phases, grid, n)
    best_ph = phases
    for _ in range(60):
        _, e = _crest(phases, grid, n)
        lim = 0.8 * np.max(np.abs(e))
        spec = np.fft.rfft(np.clip(e, -lim, lim))
        phases = np.angle(spec[grid]) + np.pi / 2
        c, _ = _crest(phases, grid, n)
        if c < best:
            best, best_ph = c, phases
    freqs = grid / g.period_s
    t = np.arange(n) * (g.period_s / n)
    peak = float(np.max(np.abs(Multisine(grid, freqs, 1.0, best_ph, g.period_s, best).signal(t))))
    return Multisine(grid, freqs, g.amplitude / peak, best_ph, g.period_s, best)


def excitation(g: SysidGains, dt: float, n: int) -> np.ndarray:
    """r(t) e(t) at t = k dt, k = 0..n-1: the one implementation of the excitation,
    used by the controller (as a table) and by the fit's closed-loop validation."""
    ms = multisine(g)
    t = np.arange(n) * dt
    ramp = np.ones(n) if g.ramp_s <= 0.0 else np.clip(t / g.ramp_s, 0.0, 1.0)
    out = ms.signal(t) * ramp
    out[t >= g.duration_s] = 0.0
    return out
