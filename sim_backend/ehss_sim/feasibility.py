"""Can this plant follow this reference at all? The valve's capacity along a run.

For a reference x1d(t) (with x1d', x1d'', x1d''' from the reference itself) and a true
plant (PlantConfig, DisturbanceConfig), the inverse of eq. (2)-(4) gives what the
cylinder must do to follow it exactly, instant by instant:

    PL_req = (m x1d'' + K x1d + B x1d' + Fc tanh(x1d'/v_s) + F_L(t)) / A        (4)
    QL_req = A x1d' + Ctl PL_req + Vt / (4 beta_e) PL_req'                      (3)

and what the valve can give with the spool fully open towards the needed flow
(xv = Ksv u_max sign(QL_req), the largest |QL| of eq. (2) at that load pressure):

    QL_max = Cd w Ksv u_max sqrt(max(Ps - sign(QL_req) PL_req, 0) / rho)        (2)

The capacity use is c(t) = max(|PL_req| / Ps, |QL_req| / QL_max) (inf where QL_max = 0
and flow is needed): c <= 1 is feasible, the load pressure and flow the reference
demands are within what the valve can deliver at that instant; c > 1 is not, whatever the
controller. PL_req' is differentiated analytically (x1d''', the load's sine, the
friction's tanh); a load step is a jump the plant must absorb, not part of the
reference's demand, and is left out of PL_req'. u_max is the smaller of the valve's
input range and the controller's command limit. The spool lag (tau_v) limits how fast
the full opening is reached, not the flow it gives: it is not a capacity term.

A run is feasible when c <= 1 at every period of its index window. `stretches` gives
the infeasible intervals (the recovery measurement of ehss_sim.robustness starts at
their ends). The computation is checked against the simulated plant with the valve held
open (tests/unit/test_feasibility.py): the speed it settles at is the `max_speed` here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehss_rt.reference import build_reference
from ehss_rt.scenario import DisturbanceConfig, PlantConfig
from ehss_rt.signals import RefSample


@dataclass(frozen=True)
class Demand:
    """The reference's demand and the valve's capacity per instant (arrays over t)."""

    t: np.ndarray  # reference time [s]
    PL_req: np.ndarray  # load pressure the exact tracking needs [Pa]
    QL_req: np.ndarray  # load flow it needs [m^3/s]
    QL_max: np.ndarray  # what the fully open valve gives at PL_req, towards QL_req
    use: np.ndarray  # capacity use c(t); <= 1 feasible


def _load(d: DisturbanceConfig, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F_L(t), F_L'(t) without the steps' impulses), as the plant's load_force_k."""
    w = 2.0 * math.pi * d.F_freq
    F = d.F0 + d.F_amp * np.sin(w * t + d.F_phase)
    dF = d.F_amp * w * np.cos(w * t + d.F_phase)
    for st in d.steps:
        F = F + np.where(t >= st.t, st.dF, 0.0)
    return F, dF


def demand(
    plant: PlantConfig,
    disturbance: DisturbanceConfig,
    reference: dict[str, Any] | Any,
    t: np.ndarray,
    u_max: float | None = None,
    t_plant: float = 0.0,
) -> Demand:
    """Capacity use along `t` (reference time) for `reference` (a spec as in RunCase,
    or a Reference); the load is taken at plant time t + t_plant (the service's start-up
    periods)."""
    p = plant
    ref = build_reference(reference) if isinstance(reference, dict) else reference
    n = len(t)
    xd, v, a, j = (np.empty(n) for _ in range(4))
    r = RefSample()
    for k in range(n):
        ref.sample(float(t[k]), r)
        xd[k], v[k], a[k], j[k] = r.xd, r.xd1, r.xd2, r.xd3
    FL, dFL = _load(disturbance, t + t_plant)
    th = np.tanh(v / p.v_s)
    PL = (p.m * a + p.K * xd + p.B * v + p.Fc * th + FL) / p.A  # (4)
    dPL = (p.m * j + p.K * v + p.B * a + p.Fc * (1.0 - th * th) * a / p.v_s + dFL) / p.A
    QL = p.A * v + p.Ctl * PL + p.Vt / (4.0 * p.beta_e) * dPL  # (3)
    um = min(p.u_max, u_max) if u_max is not None else p.u_max
    drop = np.maximum(p.Ps - np.where(QL >= 0.0, 1.0, -1.0) * PL, 0.0)
    Qmax = p.Cd * p.w * p.Ksv * um * np.sqrt(drop / p.rho)  # (2), spool fully open
    with np.errstate(divide="ignore", invalid="ignore"):
        q_use = np.where(Qmax > 0.0, np.abs(QL) / Qmax, np.where(QL == 0.0, 0.0, np.inf))
    use = np.maximum(np.abs(PL) / p.Ps, q_use)
    return Demand(t, PL, QL, Qmax, use)


def stretches(t: np.ndarray, use: np.ndarray) -> list[tuple[float, float]]:
    """The infeasible intervals (use > 1) as (start, end) times."""
    bad = use > 1.0
    out: list[tuple[float, float]] = []
    k, n = 0, len(t)
    while k < n:
        if bad[k]:
            k0 = k
            while k < n and bad[k]:
                k += 1
            out.append((float(t[k0]), float(t[k - 1])))
        else:
            k += 1
    return out


def max_speed(plant: PlantConfig, F_ext: float, u_max: float | None = None) -> float:
    """The steady piston speed [m/s] with the valve held fully open (u = +u_max)
    against a constant external force F_ext (load + friction + spring force at that
    position, pushing against the motion): A v = Kq sqrt(Ps - PL) - Ctl PL with
    PL = (F_ext + B v) / A, solved by bisection (the flow falls, the demand rises in v)."""
    p = plant
    um = min(p.u_max, u_max) if u_max is not None else p.u_max
    kq = p.Cd * p.w * p.Ksv * um / math.sqrt(p.rho)

    def excess(v: float) -> float:
        PL = (F_ext + p.B * v) / p.A
        return kq * math.sqrt(max(p.Ps - PL, 0.0)) - p.Ctl * PL - p.A * v

    lo, hi = 0.0, kq * math.sqrt(p.Ps) / p.A
    if excess(lo) <= 0.0:
        return 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if excess(mid) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
