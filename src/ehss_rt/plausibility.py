"""Frozen position sensor: does the measured motion agree with what the valve opening and
the chamber pressures imply?

A position sensor can freeze while its frames keep coming with an advancing counter
(a stuck encoder read-out, a gateway repeating its last value): every freshness check
passes. Flow continuity says where the piston must have gone. Paper eq. (2)-(3), with
the nominal model and the valve command written u (Ksv u = x_v, eq. (1)):

    Q_L = Cd w Ksv u sqrt((Ps - sign(u) P_L) / rho)                     eq. (2)
    A x2 = Q_L - Ctl P_L - Vt / (4 beta_e) dP_L/dt                      eq. (3)

so over one period the piston moves, by the model,

    dx_pred = dt (Q_L - Ctl P_L) / A - Vt / (4 beta_e A) (P_L,k - P_L,k-1)

with Ksv u seen through the spool's first-order lag `spool_tau_s` (a valve's datasheet
bandwidth; a chattering command makes no net flow through a lagging spool, though the
sign-dependent root of eq. (2) would say so). The lag is itself uncertain, and under a
chattering command the net flow depends on it (a 3 ms model of an ideal spool implied
0.16 mm where the piston moved 0.02 mm: a false trip at a trajectory's end), so the
flow is summed twice, through the lag and with none, and the smaller implication wins.
The compressibility term makes a piston against a stop, where the flow only raises the
pressure, predict no motion.

Robust to the model: beta_e and Ctl are seldom known better than a factor (the
uncertain scenario has beta_e -40 %, Ctl +100 %), and with the valve wide open against
a 12 MPa pressure swing the compressibility term alone is a millimetre. Over a sliding
window of N periods the prediction is therefore the SMALLEST motion any beta_e in
[beta_e / f, beta_e f] and Ctl in [Ctl / f, Ctl f] allows (f = `model_factor`): with
F = sum of the valve-flow term, L = sum of the leakage term, D = P_L,k - P_L,k-N,

    S_pred = min |F - l L - c D| over l in [1/f, f] x leakage, c in [1/f, f] x compress.,
             and over F of the lagged and of the ideal spool

(linear in l and c: the minimum sits on a corner of the box, or is 0 when the corners
differ in sign). The measured path length sum|dx_meas| (not the net displacement: a
sensor that reports motion of any kind is not frozen, and noise only adds to it) must
be at least `ratio` of S_pred whenever S_pred > `min_motion_m`. A frozen sensor gives
sum|dx_meas| -> 0 while the valve keeps moving the piston: it trips after about
(1 - ratio) N periods of motion.

A frozen value is also seen sooner, without waiting for a window: while the measured x
repeats exactly (dx_meas = 0, at least MIN_RUN periods in a row), the same smallest
implied motion is summed over the run since the last change, and the check trips once it
exceeds `min_motion_m` (measured 0 against an implied 0.15 mm: at 40 mm/s that is 4
periods). A healthy sensor repeats its value only while the piston moves less than one
quantum, and its noise changes it every period. README "Frozen position sensor" has the
measured margin over the compare suite.
"""

from __future__ import annotations

import math

from ehss_rt.model import HydraulicParams

MIN_RUN = 3  # exact repeats of x in a row before the run check may trip (a repeated frame)


class MotionPlausibility:
    """Sliding-window check of measured path vs flow-implied displacement (module doc).
    Loop thread only; O(1) per period, no allocation."""

    def __init__(
        self,
        p: HydraulicParams,
        dt: float,
        window: int,
        min_motion_m: float,
        ratio: float,
        spool_tau_s: float = 0.0,
        model_factor: float = 1.0,
    ) -> None:
        self.n = n = max(2, window)
        self.min_motion = min_motion_m
        self.ratio = ratio
        self._kq = dt * p.Cd * p.w * p.Ksv / math.sqrt(p.rho) / p.A  # dt Q_L / (A u sqrt dP)
        kl = dt * p.Ctl / p.A  # leakage displacement per period per Pa
        kc = p.Vt / (4.0 * p.beta_e * p.A)  # compressibility [m/Pa], eq. (3)
        f = max(1.0, model_factor)
        self._l = (kl / f, kl * f)
        self._c = (kc / f, kc * f)
        self._l0, self._l1 = self._l  # l0 <= l1, both >= 0
        self._c0, self._c1 = self._c
        self._Ps = p.Ps
        # the spool follows the command with a lag: x_v' = (Ksv u - x_v) / tau (Euler)
        self._a = dt / (spool_tau_s + dt)
        self._flow = [0.0] * n  # per-period valve-flow displacement, lagged spool [m]
        self._flow0 = [0.0] * n  # the same through an ideal spool (no lag) [m]
        self._leak = [0.0] * n  # per-period P_L (times kl gives the leakage) [Pa]
        self._pl_hist = [0.0] * n  # P_L of the samples in the window [Pa]
        self._path = [0.0] * n  # per-period |dx_meas| [m]
        # the largest implied motion of a disagreeing window so far [m]: how close the
        # check came to tripping (min_motion_m must stay above it on healthy runs)
        self.closest = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the window (after a bad sample, a state change, a reset)."""
        self._filled = 0
        self._i = 0
        self._F = self._F0 = self._L = self._P = 0.0
        self._x = self._pl = math.nan
        self._uf = 0.0
        for j in range(self.n):
            self._flow[j] = self._flow0[j] = self._leak[j] = self._pl_hist[j] = 0.0
            self._path[j] = 0.0
        self.last_pred = self.last_meas = 0.0
        self.last_n = self.n  # periods the last verdict was taken over
        self._run = 0  # periods in a row with x exactly repeated
        self._rF = self._rF0 = self._rL = 0.0  # the run's sums (flows, leakage)
        self._rpl0 = math.nan  # P_L of the last sample that moved

    def implied(self, F: float, L: float, D: float) -> float:
        """min |F - l L - c D| over the parameter box (module doc). Closed form: with
        l, c >= 0 the smallest of the four corners takes the larger l where L > 0 (the
        larger c where D > 0), the largest the other two; the same products as on the
        corners, so the same floats as evaluating all four."""
        if L > 0.0:
            l_lo, l_hi = self._l1, self._l0
        else:
            l_lo, l_hi = self._l0, self._l1
        if D > 0.0:
            c_lo, c_hi = self._c1, self._c0
        else:
            c_lo, c_hi = self._c0, self._c1
        lo = F - l_lo * L - c_lo * D
        if lo > 0.0:
            return lo
        hi = F - l_hi * L - c_hi * D
        return 0.0 if hi >= 0.0 else -hi

    def update(self, x: float, p1: float, p2: float, u_prev: float) -> bool:
        """Add this period's sample; `u_prev` is the command held since the last one.
        True when the measured motion disagrees with the implied (frozen sensor)."""
        pl = p1 - p2
        if self._x != self._x:  # first sample after reset: nothing to difference
            self._x, self._pl = x, pl
            return False
        uf = self._uf = self._uf + self._a * (u_prev - self._uf)  # spool, in volts
        q = self._q(uf, pl)
        q0 = self._q(u_prev, pl)
        dpath = abs(x - self._x)
        self._x = x
        if self._repeated(dpath, q, q0, pl):
            return True
        i = self._i
        pl_old = self._pl_hist[i] if self._filled >= self.n else self._pl
        if self._filled < self.n and self._filled == 0:
            self._pl0 = self._pl  # P_L at the start of the first window
        self._F += q - self._flow[i]
        self._F0 += q0 - self._flow0[i]
        self._flow0[i] = q0
        self._L += pl - self._leak[i]
        self._P += dpath - self._path[i]
        self._flow[i], self._leak[i], self._path[i] = q, pl, dpath
        self._pl_hist[i] = pl
        self._pl = pl
        self._i = i + 1 if i + 1 < self.n else 0
        if self._filled < self.n:
            self._filled += 1
            if self._filled < self.n:
                return False
            pl_old = self._pl0
        # D = P_L now minus P_L one window ago (the sample before the window's first)
        D = pl - pl_old
        sp = min(self.implied(self._F, self._L, D), self.implied(self._F0, self._L, D))
        sm = self._P
        self.last_pred, self.last_meas, self.last_n = sp, sm, self.n
        if sm < self.ratio * sp:  # disagreement; a trip if the implied motion is large
            if sp > self.closest:
                self.closest = sp
            return sp > self.min_motion
        return False

    def _repeated(self, dpath: float, q: float, q0: float, pl: float) -> bool:
        """The run check (module doc): True when x has repeated exactly for MIN_RUN or
        more periods while the valve implies more than min_motion_m since it last moved."""
        if dpath != 0.0:
            self._run = 0
            self._rF = self._rF0 = self._rL = 0.0
            self._rpl0 = pl
            return False
        if self._rpl0 != self._rpl0:  # no sample has moved since the reset
            self._rpl0 = self._pl
        self._run += 1
        self._rF += q
        self._rF0 += q0
        self._rL += pl
        if self._run < MIN_RUN:
            return False
        D = pl - self._rpl0
        sp = min(self.implied(self._rF, self._rL, D), self.implied(self._rF0, self._rL, D))
        if sp > self.closest:
            self.closest = sp  # measured 0 against sp: how close a healthy run came
        if sp <= self.min_motion:
            return False
        self.last_pred, self.last_meas, self.last_n = sp, 0.0, self._run
        return True

    def _q(self, u: float, pl: float) -> float:
        """Valve-flow displacement of one period, eq. (2), spool at `u` volts."""
        dp = self._Ps - pl if u > 0.0 else self._Ps + pl
        return self._kq * u * math.sqrt(dp) if dp > 0.0 else 0.0

    def describe(self) -> str:
        return (
            f"position sensor frozen: measured path {self.last_meas * 1e3:.4g} mm in the last "
            f"{self.last_n} periods, valve flow and pressures imply at least "
            f"{self.last_pred * 1e3:.4g} mm (trip below {self.ratio:g} of it when > "
            f"{self.min_motion * 1e3:g} mm)"
        )
