"""The flight-controller link, GNSS monitor and outputs (owned by the Flight-controller issue)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from pbvs_companion.config._base import Section


class GnssMonitorConfig(Section):
    hdop_engage: float = Field(default=10.0, gt=0.0, le=99.0)
    hdop_release: float = Field(default=5.0, gt=0.0, le=99.0)
    hacc_engage_m: float = Field(default=5.0, gt=0.0, le=1000.0)
    hacc_release_m: float = Field(default=2.5, gt=0.0, le=1000.0)
    release_dwell_s: float = Field(default=5.0, ge=0.0, le=600.0)


class OutputConfig(Section):
    mode: Literal["gps_input", "vision_position", "global_position_sensor"] = "gps_input"
    rate_hz: float = Field(default=10.0, gt=0.0, le=100.0)
    max_fix_age_ms: float = Field(default=250.0, gt=0.0, le=2000.0)


class FcConfig(Section):
    endpoint: str = Field(default="serial:/dev/ttyAMA0:921600", min_length=1)
    signing_key_file: Path | None = None
    gnss: GnssMonitorConfig = GnssMonitorConfig()
    output: OutputConfig = OutputConfig()
