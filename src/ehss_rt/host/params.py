"""`--param NAME=VALUE` for a registry reference, checked before anything is sent: a
value that is not a finite number (or a JSON list of them), or a name the reference
does not take, is refused naming the accepted parameters and their units."""

from __future__ import annotations

import inspect
import json
import math
from typing import Any

from ehss_rt.reference import _REGISTRY, REFERENCE_NAMES

# The units of the registry's parameters (ehss_rt.reference: positions in metres).
UNITS = {
    "value": "m", "amplitude": "m", "offset": "m", "frequency": "Hz", "phase": "rad",
    "amplitudes": "list of m", "omegas": "list of rad/s", "phases": "list of rad",
    "period": "s", "rise_time": "s", "t0": "s",
}


class ParamError(ValueError):
    """A --param the host refuses before sending (the message says the fix)."""


def accepted(reference: str) -> dict[str, str]:
    """{parameter: unit} of a registry reference."""
    ctor, _ = _REGISTRY[reference]
    names = [p for p in inspect.signature(ctor).parameters if p != "self"]
    return {n: UNITS.get(n, "?") for n in names}


def _listing(reference: str) -> str:
    return ", ".join(f"{k} [{u}]" for k, u in accepted(reference).items())


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except ValueError:
        return None
    return v if math.isfinite(v) else None


def parse_params(reference: str, items: list[str]) -> dict[str, Any]:
    """--param items -> the spec's params, or ParamError saying what is wrong."""
    if reference not in _REGISTRY:
        raise ParamError(f"--reference {reference!r}: unknown; known: "
                         f"{', '.join(n for n in REFERENCE_NAMES if n != 'waypoints')} "
                         "(waypoints: use --waypoints FILE)")
    out: dict[str, Any] = {}
    for it in items:
        k, sep, v = it.partition("=")
        k, v = k.strip(), v.strip()
        if not sep or not k:
            raise ParamError(f"--param {it!r}: use NAME=VALUE; {reference} takes "
                             f"{_listing(reference)}")
        if k not in accepted(reference):
            raise ParamError(f"--param {k}: {reference} has no parameter {k!r}; it takes "
                             f"{_listing(reference)}")
        unit = UNITS.get(k, "")
        if v.startswith("["):
            try:
                vals = json.loads(v)
            except json.JSONDecodeError:
                vals = None
            if not (isinstance(vals, list) and vals and all(
                    isinstance(x, int | float) and not isinstance(x, bool)
                    and math.isfinite(x) for x in vals)):
                raise ParamError(f"--param {k}={v}: not a list of finite numbers "
                                 f"(e.g. {k}=[0.005,0.002]) [{unit}]")
            out[k] = [float(x) for x in vals]
            continue
        num = _number(v)
        if num is None:
            raise ParamError(f"--param {k}={v}: not a finite number; give {k} in {unit} "
                             f"(e.g. {k}=0.002)")
        out[k] = num
    return out


__all__ = ["UNITS", "ParamError", "accepted", "parse_params"]
