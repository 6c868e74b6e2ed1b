"""Shared helpers for the vision tests: the paper camera, the renderer's look-at pose, one OpenCV thread."""

from __future__ import annotations

import math

import cv2

from pbvs_companion.sim.render import PAPER_CAMERA, look_at

cv2.setNumThreads(1)

CAMERA = PAPER_CAMERA
__all__ = ["CAMERA", "center_error_px", "look_at"]


def center_error_px(det_center: tuple[float, float], truth: tuple[float, float]) -> float:
    return math.hypot(det_center[0] - truth[0], det_center[1] - truth[1])
