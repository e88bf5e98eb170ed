"""Schemas of the simulated "true" plant, its disturbances and sensors (owner: plant work)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from ehss_rt.model import HydraulicParams


class PlantConfig(HydraulicParams):
    """STUB: HydraulicParams plus what a real rig has (spool lag, friction, stroke)."""


class DisturbanceConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SensorConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
