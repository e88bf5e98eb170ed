"""Schemas of the simulated "true" plant, its disturbances and sensors, and the two
built-in study scenarios (owner: plant work).

The controller's model is ``[nominal]`` (plain HydraulicParams). ``[plant]`` is the plant
that the simulation integrates: the same eq. (1)-(5) keys plus what a real rig has and
the paper leaves out (spool lag, Coulomb friction, end stops). Keeping the two apart is
what lets a scenario have model mismatch.
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from ehss_rt.model import HydraulicParams


class PlantConfig(HydraulicParams):
    """``[plant]``: eq. (1)-(5) parameters of the true plant plus real-rig effects.

    Defaults are the paper's ideal plant: no spool lag, no Coulomb friction, a stroke
    long enough never to be reached by the paper's signals.
    """

    tau_v: float = Field(
        0.0, ge=0, description="valve spool time constant [s]; 0 = static valve, eq. (1)"
    )
    # Fc, v_s: the true friction (HydraulicParams' fields, here the plant's)
    # Vt = 9e-5 m^3 over A = 3e-4 m^2 is a 0.3 m stroke; centre at y = 0.
    y_min: float = Field(-0.15, description="lower end stop [m]")
    y_max: float = Field(0.15, description="upper end stop [m]")
    k_stop: float = Field(1e8, gt=0, description="end-stop contact stiffness [N/m]")
    c_stop: float = Field(1e5, ge=0, description="end-stop contact damping [N s/m]")
    u_max: float = Field(10.0, gt=0, description="valve input range |u| <= u_max [V]")
    substeps: int = Field(1, ge=1, le=100, description="RK4 substeps per plant.step")

    @model_validator(mode="after")
    def _stroke(self) -> PlantConfig:
        if not self.y_min < self.y_max:
            raise ValueError(f"y_min ({self.y_min}) must be below y_max ({self.y_max})")
        return self


class LoadStep(BaseModel):
    """A step of the load force: F_L jumps by dF at time t (and stays)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    t: float = Field(ge=0, description="time of the step [s]")
    dF: float = Field(description="size of the step [N]")


class DisturbanceConfig(BaseModel):
    """``[disturbance]``: the load force of eq. (4),
    F_L(t) = F0 + F_amp sin(2 pi F_freq t + F_phase) + sum of steps with t_i <= t."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    F0: float = Field(0.0, description="constant load force [N]")
    F_amp: float = Field(0.0, ge=0, description="sinusoidal load amplitude [N]")
    F_freq: float = Field(0.0, ge=0, description="sinusoidal load frequency [Hz]")
    F_phase: float = Field(0.0, description="sinusoidal load phase [rad]")
    steps: list[LoadStep] = Field(default_factory=list, description="load steps")


class SensorConfig(BaseModel):
    """``[sensor]``: what the position and pressure transducers add.

    Noise is Gaussian with the given standard deviation, then the value is quantised to
    the given resolution (0 = none). Pressures end clipped to the transducer's range
    [0, Ps] of the true plant.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    x_noise_std: float = Field(0.0, ge=0, description="position noise std [m]")
    x_quant: float = Field(0.0, ge=0, description="position resolution [m]")
    p_noise_std: float = Field(0.0, ge=0, description="chamber pressure noise std [Pa]")
    p_quant: float = Field(0.0, ge=0, description="chamber pressure resolution [Pa]")
    load_cell: bool = Field(False, description="measure F_L (else Measurement.force = NaN)")
    f_noise_std: float = Field(0.0, ge=0, description="load cell noise std [N]")
    seed: int = Field(0, ge=0, description="seed of the sensor noise generator")


# --- The study scenarios ------------------------------------------------------------
# Each is a set of config sections (as a TOML file would give them). A user's --config
# file is laid over the preset key by key, so it can change one parameter of a scenario.

_PAPER = HydraulicParams()

SCENARIOS: dict[str, dict[str, Any]] = {
    # The paper's Section 4 case: controller model = true plant, F_L = 0, no friction,
    # no spool lag. Sensors only quantise (any digital rig does): 1 um, 5 kPa.
    "nominal": {
        "plant": {},
        "nominal": {},
        "disturbance": {},
        "sensor": {"x_quant": 1e-6, "p_quant": 5e3},
    },
    # A rig that is not the model: the controller keeps the paper's nominal parameters
    # while the true plant has a softer oil (entrained air), doubled damping and
    # leakage, 20 % more moving mass, seal friction, a 3 ms valve spool, a time-varying
    # load with an abrupt step, and noisy transducers.
    "uncertain": {
        "plant": {
            "beta_e": 0.6 * _PAPER.beta_e,  # -40 %
            "B": 2.0 * _PAPER.B,  # +100 %
            "Ctl": 2.0 * _PAPER.Ctl,  # +100 %
            "m": 1.2 * _PAPER.m,  # +20 %
            "Fc": 300.0,
            "v_s": 1e-3,
            "tau_v": 3e-3,
        },
        "nominal": {},
        "disturbance": {
            "F0": 500.0,
            "F_amp": 300.0,
            "F_freq": 0.5,
            "steps": [{"t": 3.0, "dF": 1000.0}],
        },
        "sensor": {
            "x_noise_std": 2e-6,
            "x_quant": 1e-6,
            "p_noise_std": 2e4,
            "p_quant": 5e3,
            "seed": 1,
        },
    },
}

SCENARIO_NAMES: tuple[str, ...] = tuple(SCENARIOS)


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """`base` with `over` laid on top, recursively for tables (lists are replaced)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def scenario_sections(name: str) -> dict[str, Any]:
    """A copy of a scenario's config sections; unknown names are one clear error."""
    try:
        return copy.deepcopy(SCENARIOS[name])
    except KeyError:
        raise ValueError(
            f"scenario: unknown scenario {name!r}; known: {list(SCENARIO_NAMES)}"
        ) from None
