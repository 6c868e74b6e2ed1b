"""The visual-servo rate controller (owned by the Estimation/control issue)."""

from __future__ import annotations

from pydantic import Field

from pbvs_companion.config._base import Section


class ServoConfig(Section):
    max_rate_deg_s: float = Field(default=180.0, gt=0.0, le=1000.0)
    max_accel_deg_s2: float = Field(default=2000.0, gt=0.0, le=100000.0)
