"""The laws by name: `make_controller` builds one from a config (this module imports the
laws, and so their kernels: numba-compiled where installed).

    from ehss_rt.controllers import make_controller
    ctrl = make_controller("proposed", config, dt=0.001)
    u = ctrl.step(state, ref)

The ``-tuned`` variants take their gains from package data ``ehss_rt/data/tuned_gains.json``
(written by ``ehss-rt tune``: ``{"pid": {...}, "dsc": {...}, "command": "...", ...}``);
while that file is missing or unusable they fall back to the paper's gains, and say so
in ``controller.gains_source``. ``nn-tuned`` and ``proposed-tuned`` take only the tuned
DSC's backstepping backbone (k1, k2, k3, alpha2, alpha3) and keep their own network
gains: on the same backbone, the comparison then shows what the networks add.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from pydantic import ValidationError

from ehss_rt.controllers.base import Controller
from ehss_rt.controllers.dsc import DSC
from ehss_rt.controllers.gains import (
    NAMES,
    SECTION,
    TUNED,
    TUNED_GAINS_FILE,
    NetworkGains,
    load_tuned_gains,
)  # fmt: skip
from ehss_rt.controllers.nn import NNBackstepping
from ehss_rt.controllers.pid import PID
from ehss_rt.controllers.proposed import Proposed, RBFBackstepping
from ehss_rt.controllers.sysid import Sysid
from ehss_rt.controllers.tuned import missing_note

if TYPE_CHECKING:
    from ehss_rt.config import Config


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


class PIDRobust(PID):
    """PID (47) tuned like proposed-robust: same objective, plants and budget."""

    name = "pid-robust"


class DSCRobust(DSC):
    """DSC backstepping (48) tuned like proposed-robust: same objective, plants, budget."""

    name = "dsc-robust"


class NNRobust(NNBackstepping):
    """NN backstepping (49) with the robust-adaptive options, its whole gain set tuned
    like proposed-robust: same objective, plants and budget."""

    name = "nn-robust"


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
    "pid-robust": PIDRobust,
    "dsc-robust": DSCRobust,
    "nn-robust": NNRobust,
    "sysid": Sysid,  # the identification experiment (ehss-rt identify), not a tracking law
}
# gains.NAMES is this registry's key list for importers that must not load the laws
assert tuple(REGISTRY) == NAMES, "controllers.gains.NAMES and REGISTRY disagree"


def make_controller(name: str, config: Config, dt: float) -> Controller:
    """Build controller `name` from the config's nominal model and gains sections."""
    cfg = config.controller
    if name not in REGISTRY:
        raise ValueError(f"unknown controller {name!r}; known: {', '.join(REGISTRY)}")
    cls = REGISTRY[name]
    section = SECTION[name]
    if name in TUNED:
        key, fields = TUNED[name]
        rig_tuned = getattr(cfg.tuned, key, None)  # this rig's, else the paper plant's
        if rig_tuned is not None:
            tuned = rig_tuned.model_dump()
            source = f"tuned ([controller.tuned.{key}], made by: {cfg.tuned.made_by or '?'})"
        else:
            tuned, source = load_tuned_gains(key)
            source += missing_note(config)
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


__all__ = ["REGISTRY", "make_controller"]
