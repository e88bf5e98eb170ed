"""References registry, `build_reference(spec)` and the ``[reference]`` config.

A spec is ``{"name": "<registry name>", "params": {...}}`` for the parametric signals, or
``{"name": "waypoints", "rate_hz": float, "points": [x0, x1, ...]}`` (metres) for a
host-uploaded trajectory. All positions are in metres, frequencies as named.

Paper signals (fixed presets; ``params`` may override any of their parameters):

==============  ===================================================================
sim-multisine   5 sin(5 t) + 2 sin(12.5 t) mm (Section 4, Fig. 4-5, Table 1)
sim-square      +-5 mm square, period 4 s, 0.4 s smoothed edges (Fig. 6, Table 2;
                amplitude and period are not given in the paper: our choice)
exp-sine        5 sin(2 pi t) mm (Section 5, Fig. 8-10)
exp-square      +-5 mm square, period 2 s, 0.4 s edges (Fig. 11-12; our choice)
exp-multisine   5 sin(0.1 pi t) + 4 sin(0.25 pi t) + 3 sin(0.45 pi t) mm (Fig. 13-14)
==============  ===================================================================

Generic: ``constant`` (value), ``sine`` (amplitude, frequency [Hz], phase, offset),
``multisine`` (amplitudes, omegas [rad/s], phases, offset), ``square`` (amplitude,
period, rise_time, t0, offset), ``waypoints``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ehss_rt.reference.base import Reference
from ehss_rt.reference.periodic import Constant, MultiSine, Sine
from ehss_rt.reference.square import Square
from ehss_rt.reference.waypoints import Waypoints

MM = 1e-3
PI = math.pi

# name -> (constructor, preset parameters). A preset's params can be overridden.
_REGISTRY: dict[str, tuple[Callable[..., Reference], dict[str, Any]]] = {
    "sim-multisine": (MultiSine, {"amplitudes": [5 * MM, 2 * MM], "omegas": [5.0, 12.5]}),
    "sim-square": (Square, {"amplitude": 5 * MM, "period": 4.0, "rise_time": 0.4, "t0": 0.5}),
    "exp-sine": (Sine, {"amplitude": 5 * MM, "frequency": 1.0}),
    "exp-square": (Square, {"amplitude": 5 * MM, "period": 2.0, "rise_time": 0.4, "t0": 0.5}),
    "exp-multisine": (
        MultiSine,
        {"amplitudes": [5 * MM, 4 * MM, 3 * MM], "omegas": [0.1 * PI, 0.25 * PI, 0.45 * PI]},
    ),
    "constant": (Constant, {"value": 0.0}),
    "sine": (Sine, {"amplitude": 5 * MM, "frequency": 1.0}),
    "multisine": (MultiSine, {"amplitudes": [5 * MM], "omegas": [5.0]}),
    "square": (Square, {"amplitude": 5 * MM, "period": 4.0, "rise_time": 0.4, "t0": 0.5}),
}
REFERENCE_NAMES: tuple[str, ...] = (*_REGISTRY, "waypoints")


class ReferenceConfig(BaseModel):
    """``[reference]``: which trajectory. Validated by building it once."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field("sim-multisine", description=f"one of {list(REFERENCE_NAMES)}")
    params: dict[str, Any] = Field(default_factory=dict, description="overrides of the preset")
    rate_hz: float | None = Field(None, gt=0, description="waypoints: knot rate [Hz]")
    points: list[float] | None = Field(None, description="waypoints: positions [m]")
    t0: float = Field(0.0, ge=0, description="waypoints: time of the first knot [s]")

    @model_validator(mode="after")
    def _buildable(self) -> ReferenceConfig:
        build_reference(self)  # raises ValueError naming the key
        return self


def _spec_dict(spec: Mapping[str, Any] | BaseModel) -> dict[str, Any]:
    if isinstance(spec, BaseModel):
        return spec.model_dump(exclude_none=True)
    return dict(spec)


def step_height(spec: Mapping[str, Any] | BaseModel) -> float | None:
    """Height of a square reference's steps (for the normalised indices), else None."""
    ref = build_reference(spec)
    return ref.step_height if isinstance(ref, Square) else None


def _finite_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def build_reference(spec: Mapping[str, Any] | BaseModel) -> Reference:
    """Build a Reference from a ReferenceConfig-like dict or model."""
    d = _spec_dict(spec)
    name = d.get("name", "sim-multisine")
    if not isinstance(name, str):
        raise ValueError(f"reference.name: must be a string, got {type(name).__name__}")
    if name == "waypoints":
        extra = set(d) - {"name", "rate_hz", "points", "t0", "params"}
        if extra or d.get("params"):
            raise ValueError(f"reference: waypoints take rate_hz, points, t0; got {sorted(extra)}")
        if d.get("rate_hz") is None:
            raise ValueError("reference.rate_hz: required for waypoints")
        pts = d.get("points")
        if not pts:
            raise ValueError("reference.points: waypoints need at least one point")
        if not isinstance(pts, list | tuple) or not all(_finite_number(x) for x in pts):
            raise ValueError("reference.points: every point must be a finite number [m]")
        if not (_finite_number(d["rate_hz"]) and _finite_number(d.get("t0", 0.0))):
            raise ValueError("reference.rate_hz: rate_hz and t0 must be finite numbers")
        try:
            return Waypoints(pts, float(d["rate_hz"]), float(d.get("t0", 0.0)))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"reference: {exc}") from None
    if name not in _REGISTRY:
        raise ValueError(
            f"reference.name: unknown reference {name!r}; known: {list(REFERENCE_NAMES)}"
        )
    if d.get("points") is not None or d.get("rate_hz") is not None:
        raise ValueError(
            f"reference.points: only the waypoints reference takes points, not {name!r}"
        )
    ctor, preset = _REGISTRY[name]
    user = d.get("params") or {}
    if not isinstance(user, Mapping):
        raise ValueError("reference.params: must be a table of parameters")
    for k, v in user.items():
        vals = v if isinstance(v, list | tuple) else [v]
        if not all(_finite_number(x) for x in vals):
            raise ValueError(f"reference.params.{k}: must be a finite number (or a list of them)")
    params = {**preset, **user}
    try:
        ref = ctor(**params)
    except TypeError:  # an unknown or missing parameter: say which ones it takes
        import inspect

        takes = [p for p in inspect.signature(ctor).parameters if p != "self"]
        raise ValueError(f"reference.params: {name!r} takes {takes}; got "
                         f"{sorted(user)}") from None
    except ValueError as exc:
        raise ValueError(f"reference.params: {name!r}: {exc}") from None
    ref.name = name
    return ref


__all__ = [
    "REFERENCE_NAMES",
    "Constant",
    "MultiSine",
    "Reference",
    "ReferenceConfig",
    "Sine",
    "Square",
    "Waypoints",
    "build_reference",
    "step_height",
]
