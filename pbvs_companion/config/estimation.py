"""Attitude, height and position estimation (owned by the Estimation/control issue)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from pbvs_companion.config._base import Section


class AttitudeConfig(Section):
    mode: Literal["paper", "ahrs", "joints_fc"] = "ahrs"


class HeightConfig(Section):
    reference: Literal["gnss", "takeoff"] = "gnss"
    takeoff_elevation_m: float | None = Field(default=None, ge=-500.0, le=9000.0)


class FilterConfig(Section):
    gate_probability: float = Field(default=0.999, gt=0.5, lt=1.0)
    coast_limit_s: float = Field(default=1.0, gt=0.0, le=30.0)


class EstimationConfig(Section):
    attitude: AttitudeConfig = AttitudeConfig()
    height: HeightConfig = HeightConfig()
    filter: FilterConfig = FilterConfig()
