"""The backstepping controllers against the paper's equations, on small cases.

Hand-checked numbers for single equations, then a literal (slow, list-based) transcription
of eq. (11)-(40) as corrected in docs/paper-notes.md, which the fast unrolled
controllers must reproduce step by step.
"""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from ehss_rt.config import Config, config_from_dict
from ehss_rt.controllers import REGISTRY, gains_model, load_tuned_gains, make_controller, rbf
from ehss_rt.controllers.dsc import DSC, DSCGains
from ehss_rt.controllers.nn import NNBackstepping, NNGains
from ehss_rt.controllers.proposed import Proposed, ProposedGains
from ehss_rt.model import HydraulicParams, f2_nominal, force_max, g3_nominal, velocity_max
from ehss_rt.signals import RefSample, State

DT = 0.001
P = HydraulicParams()


# --- eq. (9) -----------------------------------------------------------------------------


def test_rbf_value_at_a_known_point() -> None:
    # 1 input, sigma = 0.5, centres -1, -0.5, 0, 0.5, 1: phi_j(0.5) = exp(-(0.5 - c_j)^2 / 0.5)
    phi = rbf.phi_reference([0.5])
    assert phi[3] == 1.0  # c = 0.5
    assert phi[2] == pytest.approx(math.exp(-0.25 / 0.5))  # c = 0
    assert phi[0] == pytest.approx(math.exp(-2.25 / 0.5))  # c = -1
    # 2 inputs, lattice: node (0.5, 0.5) is index 3 * 5 + 3;
    # ||[0.2, -0.4] - [0.5, 0.5]||^2 = 0.09 + 0.81
    phi = rbf.phi_reference([0.2, -0.4])
    assert len(phi) == 25
    assert phi[18] == pytest.approx(math.exp(-0.90 / (2 * 0.25)))


def test_lattice_separates_what_the_diagonal_cannot() -> None:
    """The issue's finding: on the diagonal, Phi([0.3, -0.7]) == Phi([-0.7, 0.3]); on
    the lattice the two points have different node values."""
    assert rbf.phi_diagonal([0.3, -0.7]) == pytest.approx(rbf.phi_diagonal([-0.7, 0.3]))
    assert rbf.phi_reference([0.3, -0.7]) != pytest.approx(rbf.phi_reference([-0.7, 0.3]))


# --- a literal transcription of the proposed design ---------------------------------------


class LiteralProposed:
    """eq. (12)-(40) as corrected, written the slow obvious way (lists, eq. (9) literal)."""

    def __init__(
        self, g: ProposedGains, p: HydraulicParams, dt: float, nn_only: bool = False,
        layout: str = "diagonal",
    ) -> None:  # fmt: skip
        self.g, self.p, self.dt, self.nn_only = g, p, dt, nn_only
        self.layout = rbf.layout(layout)
        self.v_max, self.F_max = velocity_max(p), force_max(p)
        self.s = [self.v_max, self.F_max / p.m, g3_nominal(p, 0.0, 1.0) * 10.0]
        self.E = [g.x1_scale, self.v_max, self.F_max]
        self.W = [[0.0] * n for n in self.layout.n_nodes]
        self.started = False

    def f2(self, x1: float, x2: float) -> float:  # (7), with eq. (4)'s nominal friction
        p = self.p
        return (-p.K * x1 - p.B * x2 - p.Fc * math.tanh(x2 / p.v_s)) / p.m

    def f3(self, x2: float, x3: float) -> float:
        p = self.p
        return -4 * p.beta_e * p.A**2 / p.Vt * x2 - 4 * p.beta_e * p.Ctl / p.Vt * x3

    def step(self, s: State, r: RefSample) -> float:
        g, p, dt = self.g, self.p, self.dt
        x = [s.x1, s.x2, s.x3]
        g2 = 1.0 / p.m
        if not self.started:
            e1 = x[0] - r.xd
            x2d = -g.k1 * e1 + r.xd1
            self.x2c = x2d
            self.x3c = (-g.k2 * (x[1] - x2d) - e1 - self.f2(x[0], x[1])) / g2
            self.z = [0.0, 0.0, 0.0]
            self.xh = list(x)
            self.started = True
        xi = [x[0] / g.x1_scale, x[1] / self.v_max, x[2] / self.F_max]
        Phi = [rbf.phi(self.layout.name, xi[: i + 1]) for i in range(3)]
        d = [
            self.s[i] * sum(w * f for w, f in zip(self.W[i], Phi[i], strict=True))
            for i in range(3)
        ]
        e1 = x[0] - r.xd  # (12)
        x2d = -d[0] - g.k1 * e1 + r.xd1  # (13)
        x2c_dot = (x2d - self.x2c) / g.alpha2  # (14)
        e2 = x[1] - self.x2c  # (22)
        x3d = (-d[1] - g.k2 * e2 - e1 + x2c_dot - self.f2(x[0], x[1])) / g2  # (23)
        x3c_dot = (x3d - self.x3c) / g.alpha3  # (24)
        e3 = x[2] - self.x3c  # (32)
        num = -d[2] - g.k3 * e3 - g2 * e2 + x3c_dot - self.f3(x[1], x[2])
        g3 = g3_nominal(p, x[2], math.copysign(1.0, num), 0.01 * p.Ps)
        u = num / g3
        u_sat = max(-10.0, min(10.0, u))
        e = [e1, e2, e3]
        if self.nn_only:
            err = e
        else:
            zb = [x[i] - self.xh[i] for i in range(3)]  # (18)(28)(38)
            v = [e[i] - self.z[i] for i in range(3)]  # (17)(27)(37)
            gz = [g.gamma_z1, g.gamma_z2, g.gamma_z3]
            err = [v[i] + gz[i] * zb[i] for i in range(3)]
        # gamma_i over the layout's rho_i (1; on the lattice rbf.energy_ratio)
        rho = self.layout.rho
        gam = [g.gamma1 / rho[0], g.gamma2 / rho[1], g.gamma3 / rho[2]]
        dlt = [g.delta1, g.delta2, g.delta3]
        for i in range(3):  # (20)(30)(40)
            self.W[i] = [
                w + dt * gam[i] * (err[i] / self.E[i] * f - dlt[i] * w)
                for w, f in zip(self.W[i], Phi[i], strict=True)
            ]
        if not self.nn_only:
            z1, z2, z3 = self.z
            sat = g3 * (u_sat - u) if g.saturation_compensation else 0.0
            self.z = [
                z1 + dt * (-g.k1 * z1 + z2 + (self.x2c - x2d)),  # (16)
                z2 + dt * (-g.k2 * z2 - z1 + g2 * z3 + g2 * (self.x3c - x3d)),  # (26)
                z3 + dt * (-g.k3 * z3 - g2 * z2 + sat),  # (36)
            ]
            b = [g.beta1, g.beta2, g.beta3]
            self.xh = [
                self.xh[0] + dt * (d[0] + x[1] + b[0] * zb[0]),  # (19)
                self.xh[1] + dt * (d[1] + g2 * x[2] + self.f2(x[0], x[1]) + b[1] * zb[1]),
                self.xh[2] + dt * (d[2] + g3 * u_sat + self.f3(x[1], x[2]) + b[2] * zb[2]),
            ]
        self.x2c += dt * x2c_dot
        self.x3c += dt * x3c_dot
        return u


def _trajectory(k: int) -> tuple[State, RefSample]:
    """A made-up but physical-sized state/reference sequence (not a closed loop)."""
    t = k * DT
    s = State(
        x1=0.004 * math.sin(3 * t) + 0.0003 * math.sin(40 * t),
        x2=0.012 * math.cos(3 * t) + 0.01 * math.cos(40 * t),
        x3=400.0 * math.sin(2 * t) + 60.0 * math.cos(31 * t),
    )
    r = RefSample(xd=0.004 * math.sin(3 * t), xd1=0.012 * math.cos(3 * t))
    return s, r


@pytest.mark.parametrize("layout", rbf.LAYOUTS)
@pytest.mark.parametrize("sat_comp", [True, False])
def test_proposed_matches_literal_equations(sat_comp: bool, layout: str) -> None:
    g = ProposedGains(saturation_compensation=sat_comp)
    fast, ref = Proposed(g, P, DT, network_layout=layout), LiteralProposed(g, P, DT, layout=layout)
    # 1 s: this open-loop drive (no plant) lets the adaptation amplify rounding (the
    # two differ by 1e-13 V at 0.3 s, 3e-10 V at 1 s, 1e-8 V at 1.25 s)
    for k in range(1000):
        s, r = _trajectory(k)
        uf, ur = fast._step(s, r), ref.step(s, r)
        assert uf == pytest.approx(ur, rel=1e-8, abs=1e-12), k
    for i, weights in enumerate((fast.W1_hat, fast.W2_hat, fast.W3_hat)):
        assert weights == pytest.approx(ref.W[i], rel=1e-7, abs=1e-15)
        assert any(w != 0.0 for w in weights)  # the weights did adapt
    assert list(fast.z) == pytest.approx(ref.z, rel=1e-8, abs=1e-15)
    assert list(fast.x_hat) == pytest.approx(ref.xh, rel=1e-9)


@pytest.mark.parametrize("layout", rbf.LAYOUTS)
def test_nn_matches_literal_equations(layout: str) -> None:
    gp = ProposedGains()
    gn = NNGains(**{k: v for k, v in gp.model_dump().items() if k in NNGains.model_fields})
    fast = NNBackstepping(gn, P, DT, network_layout=layout)
    ref = LiteralProposed(gp, P, DT, nn_only=True, layout=layout)
    for k in range(1500):
        s, r = _trajectory(k)
        assert fast._step(s, r) == pytest.approx(ref.step(s, r), rel=1e-9, abs=1e-12), k
    assert fast.W2_hat == pytest.approx(ref.W[1], rel=1e-8, abs=1e-15)


def test_nominal_friction_enters_f2_of_every_model_based_law() -> None:
    """[nominal] Fc (eq. (4)'s Coulomb friction) is in f2 of eq. (7): the compiled laws
    match the literal equations with it, and it changes the command (0 = the paper's)."""
    pf = P.model_copy(update={"Fc": 300.0, "v_s": 2e-3})
    g = ProposedGains()
    fast, ref, plain = Proposed(g, pf, DT), LiteralProposed(g, pf, DT), Proposed(g, P, DT)
    dsc_f, dsc_p = DSC(DSCGains(), pf, DT), DSC(DSCGains(), P, DT)
    dev = dev_dsc = 0.0
    for k in range(500):
        s, r = _trajectory(k)
        uf = fast._step(s, r)
        assert uf == pytest.approx(ref.step(s, r), rel=1e-8, abs=1e-12), k
        dev = max(dev, abs(uf - plain._step(s, r)))
        dev_dsc = max(dev_dsc, abs(dsc_f._step(s, r) - dsc_p._step(s, r)))
    assert dev > 1e-3 and dev_dsc > 1e-3  # [V]
    f2 = (-300.0 * math.tanh(500.0) - 1200.0) / pf.m
    assert f2_nominal(pf, 0.0, 1.0) == pytest.approx(f2)


def test_nn_is_the_proposed_law_with_compensation_off() -> None:
    """One implementation serves both: the proposed controller with its compensation
    switched off (whatever its beta_i, gamma_zi, saturation_compensation) is the NN
    baseline to the last bit, and its z_i, x_i_hat are never stepped; switched on, the
    command differs."""

    class ProposedOff(Proposed):
        compensated = False

    gp = ProposedGains(beta1=7.0, gamma_z2=3.0, gamma_z3=1.0, saturation_compensation=True)
    gn = NNGains(**{k: v for k, v in gp.model_dump().items() if k in NNGains.model_fields})
    off, nn, on = ProposedOff(gp, P, DT), NNBackstepping(gn, P, DT), Proposed(gp, P, DT)
    dev = 0.0
    for k in range(1500):
        s, r = _trajectory(k)
        u_nn = nn._step(s, r)
        assert off._step(s, r) == u_nn, k
        dev = max(dev, abs(on._step(s, r) - u_nn))
    assert off.W1_hat + off.W2_hat + off.W3_hat == nn.W1_hat + nn.W2_hat + nn.W3_hat
    assert off.z == (0.0, 0.0, 0.0) and off.x_hat == (0.0, 0.0, 0.0)
    assert on.z != (0.0, 0.0, 0.0)
    assert dev > 1e-3  # [V]: the compensation does change the command


def test_dsc_is_nn_with_zero_adaptation() -> None:
    dsc = DSC(DSCGains(), P, DT)
    nn = NNBackstepping(NNGains(gamma1=0.0, gamma2=0.0, gamma3=0.0), P, DT)
    for k in range(500):
        s, r = _trajectory(k)
        assert dsc._step(s, r) == pytest.approx(nn._step(s, r), rel=1e-12, abs=1e-12)


# --- single equations by hand --------------------------------------------------------------


def test_first_step_by_hand() -> None:
    """One step of the proposed law from a fresh start, every number by hand."""
    c = Proposed(ProposedGains(), P, DT)
    s, r = State(x1=0.001, x2=0.0, x3=0.0), RefSample(xd=0.0, xd1=0.0)
    u = c._step(s, r)
    # reset: W = 0; e1 = 1e-3, x2d = -40e-3; x2c = x2d; e2 = 0.04;
    # f2 = -1500*1e-3/500 = -3e-3; x3c = x3d = (-40*0.04 - 1e-3 + 3e-3)*500 = -799 N
    assert c.x2c == pytest.approx(-0.04 + DT * 0.0)  # (14): x2c' = 0 at the first step
    e3 = 0.0 - (-799.0)
    num = -40 * e3 - 0.002 * 0.04  # x3c' = 0, f3(x2 = 0, x3 = 0) = 0
    g3 = g3_nominal(P, 0.0, -1.0)
    assert u == pytest.approx(num / g3, rel=1e-12)
    # (20): W1 <- W1 + dt gamma1 ((v1 + gamma_z1 zb1)/E1) Phi1, v1 = e1, zb1 = 0
    phi1 = rbf.phi_diagonal([0.001 / 0.01])  # the default layout
    expect = [DT * 20.0 * (0.001 / 0.01) * f for f in phi1]
    assert c.W1_hat == pytest.approx(expect, rel=1e-12)
    # (16): z1 <- dt (x2c - x2d) = 0 at the first step; (19): x1_hat <- x1 + dt (0 + x2 + 0)
    assert c.z[0] == 0.0
    assert c.x_hat[0] == pytest.approx(0.001)


def test_command_filter_eq14_one_euler_step() -> None:
    c = DSC(DSCGains(), P, DT)
    s, r = State(), RefSample()
    c.reset(s, r)
    assert c.x2c == 0.0
    # the reference velocity jumps to 0.01 m/s: x2d = 0.01, x2c' = (0.01 - 0)/alpha2
    c._step(s, RefSample(xd1=0.01))
    assert c.x2c == pytest.approx(DT * 0.01 / 0.002)


def test_compensation_signal_eq16() -> None:
    # same jump: (16) z1' = -k1 z1 + z2 + (x2c - x2d) = -0.01 at the first step
    c = Proposed(ProposedGains(), P, DT)
    s = State()
    c.reset(s, RefSample())
    c._step(s, RefSample(xd1=0.01))
    assert c.z[0] == pytest.approx(DT * (0.0 - 0.01))


def test_prediction_model_eq19() -> None:
    c = Proposed(ProposedGains(), P, DT)
    c.reset(State(x1=0.002), RefSample(xd=0.002))
    # x1 moved by 1 um, x2 = 0.005: zb1 = 1e-6; x1_hat <- 0.002 + dt (0 + 0.005 + 2 * 1e-6)
    c._step(State(x1=0.002001, x2=0.005), RefSample(xd=0.002))
    assert c.x_hat[0] == pytest.approx(0.002 + DT * (0.005 + 2.0 * 1e-6), rel=1e-12)


@pytest.mark.parametrize(
    ("x3", "xd", "drop_MPa"),
    [
        (3000.0, 0.0, 31.0),
        (3000.0, 6.246e-3, 11.0),
        (-3000.0, 0.0, 31.0),
        (-3000.0, -6.246e-3, 11.0),
    ],
)
def test_sign_of_u_resolves_g3(x3: float, xd: float, drop_MPa: float) -> None:
    """g3 > 0 for either sign, so u = num / g3(sign(num)); the valve drop is Ps - x3/A
    for u > 0 and Ps + x3/A for u < 0 (x3 = 3000 N is P_L = 10 MPa). xd = 6.246 mm puts
    x3c = x3d at about +5000 N, so e3 < 0 and u > 0 although x3 > 0."""
    c = DSC(DSCGains(), P, DT)
    s, r = State(x3=x3), RefSample(xd=xd)
    c.reset(s, r)
    e2, e3 = s.x2 - c.x2c, s.x3 - c.x3c
    f3 = -4 * P.beta_e * P.Ctl / P.Vt * x3
    num = -40.0 * e3 - e2 / P.m + 0.0 - f3  # x3c' = 0 at the first step after reset
    sign = math.copysign(1.0, num)
    assert P.Ps - sign * x3 / P.A == pytest.approx(drop_MPa * 1e6, rel=1e-3)
    u = c._step(s, r)
    assert u == pytest.approx(num / g3_nominal(P, x3, sign), rel=1e-9)


def _snapshot(c: object) -> dict:
    """vars(c) with the state arrays as lists (arrays do not compare as one bool); the
    kernel's scratch `_P` is working memory, overwritten by every call, not state."""
    return {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in vars(c).items()
            if k != "_P"}


@pytest.mark.parametrize("cls", [DSC, NNBackstepping, Proposed])
def test_nan_never_leaves_and_state_survives(cls: type) -> None:
    c = cls(cls.Gains(), P, DT)
    for k in range(100):
        c.step(*_trajectory(k))
    before = _snapshot(c)
    for bad in (math.nan, math.inf, -math.inf):
        assert c.step(State(x1=bad), RefSample()) == 0.0
        assert c.nonfinite
        assert c.step(State(), RefSample(xd1=bad)) == 0.0
    assert _snapshot(c) == before | {"nonfinite": True}  # nothing committed
    c.reset(*_trajectory(100))
    assert not c.nonfinite
    u = c.step(*_trajectory(101))
    assert math.isfinite(u) and not c.nonfinite


@pytest.mark.parametrize("cls", [DSC, NNBackstepping, Proposed])
def test_saturation(cls: type) -> None:
    c = cls(cls.Gains(), P, DT, u_max=3.0)
    c.reset(State(), RefSample())
    assert c.step(State(x1=-0.01), RefSample()) == 3.0
    c.reset(State(), RefSample())
    assert c.step(State(x1=0.01), RefSample()) == -3.0


@pytest.mark.parametrize("cls", [DSC, NNBackstepping, Proposed])
def test_reset_is_bumpless_for_the_filters(cls: type) -> None:
    c = cls(cls.Gains(), P, DT)
    for k in range(300):
        c.step(*_trajectory(k))
    s, r = _trajectory(300)
    c.reset(s, r)
    x2c, x3c = c.x2c, c.x3c
    c._step(s, r)
    # the filters started at the virtual controls: x2c' = x3c' = 0 at the first step
    assert c.x2c == pytest.approx(x2c, rel=1e-12)
    assert c.x3c == pytest.approx(x3c, rel=1e-12)
    if hasattr(c, "W1_hat"):
        # reset zeroes the weights: a used-then-reset controller behaves like a fresh one
        fresh = cls(cls.Gains(), P, DT)
        fresh.reset(s, r)
        c.reset(s, r)
        for k in range(301, 320):
            assert c.step(*_trajectory(k)) == fresh.step(*_trajectory(k))


@pytest.mark.parametrize("cls", [DSC, NNBackstepping, Proposed])
def test_set_gains_bounded_and_keeps_state(cls: type) -> None:
    c = cls(cls.Gains(), P, DT)
    for k in range(50):
        c.step(*_trajectory(k))
    x2c = c.x2c
    c.set_gains({"k1": 60.0})
    assert c.gains.k1 == 60.0 and c.x2c == x2c
    with pytest.raises(ValidationError):
        c.set_gains({"k1": 0.0})
    with pytest.raises(ValidationError):
        c.set_gains({"k1": 1e6})
    with pytest.raises(ValueError, match="alpha2"):
        c.set_gains({"alpha2": 0.0004})  # below dt/2: explicit Euler would be unstable
    assert c.gains.k1 == 60.0 and c.gains.alpha2 == 0.002


def test_paper_gains_are_the_defaults() -> None:
    g = ProposedGains()
    assert (g.k1, g.k2, g.k3) == (40.0, 40.0, 40.0)
    assert (g.gamma1, g.delta2, g.alpha3, g.beta1, g.gamma_z3) == (20.0, 0.001, 0.002, 2.0, 0.5)


# --- registry and config -------------------------------------------------------------------


def test_registry_names_and_make_controller() -> None:
    assert set(REGISTRY) == {
        "pid", "pid-tuned", "dsc", "dsc-tuned", "nn", "nn-tuned", "proposed", "proposed-tuned",
        "proposed-robust", "pid-robust", "dsc-robust", "nn-robust", "sysid",
    }
    cfg = Config()
    for name in REGISTRY:
        c = make_controller(name, cfg, DT)
        assert c.name == name
        assert isinstance(c.gains, gains_model(name))
        assert math.isfinite(c.step(State(x1=0.001), RefSample()))


def test_tuned_fall_back_to_paper_gains_and_say_so() -> None:
    c = make_controller("pid-tuned", Config(), DT)
    if c.gains_source.startswith("paper"):
        assert c.gains == gains_model("pid")()
    else:
        assert c.gains_source.startswith("tuned")


def test_backbone_variants_take_only_the_tuned_backbone() -> None:
    tuned, _ = load_tuned_gains("dsc")
    cfg = config_from_dict({"controller": {"proposed": {"gamma1": 7.0}}})
    c = make_controller("proposed-tuned", cfg, DT)
    assert c.gains.gamma1 == 7.0  # network gains from [controller.proposed]
    if tuned is not None:
        assert (c.gains.k1, c.gains.k2, c.gains.alpha3) == (
            tuned["k1"], tuned["k2"], tuned["alpha3"]
        )
        assert "backbone" not in c.gains_source and "k1, k2, k3" in c.gains_source
        assert make_controller("nn-tuned", cfg, DT).gains.k2 == tuned["k2"]


def test_config_sections() -> None:
    cfg = config_from_dict(
        {"controller": {"name": "nn", "u_max": 8.0, "nn": {"k1": 55.0}, "pid": {"kp": 900.0}}}
    )
    c = make_controller(cfg.controller.name, cfg, DT)
    assert c.name == "nn" and c.gains.k1 == 55.0 and c.u_max == 8.0
    assert make_controller("pid", cfg, DT).gains.kp == 900.0
    with pytest.raises(ValueError, match=r"controller\.name"):
        config_from_dict({"controller": {"name": "lqr"}})
    with pytest.raises(ValueError, match=r"controller\.proposed\.gamma1"):
        config_from_dict({"controller": {"proposed": {"gamma1": -1.0}}})
    with pytest.raises(ValueError, match="unknown controller"):
        gains_model("lqr")


def test_filter_constant_checked_against_a_slower_period() -> None:
    # 0.8 ms validates (> 0.5 ms) but explicit Euler at dt = 2 ms needs alpha > 1 ms
    with pytest.raises(ValueError, match="Euler"):
        DSC(DSCGains(alpha2=0.0008), P, 0.002)
    Proposed(ProposedGains(alpha2=0.0008, alpha3=0.0008), P, DT)


@pytest.mark.parametrize("layout", rbf.LAYOUTS)
def test_both_nn_laws_get_the_configured_networks(layout: str) -> None:
    """[controller] network_layout builds the same networks for every NN law; the
    default is the diagonal layout; an unknown name is a config error."""
    cfg = config_from_dict({"controller": {"network_layout": layout}})
    n = rbf.layout(layout).n_weights
    for name in ("nn", "nn-tuned", "proposed", "proposed-tuned"):
        c = make_controller(name, cfg, DT)
        assert c.layout.name == layout  # type: ignore[attr-defined]
        assert len(c.W1_hat + c.W2_hat + c.W3_hat) == n  # type: ignore[attr-defined]
    assert Config().controller.network_layout == "diagonal"
    with pytest.raises(Exception, match="network_layout"):
        config_from_dict({"controller": {"network_layout": "hexagonal"}})
