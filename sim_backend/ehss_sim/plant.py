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

Plain Python floats throughout: the CAN emulator and the 1 kHz simulated rig step this
in real time, and the offline comparison steps it hundreds of thousands of times.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from ehss_rt.rig import Measurement
from ehss_rt.scenario import DisturbanceConfig, PlantConfig, SensorConfig

Rhs = Callable[[float, float, float, float, float, float], tuple[float, float, float, float]]


def make_load_force(d: DisturbanceConfig) -> Callable[[float], float]:
    """F_L(t) = F0 + F_amp sin(2 pi F_freq t + F_phase) + steps (see DisturbanceConfig)."""
    F0, Fa, ph = d.F0, d.F_amp, d.F_phase
    wF = 2.0 * math.pi * d.F_freq
    steps = sorted((s.t, s.dF) for s in d.steps)
    sin = math.sin

    if Fa == 0.0 and not steps:
        return lambda t: F0

    def load_force(t: float) -> float:
        F = F0 + Fa * sin(wF * t + ph) if Fa else F0
        for ts, dF in steps:
            if t < ts:
                break
            F += dF
        return F

    return load_force


def make_force_rhs(p: PlantConfig) -> Callable[..., tuple[float, float]]:
    """The physics of eq. (2)-(4) with every parameter bound once:
    f(y, v, PL, xe, FL) -> (v', PL') for spool position xe and load force FL.
    `make_rhs` (for `derivatives`) and `Plant.step` both call it, so the RK4 test against
    solve_ivp checks the very formulas the plant runs."""
    m_inv = 1.0 / p.m
    A, K, B = p.A, p.K, p.B
    c_p = 4.0 * p.beta_e / p.Vt  # eq. (3) gain 4 beta_e / Vt
    Ctl, Ps = p.Ctl, p.Ps
    kq = p.Cd * p.w / math.sqrt(p.rho)  # QL = kq xv sqrt(dP)
    Fc, inv_vs = p.Fc, 1.0 / p.v_s
    y_lo, y_hi, k_st, c_st = p.y_min, p.y_max, p.k_stop, p.c_stop
    sqrt, tanh = math.sqrt, math.tanh

    def f(y: float, v: float, PL: float, xe: float, FL: float) -> tuple[float, float]:
        dp = Ps - PL if xe > 0.0 else Ps + PL  # sign(x_v); QL = 0 anyway at xe = 0
        QL = kq * xe * sqrt(dp) if dp > 0.0 else 0.0  # eq. (2), no flow against P > Ps
        F = PL * A - K * y - B * v - FL  # eq. (4)
        if Fc:
            F -= Fc * tanh(v * inv_vs)
        if y > y_hi:  # end stops: a stiff spring-damper that only pushes
            Fs = k_st * (y - y_hi) + c_st * v
            if Fs > 0.0:
                F -= Fs
        elif y < y_lo:
            Fs = k_st * (y_lo - y) - c_st * v
            if Fs > 0.0:
                F += Fs
        return F * m_inv, c_p * (QL - A * v - Ctl * PL)  # eq. (4), eq. (3)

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
        self._f = make_force_rhs(params)
        self.load_force = make_load_force(self.disturbance)
        self._n = params.substeps
        self._Ps = params.Ps
        self._umax, self._Ksv = params.u_max, params.Ksv
        self._lag = params.tau_v > 0.0
        self._inv_tau = 1.0 / params.tau_v if self._lag else 0.0
        s = self.sensor
        self._sx, self._qx = s.x_noise_std, s.x_quant
        self._sp, self._qp = s.p_noise_std, s.p_quant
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
        self._FL_t, self._FL_now = 0.0, self.load_force(0.0)
        self._rng = np.random.default_rng([self.seed, self.sensor.seed])
        self._noise: list[float] = []
        self._ni = 0

    def step(self, u: float, dt: float) -> None:
        """Advance dt seconds with valve input u held: classic RK4 in `substeps` equal
        steps on (y, v, PL, xv), unrolled (it is the hot path of every simulation)."""
        f, F_L, p_max = self._f, self.load_force, self._Ps
        umax = self._umax
        if u != u:  # NaN: a valve has no such input; treat it as null, never poison the state
            u = 0.0
        u = umax if u > umax else (-umax if u < -umax else u)
        xc = self._Ksv * u  # commanded spool position, eq. (1)
        lag, inv_tau = self._lag, self._inv_tau
        t, y, v, PL, xv = self.t, self.y, self.v, self.PL, self.xv
        n = self._n
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        F4 = self._FL_now if t == self._FL_t else F_L(t)  # F_L(t) from the last step
        for _ in range(n):
            F1, F2, F4 = F4, F_L(t + h2), F_L(t + h)
            if lag:  # spool: x' = (xc - x) / tau, stage by stage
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
            b1, c1 = f(y, v, PL, x1, F1)
            a2 = v + h2 * b1
            b2, c2 = f(y + h2 * v, a2, PL + h2 * c1, x2, F2)
            a3 = v + h2 * b2
            b3, c3 = f(y + h2 * a2, a3, PL + h2 * c2, x3, F2)
            a4 = v + h * b3
            b4, c4 = f(y + h * a3, a4, PL + h * c3, x4, F4)
            y += h6 * (v + 2.0 * (a2 + a3) + a4)
            v += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            PL += h6 * (c1 + 2.0 * (c2 + c3) + c4)
            t += h
            if PL > p_max:  # noqa: SIM300 (PL is the paper's name, not a constant)
                PL = p_max
            elif PL < -p_max:  # noqa: SIM300
                PL = -p_max
        self.t, self.y, self.v, self.PL, self.xv, self.u = t, y, v, PL, xv, u
        self._FL_t, self._FL_now = t, F4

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
        Ps = self._Ps
        x = self.y
        if self._sx:
            x += self._sx * nz[i]
        if self._qx:
            x = round(x / self._qx) * self._qx
        p1 = 0.5 * (Ps + self.PL)
        p2 = Ps - p1
        sp = self._sp
        if sp:
            p1 += sp * nz[i + 1]
            p2 += sp * nz[i + 2]
        if self._qp:
            q = self._qp
            p1 = round(p1 / q) * q
            p2 = round(p2 / q) * q
        out.t = self.t
        out.seq = self.seq
        out.x = x
        out.p1 = Ps if p1 > Ps else (0.0 if p1 < 0.0 else p1)
        out.p2 = Ps if p2 > Ps else (0.0 if p2 < 0.0 else p2)
        if self._cell:
            f = self.load_force(self.t)
            out.force = f + self._sf * nz[i + 3] if self._sf else f
        else:
            out.force = math.nan
        out.fresh = True
        out.status = 0
        self.seq += 1
