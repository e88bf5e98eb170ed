"""The gains' measured stability bounds (ehss_rt/data/gain_bounds.json, written by
`ehss-rt gain-bounds`; how they are measured: ehss_rt.apps.gain_bounds).

The pydantic gains models hold the schema's limits (a sign, Euler stability of the
filters, a round upper number); the measured bounds are tighter: beyond them a single
gain changed from a known-good set made a run of the comparison unstable. They guard
what reaches a valve: the service's config at start and every `set_gains` (host link
and service op). Offline studies (`compare`, `tune`, `robustness`) may explore the whole
schema range. ``[controller] measured_gain_bounds = false`` turns the check off (for a
rig whose own study says otherwise; the supervisor's divergence check still runs).
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

# the [controller.<section>] of each law name (tuned variants share their law's)
from ehss_rt.controllers.gains import SECTION

BOUNDS_FILE = "gain_bounds.json"


@cache
def measured_bounds() -> dict[str, dict[str, float]]:
    """{section: {gain: measured maximum}} from the package's gain_bounds.json ({} without
    it; lower limits are the schema's)."""
    try:
        text = resources.files("ehss_rt").joinpath("data", BOUNDS_FILE).read_text()
    except (FileNotFoundError, OSError):
        return {}
    data = json.loads(text)
    return {law: {g: float(e["max"]) for g, e in per.items()}
            for law, per in data["bounds"].items()}  # fmt: skip


def out_of_bounds(name: str, gains: dict[str, Any]) -> str:
    """'' if every float gain of law `name` in `gains` is inside its measured bound,
    else what is wrong, naming the gain, its value and the bound."""
    per = measured_bounds().get(SECTION.get(name, name), {})
    for g, v in gains.items():
        hi = per.get(g)
        if hi is None or isinstance(v, bool) or not isinstance(v, int | float):
            continue
        if not v <= hi:
            return (f"{g} = {v:g} is above its measured stability maximum {hi:g} "
                    f"(ehss_rt/data/{BOUNDS_FILE}, `ehss-rt gain-bounds`: one 2x step above "
                    "it, a run of the comparison diverged)")
    return ""
