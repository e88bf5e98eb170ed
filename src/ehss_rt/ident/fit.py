"""Fit the paper's model to a recorded experiment: equation-error start, output-error
refinement, intervals, validation (needs scipy: the ``commission`` extra).

What the data can tell (x, p1, p2, u measured; geometry A, Vt, rho, Cd, w given):
- identifiable: the flow gain Kq = Cd w Ksv / sqrt(rho) (one group: eq. (2) has Cd, w
  and Ksv only as a product, so Ksv is reported for the given Cd, w, rho), c = 4 beta_e /
  Vt (beta_e for the given Vt: oil stiffness and volume are one group), Ctl, and the
  force balance m, B, K, Fc, F0 for the given A (eq. (4) is linear in P_L A: with A
  free only m/A, B/A, ... would be), the spool time constant tau, and the supply Ps
  (p1 + p2 = Ps in the symmetric model: its mean, not fitted);
- fixed, not fitted: the friction smoothing velocity v_s (the plant's tanh(v / v_s));
- weakly identifiable on a stiff hydraulic axis: K (1.5 kN/m moves P_L by 15 N per
  10 mm) and F0; they are reported with their intervals, and not required.

1. Equation error (linear least squares, numpy): on zero-phase low-passed signals and
   their central differences, eq. (3) is linear in (c Kq, c A, c Ctl) given the spool
   signal s (u through the lag; tau from a grid, the one with the smallest residual),
   and eq. (4) is linear in (m, B, K, Fc, F0); whole periods of I/O dead time from a
   grid too (output error then decides between that delay and one period less).
2. Output error (scipy.optimize.least_squares, trust-region reflective with bounds):
   the model (ehss_rt.ident.model_sim) is simulated on the recorded command over
   segments of `segment_s`, each started from the smoothed measured state (the axis
   integrates: a single 30 s open-loop run would drift on any flow-gain error), and the
   residuals are x and P_L against the measurement after a short burn-in, each channel
   scaled by its own spread. The Jacobian is by forward differences, all parameter sets
   and segments in one call of the compiled simulation.
3. Intervals: 95 %, from the Jacobian, cov = (J'J)^-1 (sum_g J_g' r_g r_g' J_g) (J'J)^-1
   with the segments as clusters (output-error residuals are correlated in time, so
   s^2 (J'J)^-1 alone would be far too narrow), never below s^2 (J'J)^-1, with Student's
   t on (segments - 1) degrees of freedom.
4. Validation: the identified model in closed loop with the same `sysid` law and
   excitation (the one implementation in ehss_rt.controllers.excitation), free run from the
   measured state at the start of each part: fit part and the held-out last
   `validation_share` of the record; 1 - NRMSE of x and of p1, p2.

Parameters the data may not resolve on an ordinary plant (FIXABLE: the spool lag of a
fast valve, the leakage of a tight cylinder, a friction, spring or static load too small
to see) are not an error. When one comes out with an interval wider than
+-MAX_REL_HALF_WIDTH of its estimate (or the data do not depend on it at all), it is
fixed at its documented value FIXABLE[name] (0: eq. (1)'s static valve, no leakage, no
friction, no spring, no static load), the fit is repeated without it, and it is reported
as unresolved with its 95 % bound: the largest value the data allow, from the linearised
interval of a secant step PROBE[name] away from the fixed value (`FitResult.bounds`).

A fit that does not converge, whose required parameters (REQUIRED: the flow gain, the
oil stiffness, the mass and the damping the model-based laws depend on most) come out
with an interval wider than +-MAX_REL_HALF_WIDTH, or a singular J'J, is a FitError
that says which: nothing is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehss_rt.controllers.excitation import excitation
from ehss_rt.ident.experiment import Recording
from ehss_rt.ident.model_sim import PARAMS, P, simulate
from ehss_rt.model import HydraulicParams

REQUIRED = ("Kq", "c", "m", "B")  # what the model-based laws depend on most
MAX_REL_HALF_WIDTH = 0.5
# unresolved -> fixed at this value (module docstring); the secant step for its bound
FIXABLE: dict[str, float] = {"tau": 0.0, "Ctl": 0.0, "Fc": 0.0, "K": 0.0, "F0": 0.0}
PROBE: dict[str, float] = {"tau": 1e-3, "Ctl": 4e-13, "Fc": 50.0, "K": 1000.0, "F0": 50.0}
MAX_REFITS = 2  # fix-and-refit rounds (each round fixes every parameter found unresolved)
TAU_GRID_S = (0.0, 0.5e-3, 1e-3, 2e-3, 3e-3, 4e-3, 5e-3, 7e-3, 10e-3)
DELAYS = (0, 1, 2, 3)  # whole periods of I/O dead time tried (a CAN rig's SYNC cycle: 1)
MIN_U_STD = 0.01  # [V] below this the command excited nothing: refused before fitting
V_S = 1e-3  # friction smoothing velocity [m/s] (PlantConfig's default), not fitted


class FitError(RuntimeError):
    """The data do not determine the model (the message says what and why)."""


@dataclass
class FitOptions:
    validation_share: float = 0.2  # the last part of the record, never fitted
    segment_s: float = 1.0
    burn_in_s: float = 0.05
    cutoff_hz: float = 80.0  # equation-error low-pass (zero phase)
    max_nfev: int = 100


@dataclass
class FitResult:
    params: dict[str, float]  # PARAMS, SI
    half_width: dict[str, float]  # 95 % interval half-widths
    derived: dict[str, dict[str, float]]  # beta_e, Ksv (value, half_width)
    Ps: float
    start: dict[str, float]  # the equation-error estimate
    fit: dict[str, float]  # 1 - NRMSE on the fitted part (closed-loop free run)
    validation: dict[str, float]  # 1 - NRMSE on the held-out part
    identifiable: dict[str, bool]
    correlation_max: dict[str, Any]
    nfev: int
    cost: float
    message: str
    geometry: dict[str, float] = field(default_factory=dict)
    delay_periods: int = 0  # I/O dead time found: commands act this many periods later
    validation_from: int = 0  # first sample of the held-out part
    validation_sim: dict[str, np.ndarray] = field(default_factory=dict)  # x, PL simulated
    # unresolved parameters, fixed at FIXABLE[k]: the 95 % bound the data allow and why
    fixed: dict[str, dict[str, Any]] = field(default_factory=dict)

    def interval(self, name: str) -> tuple[float, float]:
        v, h = self.params[name], self.half_width[name]
        return v - h, v + h


# --- helpers ---------------------------------------------------------------------
def _lowpass(sig: np.ndarray, fs: float, fc: float) -> np.ndarray:
    from scipy.signal import butter, sosfiltfilt

    sos = butter(4, min(fc, 0.4 * fs), fs=fs, output="sos")
    return sosfiltfilt(sos, sig)


def _lag(u: np.ndarray, tau: float, dt: float) -> np.ndarray:
    """u through the spool's first-order lag, exact for u held over each period."""
    if tau <= 0.0:
        return u.copy()
    from scipy.signal import lfilter

    a = math.exp(-dt / tau)
    return lfilter([1.0 - a], [1.0, -a], u, zi=[a * u[0]])[0]


def _nrmse_fit(meas: np.ndarray, sim: np.ndarray) -> float:
    """1 - ||meas - sim|| / ||meas - mean(meas)|| (1 = perfect; the goodness of fit of
    system identification toolboxes, as a fraction)."""
    den = float(np.linalg.norm(meas - meas.mean()))
    return 1.0 - float(np.linalg.norm(meas - sim)) / den if den > 0 else float("nan")


@dataclass
class _Data:
    dt: float
    x: np.ndarray
    PL: np.ndarray
    u: np.ndarray
    xs: np.ndarray  # smoothed
    vs: np.ndarray
    PLs: np.ndarray
    const: dict[str, float]
    delay: int = 0  # I/O dead time [periods]; u above is then the input acting on the plant


def _prepare(rec: Recording, nominal: HydraulicParams, opt: FitOptions) -> tuple[_Data, float]:
    if rec.lost:
        raise FitError(f"the recording lost {rec.lost} samples: refit needs a gap-free record")
    if rec.n < round(4.0 / rec.dt):
        raise FitError(f"only {rec.n * rec.dt:.2f} s recorded: at least 4 s are needed")
    fs = 1.0 / rec.dt
    x, PL, u = rec.x, rec.p1 - rec.p2, rec.u
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(PL)) and np.all(np.isfinite(u))):
        raise FitError("the recording holds non-finite samples")
    u_std = float(np.std(u))
    if u_std < MIN_U_STD:
        raise FitError(
            f"not identifiable from these data: the command's standard deviation is "
            f"{u_std:.3g} V (< {MIN_U_STD} V), the recording carries no excitation"
        )
    Ps = float(np.mean(rec.p1 + rec.p2))
    xs = _lowpass(x, fs, opt.cutoff_hz)
    const = {"A": nominal.A, "Ps": Ps, "v_s": V_S, "u_max": 10.0}
    d = _Data(rec.dt, x, PL, u, xs, np.gradient(xs, rec.dt), _lowpass(PL, fs, opt.cutoff_hz),
              const)  # fmt: skip
    return d, Ps


# --- 1. equation error -------------------------------------------------------------
def _delayed(u: np.ndarray, delay: int) -> np.ndarray:
    """The input acting on the plant when the rig applies each command `delay` periods
    after it was written (the valve at null before the first)."""
    return u if delay == 0 else np.concatenate([np.zeros(delay), u[:-delay]])


def equation_error(d: _Data, n_fit: int, opt: FitOptions) -> dict[str, float]:
    """Linear least squares on eq. (3) and eq. (4) (module docstring, step 1); the I/O
    dead time (whole periods) and tau from grids, the pair with the smallest residual."""
    dt, A, Ps = d.dt, d.const["A"], d.const["Ps"]
    edge = min(round(0.2 / dt), n_fit // 10)
    sl = slice(edge, n_fit - edge)
    v, PL = d.vs, d.PLs
    acc = np.gradient(v, dt)
    PLd = np.gradient(PL, dt)
    best: tuple[float, float, int, np.ndarray] | None = None
    for delay in DELAYS:
        u = _delayed(d.u, delay)
        # u[k] acts over [t_k, t_k+1]: at t_k the valve has seen the mean of u[k-1], u[k]
        uc = np.concatenate([[u[0]], 0.5 * (u[1:] + u[:-1])])
        uf = _lowpass(uc, 1.0 / dt, opt.cutoff_hz)
        for tau in TAU_GRID_S:
            s = _lag(uf, tau, dt)
            dp = np.where(s > 0.0, Ps - PL, Ps + PL)
            Phi = np.column_stack([s * np.sqrt(np.maximum(dp, 0.0)), -v, -PL])[sl]
            coef, *_ = np.linalg.lstsq(Phi, PLd[sl], rcond=None)
            res = float(np.sum((Phi @ coef - PLd[sl]) ** 2))
            if best is None or res < best[0]:
                best = (res, tau, delay, coef)
    assert best is not None
    _, tau, delay, (cKq, cA, cCtl) = best
    c = cA / A
    Phi = np.column_stack([acc, v, d.xs, np.tanh(v / V_S), np.ones_like(v)])[sl]
    (m, B, K, Fc, F0), *_ = np.linalg.lstsq(Phi, (PL * A)[sl], rcond=None)
    out = {"Kq": cKq / c, "c": c, "Ctl": cCtl / c, "m": m, "B": B, "K": K, "Fc": Fc,
           "F0": F0, "tau": tau, "delay": delay}  # fmt: skip
    return {k: float(v) for k, v in out.items()}


# --- 2. output error ---------------------------------------------------------------
def _scales(nom: HydraulicParams) -> np.ndarray:
    """Typical magnitudes: the fit works on theta / scale, all of order 1."""
    Kq = nom.Cd * nom.w * nom.Ksv / math.sqrt(nom.rho)
    return np.array([Kq, 4.0 * nom.beta_e / nom.Vt, nom.Ctl, nom.m, nom.B,
                     max(nom.K, 1000.0), 100.0, 100.0, 1e-3])  # fmt: skip


SX, SV = 1e-5, 1e-3  # scales of the segments' free start position [m] and velocity [m/s]


class _Segments:
    """The fit part cut into segments. Each starts from the smoothed measured state plus
    its own free start position and velocity offsets (multiple shooting: an error in a
    segment's start velocity integrates into its whole position trace, which would
    otherwise bias the model parameters); P_L and the spool start as measured."""

    def __init__(self, d: _Data, n_fit: int, opt: FitOptions) -> None:
        L = max(10, round(opt.segment_s / d.dt))
        self.burn = min(L // 2, round(opt.burn_in_s / d.dt))
        first = 1  # u[start - 1] is the spool's start
        starts = np.arange(first, n_fit - L + 1, L)
        if len(starts) < 3:
            raise FitError("the fit part is shorter than three segments")
        self.starts, self.L, self.G = starts, L, len(starts)
        idx = starts[:, None] + np.arange(L)[None, :]
        self.U = d.u[idx]
        self.Xm = d.x[idx][:, self.burn :]
        self.Pm = d.PL[idx][:, self.burn :]
        self.x0 = np.vstack([d.xs[starts], d.vs[starts], d.PLs[starts], d.u[starts - 1]])
        self.wx = 1.0 / max(float(np.std(self.Xm)), 1e-9)
        self.wp = 1.0 / max(float(np.std(self.Pm)), 1.0)
        self.d = d

    def residuals(self, theta: np.ndarray, dx0: np.ndarray, dv0: np.ndarray) -> np.ndarray:
        """(S, G, R) residuals of S parameter sets with start offsets dx0, dv0 (S, G)
        in units of SX, SV."""
        S = theta.shape[0]
        x0 = np.broadcast_to(self.x0[:, None, :], (4, S, self.G)).copy()
        x0[0] += dx0 * SX
        x0[1] += dv0 * SV
        X, PL = simulate(theta, self.U, x0, self.d.const, self.d.dt)
        rx = (X[:, :, self.burn :] - self.Xm) * self.wx
        rp = (PL[:, :, self.burn :] - self.Pm) * self.wp
        return np.concatenate([rx, rp], axis=2)


def output_error(
    d: _Data, n_fit: int, start: dict[str, float], nom: HydraulicParams, opt: FitOptions,
    fixed: dict[str, float] | None = None,
) -> tuple[np.ndarray, np.ndarray, Any, _Segments, np.ndarray]:
    """least_squares over z = (free theta / scale, dx0, dv0), the `fixed` parameters
    held at their values; the Jacobian by forward differences in one simulation: a set
    per free parameter, and one set each moving every segment's start at once (the
    segments are independent, so each segment's rows give that segment's own column).
    Returns (theta, scale, result, segments, indices of the free parameters)."""
    from scipy.optimize import least_squares

    seg = _Segments(d, n_fit, opt)
    G = seg.G
    sc = _scales(nom)
    start = {**start, **(fixed or {})}
    free = np.array([i for i, k in enumerate(PARAMS) if k not in (fixed or {})])
    F = len(free)
    lo_all = np.array([1e-3, 1e-3, 0.0, 1e-3, 0.0, 0.0, 0.0, -np.inf, 0.0])
    hi_all = np.array([np.inf] * 8 + [20.0])
    lo = np.concatenate([lo_all[free], np.full(2 * G, -np.inf)])
    hi = np.concatenate([hi_all[free], np.full(2 * G, np.inf)])
    th_all = np.array([start[k] for k in PARAMS]) / sc
    if not np.all(np.isfinite(th_all)):
        raise FitError(f"the equation-error start is not finite: {start}")
    th_all = np.clip(th_all, lo_all + 1e-6, np.minimum(hi_all - 1e-6, 1e6))
    th_all[[0, 1, 3]] = np.maximum(th_all[[0, 1, 3]], 0.05)  # a start at a bound cannot move
    for k, v in (fixed or {}).items():
        th_all[PARAMS.index(k)] = v / sc[PARAMS.index(k)]
    z0 = np.concatenate([th_all[free], np.zeros(2 * G)])
    h_ic = 1e-3
    last: dict[str, Any] = {}  # the residual at the last point: the Jacobian reuses it

    def split(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th = th_all.copy()
        th[free] = z[:F]
        return th, z[F : F + G], z[F + G :]

    def fun(z: np.ndarray) -> np.ndarray:
        th, ex, ev = split(z)
        r = seg.residuals((th * sc)[None, :], ex[None, :], ev[None, :])[0]
        last.update(key=z.tobytes(), r=r)
        return r.ravel()

    def jac(z: np.ndarray) -> np.ndarray:
        th, ex, ev = split(z)
        if last.get("key") != z.tobytes():
            fun(z)
        r0 = last["r"]  # (G, R)
        steps = 1e-6 * np.maximum(np.abs(th[free]), 1e-2)
        sets = np.tile(th, (F + 2, 1))
        sets[np.arange(F), free] += steps
        dx = np.tile(ex, (F + 2, 1))
        dv = np.tile(ev, (F + 2, 1))
        dx[F] += h_ic
        dv[F + 1] += h_ic
        R = seg.residuals(sets * sc, dx, dv)  # (F + 2, G, R)
        J = np.zeros((r0.size, F + 2 * G))
        J[:, :F] = ((R[:F] - r0).reshape(F, -1) / steps[:, None]).T
        Rr = R.shape[2]
        for g in range(G):
            rows = slice(g * Rr, (g + 1) * Rr)
            J[rows, F + g] = (R[F, g] - r0[g]) / h_ic
            J[rows, F + G + g] = (R[F + 1, g] - r0[g]) / h_ic
        return J

    res = least_squares(fun, z0, jac=jac, bounds=(lo, hi), method="trf", x_scale=1.0,
                        max_nfev=opt.max_nfev)  # fmt: skip
    theta, _, _ = split(res.x)
    return theta * sc, sc, res, seg, free


def _intervals(
    seg: _Segments, res: Any, sc: np.ndarray, theta: np.ndarray, free: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """95 % half-widths of every parameter (module docstring, step 3; inf for a free one
    the data do not depend on), the correlation matrix of the free ones, and for each
    fixed one the half-width of the interval it would have if freed: its column a
    secant PROBE away from the fixed value (module docstring)."""
    from scipy.stats import t as student

    F, G = len(free), seg.G
    fixed = [i for i in range(P) if i not in set(free.tolist())]
    J = res.jac  # (n_res, F + 2 G): free theta / scale, then the segments' start offsets
    r = res.fun
    if fixed:  # secant columns of the fixed parameters, after the free ones
        ex, ev = res.x[F : F + G], res.x[F + G :]
        sets = np.tile(theta, (len(fixed), 1))
        for j, i in enumerate(fixed):
            sets[j, i] += PROBE[PARAMS[i]]
        R = seg.residuals(sets, np.tile(ex, (len(fixed), 1)), np.tile(ev, (len(fixed), 1)))
        r0 = r.reshape(G, -1)
        cols = [((R[j] - r0) / (PROBE[PARAMS[i]] / sc[i])).ravel() for j, i in enumerate(fixed)]
        J = np.column_stack([J[:, :F], np.column_stack(cols), J[:, F:]])
    idx = np.concatenate([free, np.array(fixed, int)]).astype(int)  # theta index per column
    Pc = len(idx)
    n, Q = len(r), J.shape[1]
    d = np.sqrt(np.sum(J * J, axis=0))
    dead = d == 0.0  # the data do not depend on this column
    if np.any(dead[Pc:]):
        raise FitError("a segment's start does not change the residuals: not identifiable")
    keep = np.flatnonzero(~dead)
    Jk = J[:, keep]
    Jn = Jk / d[keep]
    cond = np.linalg.cond(Jn.T @ Jn)
    if not cond < 1e12:
        raise FitError(f"J'J is singular (condition {cond:.3g}): parameters not identifiable")
    JtJ = Jk.T @ Jk
    Hinv = np.linalg.inv(JtJ)
    s2 = float(r @ r) / max(1, n - Q)
    Qk = len(keep)
    Jg = Jk.reshape(G, -1, Qk)
    rg = r.reshape(G, -1)
    sg = np.einsum("gnq,gn->gq", Jg, rg)
    meat = sg.T @ sg * (G / max(1, G - 1))
    cov = Hinv @ meat @ Hinv
    var = np.maximum(np.diag(cov), s2 * np.diag(Hinv))
    tq = float(student.ppf(0.975, max(1, G - 1)))
    half = np.full(P, np.inf)
    for col, q in enumerate(keep):
        if q < Pc:
            half[idx[q]] = tq * math.sqrt(var[col]) * sc[idx[q]]
    nf = int(np.sum(keep < F))  # the free parameters with a column come first
    cf = cov[:nf, :nf]
    sd = np.sqrt(np.diag(cf))
    corr = np.zeros((P, P))
    fi = idx[keep[:nf]]
    corr[np.ix_(fi, fi)] = cf / np.outer(sd, sd)
    return half, corr, np.array(fixed, int)


# --- 4. validation -----------------------------------------------------------------
def free_run(
    theta: np.ndarray, rec: Recording, d: _Data, k0: int, k1: int
) -> tuple[dict[str, float], np.ndarray, np.ndarray]:
    """The model in closed loop with the sysid law over samples [k0, k1), from the
    smoothed measured state at k0: 1 - NRMSE of x, p1, p2, and the simulated x, P_L."""
    g = rec.design
    exc = excitation(g, rec.dt, k1)[None, k0:k1]
    x0 = np.array([[d.xs[k0]], [d.vs[k0]], [d.PLs[k0]], [d.u[max(0, k0 - 1)]]])
    fb = (g.kp, rec.ref[k0:k1], d.delay, d.u[k0 : k0 + d.delay])
    X, PL = simulate(theta[None, :], exc, x0, d.const, rec.dt, feedback=fb)
    Ps = d.const["Ps"]
    x_sim, pl_sim = X[0, 0], PL[0, 0]
    scores = {
        "x": _nrmse_fit(rec.x[k0:k1], x_sim),
        "p1": _nrmse_fit(rec.p1[k0:k1], 0.5 * (Ps + pl_sim)),
        "p2": _nrmse_fit(rec.p2[k0:k1], 0.5 * (Ps - pl_sim)),
    }
    return scores, x_sim, pl_sim


# --- the whole fit -------------------------------------------------------------------
def fit(rec: Recording, nominal: HydraulicParams, opt: FitOptions | None = None) -> FitResult:
    """Equation error -> output error -> intervals -> validation (module docstring)."""
    opt = opt or FitOptions()
    d, Ps = _prepare(rec, nominal, opt)
    n_fit = round(rec.n * (1.0 - opt.validation_share))
    start = equation_error(d, n_fit, opt)
    u_rec = d.u
    # The equation error confuses a period of dead time with a millisecond of spool lag;
    # the output error tells them apart: its fit for the delay found and one period less
    # (the lag taking the difference), the lower cost wins.
    best: tuple[Any, ...] | None = None
    d_ee = int(start.pop("delay"))
    for delay in sorted({d_ee, max(0, d_ee - 1)}):
        st = {**start, "tau": start["tau"] + (d_ee - delay) * rec.dt}
        d.delay, d.u = delay, _delayed(u_rec, delay)
        theta, sc, res, seg, free = output_error(d, n_fit, st, nominal, opt)
        if res.status > 0 and (best is None or res.cost < best[2].cost):
            best = (theta, sc, res, seg, free, delay)
    if best is None:
        raise FitError(f"the output-error fit did not converge: {res.message}")
    theta, sc, res, seg, free, d.delay = best
    d.u = _delayed(u_rec, d.delay)
    half, corr, _ = _intervals(seg, res, sc, theta, free)
    fixed: dict[str, dict[str, Any]] = {}
    for _ in range(MAX_REFITS):
        new = [k for k in FIXABLE if k not in fixed
               and not half[PARAMS.index(k)] <= MAX_REL_HALF_WIDTH * abs(theta[PARAMS.index(k)])]
        if not new:
            break
        for k in new:
            q = PARAMS.index(k)
            why = ("the data do not depend on it" if not math.isfinite(half[q]) else
                   f"{theta[q]:.4g} +- {half[q]:.3g}, wider than +-{MAX_REL_HALF_WIDTH:.0%}")
            fixed[k] = {"value": FIXABLE[k], "estimate": float(theta[q]), "reason": why}
        st = {**{k: float(v) for k, v in zip(PARAMS, theta, strict=True)},
              **{k: f["value"] for k, f in fixed.items()}}  # fmt: skip
        theta, sc, res, seg, free = output_error(
            d, n_fit, st, nominal, opt, {k: f["value"] for k, f in fixed.items()}
        )
        if res.status <= 0:
            raise FitError(f"the output-error fit did not converge: {res.message}")
        half, corr, _ = _intervals(seg, res, sc, theta, free)
    for k, f in fixed.items():
        # the 95 % bound: the fixed value plus the interval the data would give it
        f["bound"] = max(f["value"] + float(half[PARAMS.index(k)]), abs(f["estimate"]))
    params = {k: float(v) for k, v in zip(PARAMS, theta, strict=True)}
    hw = {k: float(v) for k, v in zip(PARAMS, half, strict=True)}
    ident = {k: bool(k not in fixed and hw[k] <= MAX_REL_HALF_WIDTH * abs(params[k]))
             for k in PARAMS}  # fmt: skip
    bad = [k for k in REQUIRED if not ident[k]]
    if bad:
        detail = ", ".join(f"{k} = {params[k]:.4g} +- {hw[k]:.3g}" for k in bad)
        raise FitError(
            f"not identifiable from these data: {detail} (95 % interval wider than "
            f"+-{MAX_REL_HALF_WIDTH:.0%}); raise the excitation amplitude or length"
        )
    c_off = np.abs(corr - np.diag(np.diag(corr)))
    i, j = np.unravel_index(int(np.argmax(c_off)), c_off.shape)
    fit_q, _, _ = free_run(theta, rec, d, 0, n_fit)
    val_q, x_val, pl_val = free_run(theta, rec, d, n_fit, rec.n)
    Vt = nominal.Vt
    cdw = nominal.Cd * nominal.w / math.sqrt(nominal.rho)
    derived = {
        "beta_e": {"value": params["c"] * Vt / 4.0, "half_width": hw["c"] * Vt / 4.0},
        "Ksv": {"value": params["Kq"] / cdw, "half_width": hw["Kq"] / cdw},
    }
    return FitResult(
        params=params,
        half_width=hw,
        derived=derived,
        Ps=Ps,
        start=start,
        fit=fit_q,
        validation=val_q,
        identifiable=ident,
        correlation_max={"pair": [PARAMS[i], PARAMS[j]], "r": float(corr[i, j])},
        nfev=int(res.nfev),
        cost=float(res.cost),
        message=str(res.message),
        geometry={
            "A": nominal.A, "Vt": Vt, "rho": nominal.rho, "Cd": nominal.Cd, "w": nominal.w,
            "v_s": V_S,
        },
        delay_periods=d.delay,
        validation_from=n_fit,
        validation_sim={"x": x_val, "PL": pl_val},
        fixed=fixed,
    )
