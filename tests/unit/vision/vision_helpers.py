"""Shared helpers for the vision tests: a camera and a look-at pose for the renderer."""

from __future__ import annotations

import math

import cv2
import numpy as np

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.render import RenderedFrame, Scene, render_frame

cv2.setNumThreads(1)

CAMERA = PinholeCamera(1920, 1080, 2058.9, 2058.9, 959.5, 539.5)


def look_at(
    scene: Scene,
    *,
    tilt_deg: float = 0.0,
    azimuth_deg: float = 0.0,
    roll_deg: float = 0.0,
    distance_m: float = 10.0,
    target_ne: tuple[float, float] = (0.0, 0.0),
    offset_px: tuple[float, float] = (0.0, 0.0),
    camera: PinholeCamera = CAMERA,
    blur_motion_px: tuple[float, float] = (0.0, 0.0),
    noise_sigma: float = 0.0,
    seed: int = 0,
) -> RenderedFrame:
    """Render with the optical axis on ``target_ne`` from ``distance_m``, then turned so the target
    lands ``offset_px`` from the principal point."""
    R = camera_to_ned(math.radians(roll_deg), math.radians(tilt_deg), math.radians(azimuth_deg))
    target = np.array([target_ne[0], target_ne[1], 0.0])
    pos = target - distance_m * R[:, 2]
    # Turn the camera about its own axes so that the target moves by offset_px in the image.
    ax = math.atan2(offset_px[0], camera.fx_px)
    ay = math.atan2(offset_px[1], camera.fy_px)
    c, s = math.cos(-ax), math.sin(-ax)
    Ry = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    c, s = math.cos(ay), math.sin(ay)
    Rx = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    R = R @ Ry @ Rx
    return render_frame(
        scene, camera, R, pos, np.random.default_rng(seed), blur_motion_px=blur_motion_px, noise_sigma=noise_sigma
    )


def center_error_px(det_center: tuple[float, float], truth: tuple[float, float]) -> float:
    return math.hypot(det_center[0] - truth[0], det_center[1] - truth[1])
