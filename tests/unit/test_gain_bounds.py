"""The measured gain maxima (controllers/bounds.py, data/gain_bounds.json) guard what
reaches a valve: the service's config at start; offline studies may go beyond them."""

from __future__ import annotations

import pytest
from ehss_sim.sim_rig import SimRig

from ehss_rt.config import ConfigError, config_from_dict
from ehss_rt.controllers import gains_model, load_tuned_gains
from ehss_rt.controllers.bounds import measured_bounds, out_of_bounds
from ehss_rt.controllers.gains import ROBUST_OPTIONS
from ehss_rt.service import Service


def test_every_float_gain_has_a_maximum_inside_the_schema_and_above_the_known_sets() -> None:
    b = measured_bounds()
    assert set(b) == {"pid", "dsc", "nn", "proposed"}
    tuned = {"pid": load_tuned_gains("pid")[0], "dsc": load_tuned_gains("dsc")[0]}
    for law, per in b.items():
        model = gains_model(law)
        floats = {n for n, f in model.model_fields.items()
                  if f.annotation is float and n not in ROBUST_OPTIONS}  # fmt: skip
        assert set(per) == floats, law
        paper = model().model_dump()
        for g, hi in per.items():
            le = next(m.le for m in model.model_fields[g].metadata if getattr(m, "le", None))
            assert paper[g] <= hi <= le, (law, g)
        known = tuned["pid" if law == "pid" else "dsc"] or {}
        assert out_of_bounds(law, {g: v for g, v in known.items() if g in per}) == ""


def test_out_of_bounds_names_the_gain_value_and_maximum() -> None:
    hi = measured_bounds()["proposed"]["gamma1"]
    assert out_of_bounds("proposed-tuned", {"gamma1": hi}) == ""
    why = out_of_bounds("proposed-tuned", {"gamma1": 5120.0, "saturation_compensation": True})
    assert why.startswith(f"gamma1 = 5120 is above its measured stability maximum {hi:g}")


def test_service_refuses_a_config_beyond_a_maximum_unless_switched_off() -> None:
    over = {"controller": {"proposed": {"gamma2": 5120.0}}, "loop": {"mode": "lockstep"}}
    cfg = config_from_dict(over)  # the schema allows it (offline studies may run it)
    with pytest.raises(ConfigError, match=r"controller\.proposed\.gamma2 = 5120 is above"):
        Service(cfg, SimRig.from_config(cfg))
    cfg = config_from_dict({**over, "controller": {**over["controller"],
                                                   "measured_gain_bounds": False}})
    Service(cfg, SimRig.from_config(cfg))  # built: the user took the bounds off
