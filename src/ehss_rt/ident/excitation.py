"""The identification experiment's design and the check that refuses an unsafe one.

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

The design is checked against the supervisor's limits BEFORE the experiment starts,
from the nominal model's flow limit (velocity per volt, eq. (2) at Ps, no load) times
FLOW_MARGIN (a true valve gain and supply up to 1.5x the nominal still stays inside):
the peak command, the peak velocity, the excursion of every line through the position
loop (an upper bound: all lines in phase) and the command slew. A design that fails is
refused with the limit it would break named (`ExcitationRefused`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from ehss_rt.model import HydraulicParams, velocity_max

if TYPE_CHECKING:  # not at import: supervisor -> telemetry reads the controller registry
    from ehss_rt.supervisor import SupervisorConfig

FLOW_MARGIN = 1.5  # true flow gain / nominal the prediction still covers
VELOCITY_SHARE = 0.8  # predicted peak velocity may use this share of velocity_trip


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


class ExcitationRefused(ValueError):
    """A design that would leave the stroke or break a limit; `limit` names the key."""

    def __init__(self, limit: str, message: str) -> None:
        super().__init__(f"{limit}: {message}")
        self.limit = limit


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


def check_design(
    g: SysidGains,
    nominal: HydraulicParams,
    sup: SupervisorConfig,
    x0: float,
    dt: float,
    u_max: float = 10.0,
) -> dict[str, float]:
    """Predicted peak command, velocity, excursion and slew of the experiment started at
    x0 (module docstring); raises ExcitationRefused naming the limit it would break."""
    if g.f_hi > 0.25 / dt:
        raise ExcitationRefused(
            "controller.sysid.f_hi",
            f"{g.f_hi:g} Hz is above a quarter of the loop rate ({0.25 / dt:g} Hz): "
            "the loop cannot reproduce it",
        )
    ms = multisine(g)
    kv = FLOW_MARGIN * velocity_max(nominal, 1.0)  # [m/s per V]
    w = 2.0 * np.pi * ms.freqs
    pole = kv * g.kp  # the centring loop's bandwidth [rad/s]
    excursion = float(np.sum(kv * ms.amp / np.sqrt(w**2 + pole**2)))
    u_peak = g.amplitude + g.kp * excursion
    v_peak = kv * u_peak
    slew = float(np.sum(ms.amp * w)) + g.kp * v_peak
    lo, hi = x0 - excursion, x0 + excursion
    pred = {
        "u_peak_V": u_peak,
        "v_peak_mps": v_peak,
        "x_min_m": lo,
        "x_max_m": hi,
        "slew_V_per_s": slew,
        "crest_factor": ms.crest,
        "lines": float(len(ms.freqs)),
        "flow_margin": FLOW_MARGIN,
    }
    limit_u = min(sup.u_max, u_max)
    if u_peak > limit_u:
        key = "supervisor.u_max" if sup.u_max <= u_max else "controller.u_max"
        raise ExcitationRefused(
            key, f"the experiment's command would reach {u_peak:.3g} V, limit {limit_u:g} V"
        )
    if v_peak > VELOCITY_SHARE * sup.velocity_trip:
        raise ExcitationRefused(
            "supervisor.velocity_trip",
            f"predicted peak velocity {v_peak:.3g} m/s (flow limit x{FLOW_MARGIN:g}) exceeds "
            f"{VELOCITY_SHARE:g} x velocity_trip = {VELOCITY_SHARE * sup.velocity_trip:.3g} m/s",
        )
    if lo < sup.stroke_min or hi > sup.stroke_max:
        raise ExcitationRefused(
            "supervisor.stroke_min/stroke_max",
            f"from x = {x0:.4g} m the excitation may span [{lo:.4g}, {hi:.4g}] m, stroke "
            f"[{sup.stroke_min:g}, {sup.stroke_max:g}] m: lower the amplitude, raise f_lo or "
            "move the axis towards mid-stroke",
        )
    if slew > sup.slew_v_per_s:
        raise ExcitationRefused(
            "supervisor.slew_v_per_s",
            f"the command would slew at up to {slew:.4g} V/s, limit {sup.slew_v_per_s:g} V/s",
        )
    if nominal.Ps > sup.pressure_max:
        raise ExcitationRefused(
            "supervisor.pressure_max",
            f"the chambers may reach the supply {nominal.Ps:.4g} Pa, above pressure_max "
            f"{sup.pressure_max:.4g} Pa",
        )
    return pred
