"""The pinhole camera model (OpenCV intrinsics and distortion) and its JSON calibration file.

The file's format, written by ``pbvs-companion calibrate``, and the pixel convention (OpenCV's):
docs/vision.md, "Camera model and calibration file".
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError

if TYPE_CHECKING:
    from pbvs_companion.config.camera import CameraConfig

CALIBRATION_FORMAT = "pbvs-camera-calibration"
CALIBRATION_VERSION = 1
_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True, slots=True)
class PinholeCamera:
    """OpenCV pinhole intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` plus distortion."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    dist: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    rms_px: float = 0.0
    _K: NDArray[np.float64] = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        if self.width_px < 1 or self.height_px < 1:
            raise InputError(f"camera size must be positive, got {self.width_px}x{self.height_px}")
        if not (self.fx_px > 0.0 and self.fy_px > 0.0):
            raise InputError("camera focal lengths must be positive")
        if len(self.dist) not in _DIST_LENGTHS:
            raise InputError(f"distortion must have 4, 5, 8, 12 or 14 coefficients, got {len(self.dist)}")
        K = np.array([[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]])
        K.setflags(write=False)
        object.__setattr__(self, "_K", K)

    @property
    def K(self) -> NDArray[np.float64]:  # noqa: N802 (the textbook symbol)
        """The 3x3 intrinsic matrix (read-only)."""
        return self._K

    @property
    def dist_array(self) -> NDArray[np.float64]:
        """The distortion vector as OpenCV wants it, shape (n,)."""
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def has_distortion(self) -> bool:
        return any(abs(k) > 0.0 for k in self.dist)

    @property
    def size(self) -> tuple[int, int]:
        """``(width_px, height_px)``."""
        return self.width_px, self.height_px

    @classmethod
    def from_fov(cls, width_px: int, height_px: int, hfov_rad: float) -> PinholeCamera:
        """An ideal camera with square pixels and the principal point at the image centre."""
        f = 0.5 * width_px / math.tan(0.5 * hfov_rad)
        return cls(width_px, height_px, f, f, (width_px - 1) / 2.0, (height_px - 1) / 2.0)

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> PinholeCamera:
        """From the ``[camera]`` section; its ``calibration_file`` wins over the typed intrinsics."""
        if cfg.calibration_file is not None:
            return load_calibration(cfg.calibration_file)
        return cls(cfg.width_px, cfg.height_px, cfg.fx_px, cfg.fy_px, cfg.cx_px, cfg.cy_px, tuple(cfg.distortion), 0.0)

    def scaled(self, width_px: int, height_px: int) -> PinholeCamera:
        """The same camera at another resolution (same field of view)."""
        sx, sy = width_px / self.width_px, height_px / self.height_px
        return PinholeCamera(
            width_px,
            height_px,
            self.fx_px * sx,
            self.fy_px * sy,
            (self.cx_px + 0.5) * sx - 0.5,
            (self.cy_px + 0.5) * sy - 0.5,
            self.dist,
            self.rms_px,
        )

    def undistort_px(self, u: float, v: float) -> tuple[float, float]:
        """Raw (distorted) pixel to the ideal pinhole pixel of the same K."""
        if not self.has_distortion:
            return float(u), float(v)
        out = self.undistort_points(np.array([[u, v]], dtype=np.float64))
        return float(out[0, 0]), float(out[0, 1])

    def undistort_points(self, pts_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Raw pixels, shape (n, 2), to ideal pinhole pixels, shape (n, 2) (cv2.undistortPoints, P=K)."""
        pts = np.asarray(pts_px, dtype=np.float64).reshape(-1, 1, 2)
        if not self.has_distortion:
            return pts.reshape(-1, 2).copy()
        import cv2

        out = cv2.undistortPoints(
            pts,
            self.K,
            self.dist_array,
            P=self.K,
            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6),
        )
        return out.reshape(-1, 2)

    def distort_points(self, pts_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Ideal pinhole pixels, shape (n, 2), to raw (distorted) pixels, shape (n, 2)."""
        pts = np.asarray(pts_px, dtype=np.float64).reshape(-1, 2)
        if not self.has_distortion:
            return pts.copy()
        x = (pts[:, 0] - self.cx_px) / self.fx_px
        y = (pts[:, 1] - self.cy_px) / self.fy_px
        k = [*self.dist, *([0.0] * (8 - len(self.dist)))] if len(self.dist) < 8 else list(self.dist)
        k1, k2, p1, p2, k3, k4, k5, k6 = k[:8]
        s1, s2, s3, s4 = (k[8:12] + [0.0] * 4)[:4]
        r2 = x * x + y * y
        radial = (1 + k1 * r2 + k2 * r2**2 + k3 * r2**3) / (1 + k4 * r2 + k5 * r2**2 + k6 * r2**3)
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r2**2
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r2**2
        return np.stack([xd * self.fx_px + self.cx_px, yd * self.fy_px + self.cy_px], axis=1)

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "format": CALIBRATION_FORMAT,
            "version": CALIBRATION_VERSION,
            "width": self.width_px,
            "height": self.height_px,
            "fx": self.fx_px,
            "fy": self.fy_px,
            "cx": self.cx_px,
            "cy": self.cy_px,
            "dist": list(self.dist),
            "rms": self.rms_px,
        }


def save_calibration(camera: PinholeCamera, path: str | Path) -> None:
    """Write the calibration file (see the module docstring)."""
    Path(path).write_text(json.dumps(camera.to_json_dict(), indent=2) + "\n", encoding="utf-8")


def parse_calibration(data: Any, source: str = "calibration") -> PinholeCamera:
    """Validate a parsed calibration document; raise InputError naming the bad key."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: not a JSON object")
    if data.get("format", CALIBRATION_FORMAT) != CALIBRATION_FORMAT:
        raise InputError(f"{source}: format is not {CALIBRATION_FORMAT!r}")
    if data.get("version", CALIBRATION_VERSION) != CALIBRATION_VERSION:
        raise InputError(f"{source}: unsupported version {data.get('version')!r}")
    try:
        width = data["width"]
        height = data["height"]
        if not (isinstance(width, int) and isinstance(height, int)):
            raise InputError(f"{source}: width and height must be integers")
        values = [float(data[k]) for k in ("fx", "fy", "cx", "cy")]
        dist = tuple(float(k) for k in data.get("dist", [0.0] * 5))
        rms = float(data.get("rms", 0.0))
    except KeyError as exc:
        raise InputError(f"{source}: missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise InputError(f"{source}: bad value: {exc}") from None
    if not all(math.isfinite(v) for v in [*values, *dist, rms]):
        raise InputError(f"{source}: values must be finite")
    return PinholeCamera(width, height, *values, dist, rms)


def load_calibration(path: str | Path) -> PinholeCamera:
    """Read a calibration file; raise InputError with a one-line reason."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: cannot read calibration: {exc}") from None
    return parse_calibration(data, str(path))
