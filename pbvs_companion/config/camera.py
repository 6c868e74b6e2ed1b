"""The camera: intrinsics, distortion, mounting and frame source (docs/vision.md, docs/deploy.md)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from pbvs_companion.config._base import Section, non_negative, positive

# What a pinhole model with OpenCV's 5-coefficient distortion describes: no fisheye (past about
# 160 deg a rectilinear projection needs an infinite image), and a focal length that resolves a
# landmark (a 64 px wide thermal core at 50 deg is 69 px).
MIN_FOCAL_PX = 50.0
MAX_FOV_DEG = 160.0
MIN_FOV_DEG = 0.5
_MAX_ASPECT = 2.0
# Real lenses' decentring terms are 1e-3; 0.1 already shears the image by a tenth of its size.
_MAX_TANGENTIAL = 0.1

LeverArmM = Annotated[float, Field(ge=-10.0, le=10.0)]
DistortionCoefficient = Annotated[float, Field(ge=-1000.0, le=1000.0)]
# OpenCV's (k1, k2, p1, p2, k3), the model the fix takes.
Distortion5 = tuple[
    DistortionCoefficient, DistortionCoefficient, DistortionCoefficient, DistortionCoefficient, DistortionCoefficient
]


def pinhole_problems(
    width_px: int,
    height_px: int,
    fx_px: float,
    fy_px: float,
    cx_px: float,
    cy_px: float,
    dist: Sequence[float] = (),
) -> list[str]:
    """Why these intrinsics cannot be a real camera (empty if they can): focal length, field of
    view, principal point and a distortion that folds the image over before its corners."""
    values = (fx_px, fy_px, cx_px, cy_px, *dist)
    if not all(math.isfinite(v) for v in values):
        return ["intrinsics and distortion must be finite"]
    problems = []
    for axis, f, size in (("fx_px", fx_px, width_px), ("fy_px", fy_px, height_px)):
        if f < MIN_FOCAL_PX:
            problems.append(f"{axis} {f:g} is below {MIN_FOCAL_PX:g} px: no landmark is resolved")
            continue
        fov_deg = math.degrees(2.0 * math.atan(0.5 * size / f))
        if not MIN_FOV_DEG <= fov_deg <= MAX_FOV_DEG:
            problems.append(
                f"{axis} {f:g} gives a {fov_deg:.2f} deg field of view over {size} px "
                f"(a pinhole camera spans {MIN_FOV_DEG:g}-{MAX_FOV_DEG:g} deg)"
            )
    if fx_px >= MIN_FOCAL_PX and fy_px >= MIN_FOCAL_PX and not 1.0 / _MAX_ASPECT <= fy_px / fx_px <= _MAX_ASPECT:
        problems.append(f"fy_px / fx_px = {fy_px / fx_px:.3g}: pixels are not that far from square")
    if not (0.0 <= cx_px <= width_px - 1 and 0.0 <= cy_px <= height_px - 1):
        problems.append(f"principal point ({cx_px:g}, {cy_px:g}) is outside the {width_px}x{height_px} image")
    if dist and not problems:
        problems += _distortion_problems(width_px, height_px, fx_px, fy_px, cx_px, cy_px, dist)
    return problems


def _distortion_problems(
    width_px: int, height_px: int, fx_px: float, fy_px: float, cx_px: float, cy_px: float, dist: Sequence[float]
) -> list[str]:
    k = [*dist, 0.0, 0.0, 0.0, 0.0, 0.0][:5]
    k1, k2, p1, p2, k3 = k
    if abs(p1) > _MAX_TANGENTIAL or abs(p2) > _MAX_TANGENTIAL:
        return [f"tangential distortion p1, p2 beyond +-{_MAX_TANGENTIAL:g}"]
    if len(dist) > 5 and any(dist[5:]):
        return []  # the rational/thin-prism models are the calibration's; the fix refuses them itself
    # The radial model must grow monotonically out to the image's farthest corner, or two rays
    # land on one pixel and undistortion has no answer there.
    corners_x = np.array([0.0, width_px - 1.0]) - cx_px
    corners_y = np.array([0.0, height_px - 1.0]) - cy_px
    rd_max = float(np.hypot(np.max(np.abs(corners_x)) / fx_px, np.max(np.abs(corners_y)) / fy_px))
    r = np.linspace(0.0, 4.0 * rd_max, 4001)
    r2 = r * r
    rd = r * (1.0 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2)
    reached = np.nonzero(rd >= rd_max)[0]
    if reached.size == 0 or np.any(np.diff(rd[: reached[0] + 1]) <= 0.0):
        return ["radial distortion k1, k2, k3 folds the image over before its corners"]
    return []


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
    fx_px: float = Field(default=2058.9, ge=MIN_FOCAL_PX, le=1e6, description="default: HFOV 50 deg at 1920 px")
    fy_px: float = Field(default=2058.9, ge=MIN_FOCAL_PX, le=1e6)
    cx_px: float = non_negative(959.5, le=16384.0)
    cy_px: float = non_negative(539.5, le=16384.0)
    distortion: Distortion5 = (0.0, 0.0, 0.0, 0.0, 0.0)
    calibration_file: Path | None = Field(default=None, description="overrides the intrinsics above")
    lever_arm_body_m: tuple[LeverArmM, LeverArmM, LeverArmM] = (0.0, 0.0, 0.0)
    frame_rate_hz: float = positive(30.0, le=240.0)
    latency_ms: float = non_negative(60.0, le=1000.0, description="exposure to capture-timestamp delay")
    exposure_ms: float = non_negative(
        5.0,
        le=200.0,
        description="shutter time: the gyro predicts the motion blur over it (0: unknown)",
    )
    timestamp_source: Literal["arrival", "driver"] = Field(
        default="arrival", description="capture time: arrival in this process, or the driver's (V4L2) buffer stamp"
    )
    stall_timeout_s: float = positive(1.0, le=60.0, description="no frame this long: camera down")

    @model_validator(mode="after")
    def _a_real_camera(self) -> CameraConfig:
        if self.calibration_file is None:  # else the file's intrinsics are checked at start-up
            problems = pinhole_problems(
                self.width_px, self.height_px, self.fx_px, self.fy_px, self.cx_px, self.cy_px, self.distortion
            )
            if problems:
                raise ValueError("; ".join(problems))
        if self.exposure_ms * self.frame_rate_hz > 1000.0:
            raise ValueError("exposure_ms is longer than a frame at frame_rate_hz")
        return self
