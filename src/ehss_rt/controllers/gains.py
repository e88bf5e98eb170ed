"""The laws' gains schemas, their names and the ``[controller]`` config section: what a
config, a `set_gains` request or the host link needs to know of the controllers, without
importing the laws themselves (their compiled kernels load only where a law is built:
`ehss_rt.controllers.registry`).

Names: pid, pid-tuned, dsc, dsc-tuned, nn, nn-tuned, proposed, proposed-tuned, and
sysid (the identification experiment of `ehss-rt identify`, not a tracking law), and
``proposed-robust``: the proposed law with its whole gain set, robust-adaptive options
included, from tuned_gains.json's ``"proposed-robust"`` entry (``ehss-rt tune
--controllers proposed-robust --robust N``); ``pid-robust``, ``dsc-robust``,
``nn-robust``: the baselines tuned the same way (same objective, plants and budget),
from their own entries.
"""

from __future__ import annotations

import json
from importlib import resources
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from ehss_rt.controllers.excitation import SysidGains

TUNED_GAINS_FILE = "tuned_gains.json"


class PIDGains(BaseModel):
    """Gains of eq. (47); defaults are the paper's (Section 4). Units: V/m, V/(m s), V s/m."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(2000.0, ge=0.0, le=1e5, description="proportional gain [V/m]")
    ki: float = Field(500.0, ge=0.0, le=1e6, description="integral gain [V/(m s)]")
    kd: float = Field(0.5, ge=0.0, le=1e3, description="derivative gain [V s/m]")
    d_cutoff_hz: float = Field(
        50.0, gt=0.0, le=1e4, description="first-order derivative filter cutoff [Hz]"
    )


class DSCGains(BaseModel):
    """Defaults: the proposed controller's k_i and alpha_i (the paper gives none for its
    backstepping baseline), so the comparison isolates what the NN parts add."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    k1: float = Field(40.0, gt=0.0, le=1e4, description="step-1 gain [1/s]")
    k2: float = Field(40.0, gt=0.0, le=1e4, description="step-2 gain [1/s]")
    k3: float = Field(40.0, gt=0.0, le=1e4, description="step-3 gain [1/s]")
    alpha2: float = Field(0.002, gt=5e-4, le=1.0, description="filter (14) time constant [s]")
    alpha3: float = Field(0.002, gt=5e-4, le=1.0, description="filter (24) time constant [s]")


class TunedGains(BaseModel):
    """``[controller.tuned]``: gains `ehss-rt tune` found for this rig (controllers/tuned.py)."""

    model_config = ConfigDict(extra="forbid")

    made_by: str = Field("", description="the command that found them (tune writes it)")
    pid: PIDGains | None = Field(None, description="pid-tuned's gains (eq. (47))")
    dsc: DSCGains | None = Field(
        None, description="dsc-tuned's gains (eq. (48)); nn-tuned and proposed-tuned take "
        "its backbone k1, k2, k3, alpha2, alpha3"
    )


# the robust-adaptive options of NetworkGains (not stability-bounded gains: they bound
# the adaptation; controllers/bounds.py and ehss-rt gain-bounds leave them out)
ROBUST_OPTIONS = ("leakage", "w_max", "dead_zone", "freeze_on_saturation")


class NetworkGains(BaseModel):
    """The gains both RBF backstepping laws have: backbone k_i, alpha_i (13)(14)(23)(24),
    networks gamma_i, delta_i, x1_scale (20)(30)(40), or (49) for the NN baseline.
    Defaults: the paper's Section 4 values (k_i 40, alpha_i 0.002, gamma_i 20,
    delta_i 0.001)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    k1: float = Field(40.0, gt=0.0, le=1e4, description="step-1 gain [1/s]")
    k2: float = Field(40.0, gt=0.0, le=1e4, description="step-2 gain [1/s]")
    k3: float = Field(40.0, gt=0.0, le=1e4, description="step-3 gain [1/s]")
    alpha2: float = Field(0.002, gt=5e-4, le=1.0, description="filter (14) time constant [s]")
    alpha3: float = Field(0.002, gt=5e-4, le=1.0, description="filter (24) time constant [s]")
    gamma1: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 1 (20)")
    gamma2: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 2 (30)")
    gamma3: float = Field(20.0, ge=0.0, le=1e4, description="adaptation rate, step 3 (40)")
    delta1: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 1 (20)")
    delta2: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 2 (30)")
    delta3: float = Field(0.001, ge=0.0, le=10.0, description="sigma-modification, step 3 (40)")
    x1_scale: float = Field(
        0.01, gt=0.0, le=10.0, description="position normalisation of RBF input / e1 [m]"
    )
    # robust-adaptive options (docs/robust-control.md); the defaults are the paper's law
    leakage: Literal["sigma", "e"] = Field(
        "sigma",
        description="leakage of (20)(30)(40): sigma = -delta_i W_i (the paper's), e = "
        "-delta_i |q_i| W_i (e-modification: leaks only while the error is large)",
    )
    w_max: float = Field(
        0.0, ge=0.0, le=1e3,
        description="projection: every ||W_i_hat|| kept <= w_max (normalised weights; 0 = off)",
    )  # fmt: skip
    dead_zone: float = Field(
        0.0, ge=0.0, le=0.01,
        description="dead zone: no adaptation while |e1| <= dead_zone [m] (0 = off)",
    )  # fmt: skip
    freeze_on_saturation: bool = Field(
        False, description="no adaptation in a period whose command exceeds u_max"
    )


class ProposedGains(NetworkGains):
    """NetworkGains plus the compensation's: beta_i 2, gamma_zi 0.5 (the paper's
    Section 4 values) and the saturation term of (36)."""

    beta1: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (19) [1/s]")
    beta2: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (29) [1/s]")
    beta3: float = Field(2.0, ge=0.0, le=1e4, description="prediction model gain (39) [1/s]")
    gamma_z1: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (20)")
    gamma_z2: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (30)")
    gamma_z3: float = Field(0.5, ge=0.0, le=1e3, description="prediction error weight (40)")
    saturation_compensation: bool = Field(
        True, description="add g3 (u_sat - u) to (36) so saturation does not wind up W"
    )


class NNGains(NetworkGains):
    """The backbone and network gains of proposed.NetworkGains, nothing else (no z_i,
    no prediction models, so no beta_i, gamma_zi)."""


# the gains model of each law name (a `set_gains` request must satisfy it)
GAINS: dict[str, type[BaseModel]] = {
    "pid": PIDGains,
    "pid-tuned": PIDGains,
    "dsc": DSCGains,
    "dsc-tuned": DSCGains,
    "nn": NNGains,
    "nn-tuned": NNGains,
    "proposed": ProposedGains,
    "proposed-tuned": ProposedGains,
    "proposed-robust": ProposedGains,
    "pid-robust": PIDGains,
    "dsc-robust": DSCGains,
    "nn-robust": NNGains,
    "sysid": SysidGains,  # the identification experiment (ehss-rt identify), not a tracking law
}
NAMES: tuple[str, ...] = tuple(GAINS)  # the registry's names, in this order

# the [controller.<section>] each name reads its (untuned) gains from
SECTION = {
    "pid": "pid",
    "pid-tuned": "pid",
    "dsc": "dsc",
    "dsc-tuned": "dsc",
    "nn": "nn",
    "nn-tuned": "nn",
    "proposed": "proposed",
    "proposed-tuned": "proposed",
    "proposed-robust": "proposed",
    "pid-robust": "pid",
    "dsc-robust": "dsc",
    "nn-robust": "nn",
    "sysid": "sysid",
}
BACKBONE = ("k1", "k2", "k3", "alpha2", "alpha3")
# tuned variants: the key in tuned_gains.json and the fields taken from it (None = all)
TUNED: dict[str, tuple[str, tuple[str, ...] | None]] = {
    "pid-tuned": ("pid", None),
    "dsc-tuned": ("dsc", None),
    "nn-tuned": ("dsc", BACKBONE),
    "proposed-tuned": ("dsc", BACKBONE),
    "proposed-robust": ("proposed-robust", None),
    "pid-robust": ("pid-robust", None),
    "dsc-robust": ("dsc-robust", None),
    "nn-robust": ("nn-robust", None),
}


class ControllerConfig(BaseModel):
    """``[controller]``: which law, the valve limit, the observer and one gains section
    per law (``[controller.pid]``, ``[controller.dsc]``, ...)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("proposed", description="one of: " + ", ".join(NAMES))
    u_max: float = Field(10.0, gt=0.0, le=10.0, description="valve command limit [V]")
    observer_bandwidth: float = Field(
        200.0, gt=0.0, le=2000.0, description="velocity observer poles [rad/s]"
    )
    network_layout: Literal["diagonal", "lattice"] = Field(
        "diagonal",
        description="RBF centres of both NN laws (controllers/rbf.py): diagonal (7 per "
        "network, measured best in closed loop) or lattice (5/25/125, can approximate)",
    )
    measured_gain_bounds: bool = Field(
        True,
        description="the service refuses gains outside their measured stability bounds "
        "(controllers/bounds.py, data/gain_bounds.json), at start and in set_gains",
    )
    pid: PIDGains = Field(default_factory=PIDGains)
    dsc: DSCGains = Field(default_factory=DSCGains)
    nn: NNGains = Field(default_factory=NNGains)
    proposed: ProposedGains = Field(default_factory=ProposedGains)
    sysid: SysidGains = Field(default_factory=SysidGains)
    tuned_gains: str = Field(
        "", description="the fragment `ehss-rt tune` writes ([controller.tuned]), relative "
        "to this file; the -tuned laws take their gains from it (controllers/tuned.py)"
    )
    tuned: TunedGains = Field(default_factory=TunedGains)

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in GAINS:
            raise ValueError(f"unknown controller {v!r}; known: {', '.join(NAMES)}")
        return v


def gains_model(name: str) -> type[BaseModel]:
    """The pydantic model (with bounds) a `set_gains` request for `name` must satisfy."""
    try:
        return GAINS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(NAMES)}") from None


def load_tuned_gains(key: str) -> tuple[dict[str, Any] | None, str]:
    """(gains dict or None, description of the source) from tuned_gains.json."""
    try:
        text = resources.files("ehss_rt").joinpath("data", TUNED_GAINS_FILE).read_text()
    except (FileNotFoundError, OSError):
        return None, f"paper (no ehss_rt/data/{TUNED_GAINS_FILE}; run `ehss-rt tune`)"
    try:
        data = json.loads(text)
        gains = data[key]
        if not isinstance(gains, dict):
            raise TypeError(f"{key} is not an object")
    except (ValueError, KeyError, TypeError) as exc:
        return None, f"paper ({TUNED_GAINS_FILE} unusable: {exc})"
    cmd = data.get("search", {}).get(key, {}).get("command") or data.get("command", "?")
    return gains, f"tuned ({TUNED_GAINS_FILE}, made by: {cmd})"


def numeric_gains(gains: BaseModel) -> dict[str, float]:
    """A gains model's numeric fields (bools as 0/1) as floats: what a host-link
    `set_gains` can carry (a choice such as `leakage` is the config's)."""
    return {k: float(v) for k, v in gains.model_dump().items() if isinstance(v, int | float)}
