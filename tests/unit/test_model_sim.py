"""The fit's model (ehss_rt.ident.model_sim): the compiled kernel, the same function run
as plain Python (`.py_func`), and an independent whole-array numpy integration of the
same equations agree to rounding, open loop (the residuals) and in closed loop with a
dead time (the free-run validation), at 1 ms and at 5 ms (5 RK4 sub-steps)."""

from __future__ import annotations

import numpy as np
import pytest

from ehss_rt import jit
from ehss_rt.ident import model_sim
from ehss_rt.ident.model_sim import P, simulate

CONST = {"A": 2e-3, "Ps": 1e7, "v_s": 1e-3, "u_max": 10.0}


def _numpy_simulate(
    theta: np.ndarray,
    u: np.ndarray,
    x0: np.ndarray,
    const: dict[str, float],
    dt: float,
    feedback: tuple[float, np.ndarray, int, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The same model as whole-array numpy steps across sets and segments."""
    S, G, N = theta.shape[0], u.shape[0], u.shape[1]
    col = [theta[:, i : i + 1] for i in range(P)]  # (S, 1): broadcast over segments
    Kq, c, Ctl, m, B, K, Fc, F0, tau = col
    A, Ps, inv_vs, umax = const["A"], const["Ps"], 1.0 / const["v_s"], const["u_max"]
    n_sub = max(1, int(np.ceil(dt / 1e-3 - 1e-9)))
    h = dt / n_sub
    h2, h6 = 0.5 * h, h / 6.0
    ti = np.maximum(tau, 1e-12)
    e_half, e_full = np.exp(-h2 / ti), np.exp(-h / ti)
    e_first = (6.0 * ti / h) * -np.expm1(-h / (6.0 * ti))  # mean of exp(-t/tau) on [0, h/6]
    inv_m = 1.0 / m
    y = np.broadcast_to(x0[0], (S, G)).copy()
    v = np.broadcast_to(x0[1], (S, G)).copy()
    PL = np.broadcast_to(x0[2], (S, G)).copy()
    s = np.broadcast_to(x0[3], (S, G)).copy()
    X = np.empty((S, G, N))
    PLo = np.empty((S, G, N))

    def f(y: np.ndarray, v: np.ndarray, PL: np.ndarray, sp: np.ndarray):
        dp = np.where(sp > 0.0, Ps - PL, Ps + PL)
        QL = Kq * sp * np.sqrt(np.maximum(dp, 0.0))
        F = PL * A - K * y - B * v - Fc * np.tanh(v * inv_vs) - F0
        return F * inv_m, c * (QL - A * v - Ctl * PL)

    sent: list[np.ndarray] = []
    for j in range(N):
        X[:, :, j] = y
        PLo[:, :, j] = PL
        if feedback is None:
            uc = u[:, j]
        else:
            kp, xd, delay, u_pre = feedback
            sent.append(np.clip(kp * (xd[j] - y) + u[:, j], -umax, umax))
            uc = sent[j - delay] if j >= delay else np.full((S, G), u_pre[j])
        for _ in range(n_sub):
            s1 = uc + (s - uc) * e_first
            s2 = uc + (s - uc) * e_half
            s4 = uc + (s - uc) * e_full
            b1, c1 = f(y, v, PL, s1)
            a2 = v + h2 * b1
            b2, c2 = f(y + h2 * v, a2, PL + h2 * c1, s2)
            a3 = v + h2 * b2
            b3, c3 = f(y + h2 * a2, a3, PL + h2 * c2, s2)
            a4 = v + h * b3
            b4, c4 = f(y + h * a3, a4, PL + h * c3, s4)
            y = y + h6 * (v + 2.0 * (a2 + a3) + a4)
            v = v + h6 * (b1 + 2.0 * (b2 + b3) + b4)
            PL = np.clip(PL + h6 * (c1 + 2.0 * (c2 + c3) + c4), -Ps, Ps)
            s = s4
    return X, PLo


def _case(seed: int, S: int = 5, G: int = 4, N: int = 600) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    base = np.array([6.2e-10, 1.87e13, 8e-13, 600.0, 2400.0, 1500.0, 300.0, 10.0, 3e-3])
    theta = base * rng.uniform(0.7, 1.3, (S, P))
    theta[0, 8] = 0.0  # a static valve (tau = 0)
    u = rng.normal(0.0, 1.0, (G, N))
    x0 = np.vstack([rng.normal(0, 1e-3, G), rng.normal(0, 1e-3, G), rng.normal(0, 1e5, G),
                    rng.normal(0, 0.1, G)])  # fmt: skip
    return theta, u, x0


def _close(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]) -> None:
    for got, want in zip(a, b, strict=True):
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("dt", [1e-3, 5e-3])
def test_kernel_equals_the_numpy_integration_open_loop(dt: float) -> None:
    theta, u, x0 = _case(1)
    _close(simulate(theta, u, x0, CONST, dt), _numpy_simulate(theta, u, x0, CONST, dt))
    # per-set start states (the Jacobian's moved starts)
    x0s = np.broadcast_to(x0[:, None, :], (4, theta.shape[0], x0.shape[1])).copy()
    x0s[0, 1] += 1e-4
    _close(simulate(theta, u, x0s, CONST, dt), _numpy_simulate(theta, u, x0s, CONST, dt))


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_kernel_equals_the_numpy_integration_in_closed_loop(delay: int) -> None:
    theta, u, x0 = _case(2, S=1, G=1, N=800)
    rng = np.random.default_rng(3)
    fb = (40.0, rng.normal(0.0, 1e-3, 800), delay, rng.normal(0.0, 0.5, delay))
    _close(simulate(theta, u, x0, CONST, 1e-3, feedback=fb),
           _numpy_simulate(theta, u, x0, CONST, 1e-3, feedback=fb))  # fmt: skip


@pytest.mark.skipif(not jit.COMPILED, reason="numba not importable (or EHSS_RT_NO_JIT set): "
                    "the kernel runs as Python only")  # fmt: skip
def test_compiled_equals_python(monkeypatch: pytest.MonkeyPatch) -> None:
    theta, u, x0 = _case(4)
    fast = simulate(theta, u, x0, CONST, 5e-3)
    monkeypatch.setattr(model_sim, "_integrate", model_sim._integrate.py_func)
    _close(fast, simulate(theta, u, x0, CONST, 5e-3))
