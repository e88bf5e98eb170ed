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


def make_rhs(p: PlantConfig, d: DisturbanceConfig) -> Rhs:
    """The right-hand side f(t, y, v, PL, xv, u) -> (y', v', PL', xv') with every
    parameter bound once; both `derivatives` and `Plant.step` use it, so the RK4 test
    against solve_ivp checks the very code the plant runs."""
    m_inv = 1.0 / p.m
    A, K, B = p.A, p.K, p.B
    c_p = 4.0 * p.beta_e / p.Vt  # eq. (3) gain 4 beta_e / Vt
    Ctl, Ps = p.Ctl, p.Ps
    kq = p.Cd * p.w / math.sqrt(p.rho)  # QL = kq xv sqrt(dP)
    Ksv, umax = p.Ksv, p.u_max
    tau = p.tau_v
    inv_tau = 1.0 / tau if tau > 0.0 else 0.0
    Fc, inv_vs = p.Fc, 1.0 / p.v_s
    y_lo, y_hi, k_st, c_st = p.y_min, p.y_max, p.k_stop, p.c_stop
    F0, Fa, wF, ph = d.F0, d.F_amp, 2.0 * math.pi * d.F_freq, d.F_phase
    steps = tuple(sorted((s.t, s.dF) for s in d.steps))
    sqrt, tanh, sin = math.sqrt, math.tanh, math.sin

    def rhs(
        t: float, y: float, v: float, PL: float, xv: float, u: float
    ) -> tuple[float, float, float, float]:
        u = umax if u > umax else (-umax if u < -umax else u)
        if tau > 0.0:
            dxv = (Ksv * u - xv) * inv_tau
        else:
            xv, dxv = Ksv * u, 0.0  # eq. (1): the spool follows u at once
        if xv > 0.0:
            dp = Ps - PL
        elif xv < 0.0:
            dp = Ps + PL
        else:
            dp = 0.0
        QL = kq * xv * sqrt(dp) if dp > 0.0 else 0.0  # eq. (2)
        dPL = c_p * (QL - A * v - Ctl * PL)  # eq. (3)
        F = PL * A - K * y - B * v - F0  # eq. (4); F_L(t) inlined as in make_load_force
        if Fa:
            F -= Fa * sin(wF * t + ph)
        for ts, dF in steps:
            if t < ts:
                break
            F -= dF
        if Fc:
            F -= Fc * tanh(v * inv_vs)
        if y > y_hi:
            Fs = k_st * (y - y_hi) + c_st * v
            if Fs > 0.0:
                F -= Fs
        elif y < y_lo:
            Fs = k_st * (y_lo - y) - c_st * v
            if Fs > 0.0:
                F += Fs
        return v, F * m_inv, dPL, dxv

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
        self._rhs = make_rhs(params, self.disturbance)
        self.load_force = make_load_force(self.disturbance)
        self._n = params.substeps
        self._Ps = params.Ps
        self._static_valve = params.tau_v <= 0.0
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
        self._rng = np.random.default_rng([self.seed, self.sensor.seed])
        self._noise: list[float] = []
        self._ni = 0

    def _gauss(self) -> float:
        """Next standard normal sample, drawn in blocks (a numpy call per 4096 samples
        instead of a Python-level gauss() per sample)."""
        i = self._ni
        if i >= len(self._noise):
            self._noise = self._rng.standard_normal(4096).tolist()
            i = 0
        self._ni = i + 1
        return self._noise[i]

    def step(self, u: float, dt: float) -> None:
        """Advance dt seconds with valve input u held (RK4, `substeps` equal steps)."""
        rhs, p_max = self._rhs, self._Ps
        t, y, v, PL, xv = self.t, self.y, self.v, self.PL, self.xv
        n = self._n
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        for _ in range(n):
            a1, b1, c1, d1 = rhs(t, y, v, PL, xv, u)
            th = t + h2
            a2, b2, c2, d2 = rhs(th, y + h2 * a1, v + h2 * b1, PL + h2 * c1, xv + h2 * d1, u)
            a3, b3, c3, d3 = rhs(th, y + h2 * a2, v + h2 * b2, PL + h2 * c2, xv + h2 * d2, u)
            t += h
            a4, b4, c4, d4 = rhs(t, y + h * a3, v + h * b3, PL + h * c3, xv + h * d3, u)
            y += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            v += h6 * (b1 + 2.0 * (b2 + b3) + b4)
            PL += h6 * (c1 + 2.0 * (c2 + c3) + c4)
            xv += h6 * (d1 + 2.0 * (d2 + d3) + d4)
            if PL > p_max:  # noqa: SIM300 (PL is the paper's name, not a constant)
                PL = p_max
            elif PL < -p_max:  # noqa: SIM300
                PL = -p_max
        if self._static_valve:
            p = self.params
            uu = p.u_max if u > p.u_max else (-p.u_max if u < -p.u_max else u)
            xv = p.Ksv * uu
        self.t, self.y, self.v, self.PL, self.xv, self.u = t, y, v, PL, xv, u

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
        g = self._gauss
        Ps = self._Ps
        x = self.y
        if self._sx:
            x += self._sx * g()
        if self._qx:
            x = round(x / self._qx) * self._qx
        p1 = 0.5 * (Ps + self.PL)
        p2 = Ps - p1
        if self._sp:
            p1 += self._sp * g()
            p2 += self._sp * g()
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
            out.force = f + self._sf * g() if self._sf else f
        else:
            out.force = math.nan
        out.fresh = True
        out.status = 0
        self.seq += 1
