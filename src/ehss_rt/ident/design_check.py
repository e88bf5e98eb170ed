"""The pre-start check of an identification design (ehss_rt.controllers.excitation)
against the supervisor's limits.

The design is checked against the supervisor's limits BEFORE the experiment starts,
from the nominal model's flow limit (velocity per volt, eq. (2) at Ps, no load) times
FLOW_MARGIN (a true valve gain and supply up to 1.5x the nominal still stays inside):
the peak command, the peak velocity, the excursion of every line through the position
loop (an upper bound: all lines in phase) and the command slew. A design that fails is
refused with the limit it would break named (`ExcitationRefused`).
"""

from __future__ import annotations

import numpy as np

from ehss_rt.controllers.excitation import SysidGains, multisine
from ehss_rt.model import HydraulicParams, velocity_max
from ehss_rt.supervisor import SupervisorConfig

FLOW_MARGIN = 1.5  # true flow gain / nominal the prediction still covers
VELOCITY_SHARE = 0.8  # predicted peak velocity may use this share of velocity_trip


class ExcitationRefused(ValueError):
    """A design that would leave the stroke or break a limit; `limit` names the key."""

    def __init__(self, limit: str, message: str) -> None:
        super().__init__(f"{limit}: {message}")
        self.limit = limit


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
