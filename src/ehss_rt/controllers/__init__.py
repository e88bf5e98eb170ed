"""The controllers: the paper's four laws and the identification experiment.

    from ehss_rt.controllers import make_controller
    ctrl = make_controller("proposed", config, dt=0.001)
    u = ctrl.step(state, ref)

Two layers, so that reading a config or validating a request does not load the laws:
- `ehss_rt.controllers.gains`: the gains schemas, the names, the ``[controller]``
  section, tuned_gains.json (pydantic only);
- `ehss_rt.controllers.registry`: `REGISTRY` and `make_controller` (the laws and their
  kernels, numba-compiled where installed).

This package exports both; the registry's names are imported on first use (PEP 562), so
``from ehss_rt.controllers import ControllerConfig`` stays light.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ehss_rt.controllers.gains import (
    NAMES,
    ControllerConfig,
    gains_model,
    load_tuned_gains,
)  # fmt: skip

if TYPE_CHECKING:
    from ehss_rt.controllers.base import Controller
    from ehss_rt.controllers.registry import REGISTRY, make_controller

_LAZY = {"REGISTRY": "registry", "make_controller": "registry", "Controller": "base"}


def __getattr__(name: str) -> Any:
    mod = _LAZY.get(name)
    if mod is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"ehss_rt.controllers.{mod}"), name)


__all__ = [
    "NAMES",
    "REGISTRY",
    "Controller",
    "ControllerConfig",
    "gains_model",
    "load_tuned_gains",
    "make_controller",
]
