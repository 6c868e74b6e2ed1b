"""The camera: intrinsics, distortion, mounting and frame source."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from pbvs_companion.config._base import Section


class CameraConfig(Section):
    """Pinhole intrinsics (OpenCV model) and where the camera sits on the airframe.

    ``lever_arm_body_m`` is the camera's optical centre relative to the UAV's centre of mass in
    the body frame (x forward, y right, z down): the paper's b_p2 (Eq. 11).
    """

    source: str = Field(
        default="0", min_length=1, description="V4L2 index/device, GStreamer pipeline, RTSP URL or file"
    )
    width_px: int = Field(default=1920, ge=16, le=16384)
    height_px: int = Field(default=1080, ge=16, le=16384)
    fx_px: float = Field(default=2058.9, gt=0.0, description="default: HFOV 50 deg at 1920 px")
    fy_px: float = Field(default=2058.9, gt=0.0)
    cx_px: float = Field(default=959.5)
    cy_px: float = Field(default=539.5)
    distortion: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    calibration_file: Path | None = Field(default=None, description="overrides the intrinsics above")
    lever_arm_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_rate_hz: float = Field(default=30.0, gt=0.0, le=240.0)
    latency_ms: float = Field(default=60.0, ge=0.0, le=1000.0, description="exposure to capture-timestamp delay")
    exposure_ms: float = Field(
        default=5.0,
        ge=0.0,
        le=200.0,
        description="shutter time: the gyro predicts the motion blur over it (0: unknown)",
    )
    timestamp_source: Literal["arrival", "driver"] = Field(
        default="arrival", description="capture time: arrival in this process, or the driver's (V4L2) buffer stamp"
    )
    stall_timeout_s: float = Field(default=1.0, gt=0.0, le=60.0, description="no frame this long: camera down")
