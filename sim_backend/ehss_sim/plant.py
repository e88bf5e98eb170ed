"""The simulated valve-controlled cylinder: the paper's eq. (1)-(5), completed with what a
real rig has, integrated with fixed-step RK4.

States (SI): y [m], v = dy/dt [m/s], PL = P1 - P2 [Pa], xv = spool position [m].

    xv' = (Ksv u - xv) / tau_v            first-order spool lag (tau_v = 0: eq. (1))
    QL  = Cd w xv sqrt(max(Ps - sign(xv) PL, 0) / rho)               eq. (2)
    PL' = 4 beta_e / Vt (QL - A v - Ctl PL)                          eq. (3)
    m v' = PL A - K y - B v - Fc tanh(v / v_s) - F_L(t) + F_stop     eq. (4)

Return pressure is 0 and valve and cylinder are symmetric, so the chamber pressures are
P1 = (Ps + PL) / 2 and P2 = (Ps - PL) / 2 (each clipped to [0, Ps]); PL itself is kept in
[-Ps, Ps] after every substep. End stops are a stiff spring-damper that only pushes.
The paper's printed sqrt((Ps - sign(u) x3) / (rho A)) in eq. (5) mixes force and
pressure; with x3 = PL A the consistent form is sqrt((Ps - sign(u) x3 / A) / rho).

The physics (load force, eq. (2)-(4) forces, the RK4 period, the sensors) are kernels on
a flat float64 constant vector (`plant_constants`, PC_* layout) compiled by numba where
installed (ehss_rt.jit): `Plant` (the simulated rig, the CAN emulator, `run_case`) and
the compiled batch (ehss_sim.batch) call the same functions.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from ehss_rt.jit import COMPILED, njit
from ehss_rt.rig import Measurement
from ehss_rt.scenario import DisturbanceConfig, PlantConfig, SensorConfig

Rhs = Callable[[float, float, float, float, float, float], tuple[float, float, float, float]]

# constant-vector layout of `plant_constants`
(PC_MINV, PC_A, PC_K, PC_B, PC_CP, PC_CTL, PC_PS, PC_KQ, PC_FC, PC_IVS, PC_YLO, PC_YHI,
 PC_KST, PC_CST, PC_KSV, PC_UMAX, PC_LAG, PC_ITAU, PC_NSUB, PC_F0, PC_FA, PC_WF, PC_PH,
 PC_SX, PC_QX, PC_SP, PC_QP, N_PC) = range(28)  # fmt: skip


def plant_constants(
    p: PlantConfig, d: DisturbanceConfig, s: SensorConfig | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(constants, load-step times, load-step sizes) for the kernels below."""
    s = s or SensorConfig()
    lag = p.tau_v > 0.0
    c = (
        1.0 / p.m, p.A, p.K, p.B, 4.0 * p.beta_e / p.Vt, p.Ctl, p.Ps,
        p.Cd * p.w / math.sqrt(p.rho), p.Fc, 1.0 / p.v_s, p.y_min, p.y_max, p.k_stop,
        p.c_stop, p.Ksv, p.u_max, 1.0 if lag else 0.0, 1.0 / p.tau_v if lag else 0.0,
        float(p.substeps), d.F0, d.F_amp, 2.0 * math.pi * d.F_freq, d.F_phase,
        s.x_noise_std, s.x_quant, s.p_noise_std, s.p_quant,
    )  # fmt: skip
    assert len(c) == N_PC
    steps = sorted((st.t, st.dF) for st in d.steps)
    ts = np.array([t for t, _ in steps], dtype=np.float64)
    dF = np.array([f for _, f in steps], dtype=np.float64)
    return np.array(c, dtype=np.float64), ts, dF


@njit("float64(float64[::1], float64[::1], float64[::1], float64)")
def load_force_k(c: np.ndarray, ts: np.ndarray, dF: np.ndarray, t: float) -> float:
    """F_L(t) = F0 + F_amp sin(2 pi F_freq t + F_phase) + steps (see DisturbanceConfig)."""
    Fa = c[PC_FA]
    F = c[PC_F0] + Fa * math.sin(c[PC_WF] * t + c[PC_PH]) if Fa != 0.0 else c[PC_F0]
    for j in range(len(ts)):
        if t < ts[j]:
            break
        F += dF[j]
    return F


@njit("UniTuple(float64, 2)(float64[::1], float64, float64, float64, float64, float64)")
def force_k(c: np.ndarray, y: float, v: float, PL: float, xe: float, FL: float
            ) -> tuple[float, float]:  # fmt: skip
    """eq. (2)-(4): (v', PL') for spool position xe and load force FL."""
    Ps = c[PC_PS]
    dp = Ps - PL if xe > 0.0 else Ps + PL  # sign(x_v); QL = 0 anyway at xe = 0
    QL = c[PC_KQ] * xe * math.sqrt(dp) if dp > 0.0 else 0.0  # eq. (2), no flow against P > Ps
    F = PL * c[PC_A] - c[PC_K] * y - c[PC_B] * v - FL  # eq. (4)
    if c[PC_FC] != 0.0:
        F -= c[PC_FC] * math.tanh(v * c[PC_IVS])
    if y > c[PC_YHI]:  # end stops: a stiff spring-damper that only pushes
        Fs = c[PC_KST] * (y - c[PC_YHI]) + c[PC_CST] * v
        if Fs > 0.0:
            F -= Fs
    elif y < c[PC_YLO]:
        Fs = c[PC_KST] * (c[PC_YLO] - y) - c[PC_CST] * v
        if Fs > 0.0:
            F += Fs
    return F * c[PC_MINV], c[PC_CP] * (QL - c[PC_A] * v - c[PC_CTL] * PL)  # eq. (4), (3)


@njit("UniTuple(float64, 5)(float64[::1], float64[::1], float64[::1], float64, float64, "
      "float64, float64, float64, float64, float64)")  # fmt: skip
def plant_step_k(
    c: np.ndarray, ts: np.ndarray, dF: np.ndarray,
    t: float, y: float, v: float, PL: float, xv: float, u: float, dt: float,
) -> tuple[float, float, float, float, float]:  # fmt: skip
    """dt seconds with valve input u held (NaN treated as null, |u| <= u_max): classic
    RK4 in `substeps` equal steps on (y, v, PL, xv); a spool lag shorter than half a
    substep (linear, input held) is solved exactly at the stage times instead, where
    explicit RK4 would be unstable; PL kept in [-Ps, Ps].
    Returns (t, y, v, PL, xv)."""
    p_max = c[PC_PS]
    umax = c[PC_UMAX]
    if u != u:  # NaN: a valve has no such input; treat it as null, never poison the state
        u = 0.0
    u = umax if u > umax else (-umax if u < -umax else u)
    xc = c[PC_KSV] * u  # commanded spool position, eq. (1)
    lag = c[PC_LAG] != 0.0
    inv_tau = c[PC_ITAU]
    n = int(c[PC_NSUB])
    h = dt / n
    h2 = 0.5 * h
    h6 = h / 6.0
    # a spool much faster than the substep (h > 2 tau_v; explicit RK4 is unstable beyond
    # h = 2.8 tau_v) is solved exactly over the stages: its decay over h/2 and h
    stiff = lag and h * inv_tau > 2.0
    q2 = math.exp(-h2 * inv_tau) if stiff else 0.0
    q1 = q2 * q2
    F4 = load_force_k(c, ts, dF, t)
    for _ in range(n):
        F1 = F4
        F2 = load_force_k(c, ts, dF, t + h2)
        F4 = load_force_k(c, ts, dF, t + h)
        if stiff:  # spool: x' = (xc - x) / tau with xc held, exact at the stage times
            x1 = xv
            x2 = x3 = xc + (xv - xc) * q2
            x4 = xv = xc + (xv - xc) * q1
        elif lag:  # spool: x' = (xc - x) / tau, classic RK4 stage by stage
            x1 = xv
            d1 = (xc - x1) * inv_tau
            x2 = xv + h2 * d1
            d2 = (xc - x2) * inv_tau
            x3 = xv + h2 * d2
            d3 = (xc - x3) * inv_tau
            x4 = xv + h * d3
            d4 = (xc - x4) * inv_tau
            xv += h6 * (d1 + 2.0 * (d2 + d3) + d4)
        else:
            x1 = x2 = x3 = x4 = xv = xc
        b1, c1 = force_k(c, y, v, PL, x1, F1)
        a2 = v + h2 * b1
        b2, c2 = force_k(c, y + h2 * v, a2, PL + h2 * c1, x2, F2)
        a3 = v + h2 * b2
        b3, c3 = force_k(c, y + h2 * a2, a3, PL + h2 * c2, x3, F2)
        a4 = v + h * b3
        b4, c4 = force_k(c, y + h * a3, a4, PL + h * c3, x4, F4)
        y += h6 * (v + 2.0 * (a2 + a3) + a4)
        v += h6 * (b1 + 2.0 * (b2 + b3) + b4)
        PL += h6 * (c1 + 2.0 * (c2 + c3) + c4)
        t += h
        if PL > p_max:  # noqa: SIM300 (PL is the paper's name, not a constant)
            PL = p_max
        elif PL < -p_max:  # noqa: SIM300
            PL = -p_max
    return t, y, v, PL, xv


@njit("UniTuple(float64, 3)(float64[::1], float64, float64, float64, float64, float64)")
def sense_k(c: np.ndarray, y: float, PL: float, n0: float, n1: float, n2: float
            ) -> tuple[float, float, float]:  # fmt: skip
    """(x, p1, p2) as the transducers report them: true value + std x standard normal
    n_i, quantised (round half to even, as Python's round), pressures in [0, Ps]."""
    Ps = c[PC_PS]
    x = y
    if c[PC_SX] != 0.0:
        x += c[PC_SX] * n0
    q = c[PC_QX]
    if q != 0.0:
        x = np.rint(x / q) * q
    p1 = 0.5 * (Ps + PL)
    p2 = Ps - p1
    sp = c[PC_SP]
    if sp != 0.0:
        p1 += sp * n1
        p2 += sp * n2
    q = c[PC_QP]
    if q != 0.0:
        p1 = np.rint(p1 / q) * q
        p2 = np.rint(p2 / q) * q
    p1 = Ps if p1 > Ps else (0.0 if p1 < 0.0 else p1)
    p2 = Ps if p2 > Ps else (0.0 if p2 < 0.0 else p2)
    return x, p1, p2


def make_load_force(d: DisturbanceConfig) -> Callable[[float], float]:
    """F_L(t) = F0 + F_amp sin(2 pi F_freq t + F_phase) + steps (see DisturbanceConfig)."""
    c, ts, dF = plant_constants(PlantConfig(), d)
    return lambda t: load_force_k(c, ts, dF, float(t))


def make_force_rhs(p: PlantConfig) -> Callable[..., tuple[float, float]]:
    """The physics of eq. (2)-(4) with every parameter bound once:
    f(y, v, PL, xe, FL) -> (v', PL') for spool position xe and load force FL.
    `make_rhs` (for `derivatives`) and `Plant.step` (through `plant_step_k`) both run
    `force_k`, so the RK4 test against solve_ivp checks the very formulas the plant runs."""
    c, _, _ = plant_constants(p, DisturbanceConfig())

    def f(y: float, v: float, PL: float, xe: float, FL: float) -> tuple[float, float]:
        return force_k(c, y, v, PL, xe, FL)

    return f


def make_rhs(p: PlantConfig, d: DisturbanceConfig) -> Rhs:
    """The full right-hand side f(t, y, v, PL, xv, u) -> (y', v', PL', xv') (valve input
    clipped to |u| <= u_max, spool lag, load force F_L(t))."""
    f = make_force_rhs(p)
    F_L = make_load_force(d)
    Ksv, umax, tau = p.Ksv, p.u_max, p.tau_v

    def rhs(
        t: float, y: float, v: float, PL: float, xv: float, u: float
    ) -> tuple[float, float, float, float]:
        u = umax if u > umax else (-umax if u < -umax else u)
        if tau > 0.0:
            dxv = (Ksv * u - xv) / tau  # first-order spool lag
        else:
            xv, dxv = Ksv * u, 0.0  # eq. (1): the spool follows u at once
        dv, dPL = f(y, v, PL, xv, F_L(t))
        return v, dv, dPL, dxv

    return rhs


def derivatives(
    t: float,
    state: Sequence[float],
    u: float,
    params: PlantConfig,
    disturbance: DisturbanceConfig | None = None,
) -> tuple[float, float, float, float]:
    """Pure d/dt of state = (y, v, PL, xv) at time t with valve input u (slow: builds
    the bound right-hand side each call; for tests and analysis)."""
    rhs = make_rhs(params, disturbance or DisturbanceConfig())
    y, v, PL, xv = state
    return rhs(t, y, v, PL, xv, u)


class Plant:
    """One simulated cylinder. `step(u, dt)` integrates dt seconds with u held;
    `measure(out)` samples the sensors into a Measurement in place."""

    def __init__(
        self,
        params: PlantConfig,
        disturbance: DisturbanceConfig | None = None,
        sensor: SensorConfig | None = None,
        seed: int = 0,
    ) -> None:
        self.params = params
        self.disturbance = disturbance or DisturbanceConfig()
        self.sensor = sensor or SensorConfig()
        self.seed = seed
        c, ts, dF = plant_constants(params, self.disturbance, self.sensor)
        # the compiled kernels take the arrays; their Python source (no numba, or
        # EHSS_RT_NO_JIT, e.g. in the vcan VM) runs ~5x faster on lists (no numpy scalars)
        arrays: tuple[Any, Any, Any] = (c, ts, dF)
        self._c, self._ts, self._dF = arrays if COMPILED else tuple(a.tolist() for a in arrays)
        self.load_force = make_load_force(self.disturbance)
        self._Ps = params.Ps
        s = self.sensor
        self._umax = params.u_max
        self._sf, self._cell = s.f_noise_std, s.load_cell
        self.reset()

    def reset(self, y0: float = 0.0) -> None:
        """At rest at y0, PL balancing the static load (K y0 + F_L(0)), valve at null,
        noise generator re-seeded (a reset run repeats exactly)."""
        p = self.params
        self.t = 0.0
        self.y = y0
        self.v = 0.0
        PL = (p.K * y0 + self.load_force(0.0)) / p.A
        self.PL = max(-p.Ps, min(p.Ps, PL))
        self.xv = 0.0
        self.u = 0.0
        self.seq = 0
        self._rng = np.random.default_rng([self.seed, self.sensor.seed])
        self._noise: list[float] = []
        self._ni = 0

    def step(self, u: float, dt: float) -> None:
        """Advance dt seconds with valve input u held (`plant_step_k`: RK4 in
        `substeps` equal steps on (y, v, PL, xv)); NaN is taken as null."""
        um = self._umax
        u = 0.0 if u != u else (um if u > um else (-um if u < -um else u))
        self.t, self.y, self.v, self.PL, self.xv = plant_step_k(
            self._c, self._ts, self._dF, self.t, self.y, self.v, self.PL, self.xv, u, dt
        )
        self.u = u

    # --- sensors ------------------------------------------------------------------
    @property
    def p1(self) -> float:
        """True chamber pressure P1 = (Ps + PL) / 2, in [0, Ps]."""
        return min(self._Ps, max(0.0, 0.5 * (self._Ps + self.PL)))

    @property
    def p2(self) -> float:
        """True chamber pressure P2 = (Ps - PL) / 2, in [0, Ps]."""
        return min(self._Ps, max(0.0, 0.5 * (self._Ps - self.PL)))

    def measure(self, out: Measurement) -> None:
        """Fill `out` (t, seq, x, p1, p2, force) as the transducers would report now:
        true value + Gaussian noise, quantised, pressures clipped to [0, Ps]."""
        # four standard normal samples per call (x, p1, p2, force), from the block buffer
        i = self._ni
        nz = self._noise
        if i + 4 > len(nz):
            nz = self._noise = self._rng.standard_normal(4096).tolist()
            i = 0
        self._ni = i + 4
        out.x, out.p1, out.p2 = sense_k(self._c, self.y, self.PL, nz[i], nz[i + 1], nz[i + 2])
        out.t = self.t
        out.seq = self.seq
        if self._cell:
            f = self.load_force(self.t)
            out.force = f + self._sf * nz[i + 3] if self._sf else f
        else:
            out.force = math.nan
        out.fresh = True
        out.status = 0
        self.seq += 1
