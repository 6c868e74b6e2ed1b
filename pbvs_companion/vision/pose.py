"""The landmark's range from its apparent size: solvePnP on the four outer corners of a detection.

The range bounds the barometer's drift in the height filter (docs/vision.md, docs/estimation.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.messages import Detection

# Corner noise assumed for the range's 1-sigma when the fit itself is better than this.
_MIN_CORNER_SIGMA_PX = 0.3
# Fits whose corners miss by more than this are not a planar rectangle of the given size.
_MAX_REPROJECTION_PX = 3.0


@dataclass(frozen=True, slots=True)
class LandmarkRange:
    """The landmark centre in the camera frame (m, shape (3,)) and its distance with 1-sigma."""

    t_ns: int
    position_cam_m: NDArray[np.float64]
    range_m: float
    sigma_range_m: float
    reprojection_px: float


def landmark_range(
    detection: Detection,
    width_m: float,
    height_m: float,
    camera_matrix: NDArray[np.float64],
    distortion: NDArray[np.float64],
    down_cam: NDArray[np.float64] | None = None,
) -> LandmarkRange | None:
    """Range to a flat ``width_m`` x ``height_m`` landmark from its four image corners, or None.

    ``down_cam`` (unit vector, camera frame) is the vertical from the attitude estimate. A nearly
    square board seen obliquely fits its turned-by-90-degrees twin almost as well as itself; the
    fit whose plane is level (normal along ``down_cam``) is the right one.
    """
    if len(detection.corners_px) != 4:
        return None
    image = np.asarray(detection.corners_px, dtype=np.float64).reshape(4, 2)
    w2, h2 = width_m / 2.0, height_m / 2.0
    shapes = [np.array([[-w2, -h2, 0.0], [w2, -h2, 0.0], [w2, h2, 0.0], [-w2, h2, 0.0]])]
    if width_m != height_m:
        shapes.append(np.array([[-h2, -w2, 0.0], [h2, -w2, 0.0], [h2, w2, 0.0], [-h2, w2, 0.0]]))
    candidates: list[tuple[float, float, NDArray[np.float64]]] = []
    for obj in shapes:
        for shift in range(4 if width_m != height_m else 1):
            pts = np.roll(obj, shift, axis=0)
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(pts, image, camera_matrix, distortion, flags=cv2.SOLVEPNP_IPPE)
            for k in range(n):
                t_cam = tvecs[k].reshape(3)
                if t_cam[2] <= 0.0:
                    continue
                err = float(np.ravel(errs)[k]) if errs is not None else 0.0
                tilt_deg = 0.0
                if down_cam is not None:
                    R, _ = cv2.Rodrigues(rvecs[k])
                    normal = R[:, 2]  # the board's z axis in the camera frame
                    tilt_deg = math.degrees(math.acos(min(1.0, abs(float(normal @ down_cam)))))
                candidates.append((err, tilt_deg, t_cam))
    good = [c for c in candidates if c[0] <= _MAX_REPROJECTION_PX]
    if not good:
        return None
    # Among the fits that explain the corners, the level one; without an attitude, the best fit.
    err, _, t_cam = min(good, key=lambda c: (c[1], c[0]) if down_cam is not None else (c[0], 0.0))
    range_m = float(np.linalg.norm(t_cam))
    sides_px = np.linalg.norm(image - np.roll(image, 1, axis=0), axis=1)
    size_px = float(np.mean(sides_px))
    # Range ~ f * size / size_px: its relative error is the corners' relative error over the
    # landmark's apparent size, averaged over the four corners.
    sigma = range_m * max(err, _MIN_CORNER_SIGMA_PX) / (size_px * math.sqrt(2.0))
    return LandmarkRange(detection.t_ns, t_cam, range_m, sigma, err)
