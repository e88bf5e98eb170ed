"""Controllers registry and the ``[controller]`` config section.

    from ehss_rt.controllers import make_controller
    ctrl = make_controller("proposed", config, dt=0.001)
    u = ctrl.step(state, ref)

Names: pid, pid-tuned, dsc, dsc-tuned, nn, nn-tuned, proposed, proposed-tuned, and
sysid (the identification experiment of `ehss-rt identify`, not a tracking law). The
``-tuned`` variants take their gains from package data ``ehss_rt/data/tuned_gains.json``
(written by ``ehss-rt tune``: ``{"pid": {...}, "dsc": {...}, "command": "...", ...}``);
while that file is missing or unusable they fall back to the paper's gains, and say so
in ``controller.gains_source``. ``nn-tuned`` and ``proposed-tuned`` take only the tuned
DSC's backstepping backbone (k1, k2, k3, alpha2, alpha3) and keep their own network
gains: on the same backbone, the comparison then shows what the networks add.
``proposed-robust`` takes its whole gain set, robust-adaptive options included, from the
file's ``"proposed-robust"`` entry (``ehss-rt tune --controllers proposed --robust N``).
"""

from __future__ import annotations

import json
from importlib import resources
from typing import TYPE_CHECKING, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.dsc import DSC, DSCGains
from ehss_rt.controllers.nn import NNBackstepping, NNGains
from ehss_rt.controllers.pid import PID, PIDGains
from ehss_rt.controllers.proposed import (
    NetworkGains,
    Proposed,
    ProposedGains,
    RBFBackstepping,
)  # fmt: skip
from ehss_rt.controllers.sysid import Sysid, SysidGains

if TYPE_CHECKING:
    from ehss_rt.config import Config

TUNED_GAINS_FILE = "tuned_gains.json"


class PIDTuned(PID):
    """PID (47) with gains found by `ehss-rt tune` on the SIL model."""

    name = "pid-tuned"


class DSCTuned(DSC):
    """DSC backstepping (48) with gains found by `ehss-rt tune` on the SIL model."""

    name = "dsc-tuned"


class NNTuned(NNBackstepping):
    """NN backstepping (49) on the tuned DSC's backbone gains."""

    name = "nn-tuned"


class ProposedTuned(Proposed):
    """The proposed controller (11)-(40) on the tuned DSC's backbone gains."""

    name = "proposed-tuned"


class ProposedRobust(Proposed):
    """The proposed controller (11)-(40) with a whole gain set, robust-adaptive options
    included, found by `ehss-rt tune --robust` over a plant family
    (docs/robust-control.md)."""

    name = "proposed-robust"


REGISTRY: dict[str, type[Controller]] = {
    "pid": PID,
    "pid-tuned": PIDTuned,
    "dsc": DSC,
    "dsc-tuned": DSCTuned,
    "nn": NNBackstepping,
    "nn-tuned": NNTuned,
    "proposed": Proposed,
    "proposed-tuned": ProposedTuned,
    "proposed-robust": ProposedRobust,
    "sysid": Sysid,  # the identification experiment (ehss-rt identify), not a tracking law
}

# the [controller.<section>] each name reads its (untuned) gains from
_SECTION = {
    "pid": "pid",
    "pid-tuned": "pid",
    "dsc": "dsc",
    "dsc-tuned": "dsc",
    "nn": "nn",
    "nn-tuned": "nn",
    "proposed": "proposed",
    "proposed-tuned": "proposed",
    "proposed-robust": "proposed",
    "sysid": "sysid",
}
BACKBONE = ("k1", "k2", "k3", "alpha2", "alpha3")
# tuned variants: the key in tuned_gains.json and the fields taken from it (None = all)
_TUNED: dict[str, tuple[str, tuple[str, ...] | None]] = {
    "pid-tuned": ("pid", None),
    "dsc-tuned": ("dsc", None),
    "nn-tuned": ("dsc", BACKBONE),
    "proposed-tuned": ("dsc", BACKBONE),
    "proposed-robust": ("proposed-robust", None),
}


class ControllerConfig(BaseModel):
    """``[controller]``: which law, the valve limit, the observer and one gains section
    per law (``[controller.pid]``, ``[controller.dsc]``, ...)."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("proposed", description="one of: " + ", ".join(REGISTRY))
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

    @field_validator("name")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in REGISTRY:
            raise ValueError(f"unknown controller {v!r}; known: {', '.join(REGISTRY)}")
        return v


def gains_model(name: str) -> type[BaseModel]:
    """The pydantic model (with bounds) a `set_gains` request for `name` must satisfy."""
    try:
        return REGISTRY[name].Gains
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(REGISTRY)}") from None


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


def make_controller(name: str, config: Config, dt: float) -> Controller:
    """Build controller `name` from the config's nominal model and gains sections."""
    cfg = config.controller
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(REGISTRY)}")
    cls = REGISTRY[name]
    section = _SECTION[name]
    if name in _TUNED:
        key, fields = _TUNED[name]
        tuned, source = load_tuned_gains(key)
        gains = cls.Gains()  # the paper's gains unless the tuned ones validate
        if tuned is not None:
            if fields is not None:  # backbone only, network gains from the config
                base = getattr(cfg, section).model_dump()
                tuned = {**base, **{f: tuned[f] for f in fields if f in tuned}}
                source += f"; {', '.join(fields)} from [{key}], rest from [controller.{section}]"
            try:
                gains = cls.Gains.model_validate(tuned)
            except ValidationError as exc:
                source = f"paper ({TUNED_GAINS_FILE} [{key}] out of bounds: {exc.errors()[0]})"
    else:
        gains = getattr(cfg, section)
        source = f"config [controller.{section}]"
    # the laws take (gains, nominal, dt, u_max); the registry is typed by their base
    if issubclass(cls, RBFBackstepping):  # both NN laws: the same networks
        assert isinstance(gains, NetworkGains)  # NNGains / ProposedGains
        ctrl: Controller = cls(gains, config.nominal, dt, cfg.u_max, cfg.network_layout)
    else:
        ctrl = cls(gains, config.nominal, dt, cfg.u_max)  # type: ignore[call-arg, arg-type]
    ctrl.gains_source = source
    return ctrl


__all__ = [
    "REGISTRY",
    "Controller",
    "ControllerConfig",
    "gains_model",
    "load_tuned_gains",
    "make_controller",
]
