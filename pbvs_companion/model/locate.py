"""One fix from one set of angles: the whole PBVS model in one call (docs/model.md)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.model.camera import Intrinsics, normalize_pixel
from pbvs_companion.model.geodesy import GeodesyModel, landmark_to_uav
from pbvs_companion.model.los import solve_line_of_sight
from pbvs_companion.model.uncertainty import ne_covariance


@dataclass(frozen=True, slots=True)
class Sigmas:
    """1-sigma of the inputs of a fix."""

    tilt_rad: float = 0.0
    azimuth_rad: float = 0.0
    roll_rad: float = 0.0
    height_m: float = 0.0
    pixel_px: float = 0.0
    # d(height error)/d(tilt error): a height from landmark ranges shares the tilt's error.
    height_per_tilt_m_rad: float = 0.0
    # The share of ``tilt_rad`` that wanders over seconds (at most ``tilt_rad``): an AHRS's tilt
    # error is its accelerometer reference's, low-passed by its gain (docs/estimation.md).
    tilt_slow_rad: float = 0.0


@dataclass(frozen=True, slots=True)
class LocateResult:
    """A fix. ``north_m``/``east_m`` are the UAV's offset from the landmark in the landmark's frame."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    north_m: float
    east_m: float
    ground_range_m: float
    bearing_from_landmark_rad: float
    cov_ne_m2: NDArray[np.float64] | None
    model: GeodesyModel
    # The fix's north/east displacement (m) per 1-sigma error of the azimuth (column 0), of the
    # height's own part (column 1) and of the tilt's slow part (column 2, with the height's share
    # of it), shape (2, 3): the inputs whose errors wander over seconds and which averaging fixes
    # cannot remove. Their share of ``cov_ne_m2`` is ``slow @ slow.T``.
    slow_ne_m: NDArray[np.float64] | None = None


def locate(
    landmark_lat_deg: float,
    landmark_lon_deg: float,
    landmark_alt_m: float,
    height_above_landmark_m: float,
    tilt_rad: float,
    azimuth_rad: float,
    *,
    roll_rad: float = 0.0,
    pixel_px: tuple[float, float] | None = None,
    intrinsics: Intrinsics | None = None,
    lever_arm_body_m: tuple[float, float, float] | NDArray[np.float64] = (0.0, 0.0, 0.0),
    R_nb: NDArray[np.float64] | None = None,
    model: GeodesyModel = "wgs84",
    sigmas: Sigmas | None = None,
) -> LocateResult:
    """Solve the UAV's position from the camera's true-north angles and its height above the landmark.

    ``height_above_landmark_m`` is the camera's (the barometer is on the gimbal); the result is the
    UAV body origin, shifted by the lever arm. Raises InputError/GeometryError on bad input.
    """
    if not 0.0 <= tilt_rad < math.pi / 2.0:
        raise InputError("tilt must be in [0, 90) degrees from nadir")
    if pixel_px is not None:
        if intrinsics is None:
            raise InputError("a pixel needs the camera intrinsics")
        normalized = normalize_pixel(pixel_px[0], pixel_px[1], intrinsics)
    else:
        normalized = (0.0, 0.0)
    los = solve_line_of_sight(
        roll_rad,
        tilt_rad,
        azimuth_rad,
        height_above_landmark_m,
        normalized_xy=normalized,
        lever_arm_body_m=lever_arm_body_m,
        R_nb=R_nb,
    )
    range_m = math.hypot(los.north_m, los.east_m)
    look_rad = math.atan2(-los.east_m, -los.north_m)
    lat, lon, bearing = landmark_to_uav(landmark_lat_deg, landmark_lon_deg, range_m, look_rad, model)

    cov = slow = None
    if sigmas is not None:
        cov_local = ne_covariance(
            los.jacobian_ne,
            sigma_roll_rad=sigmas.roll_rad,
            sigma_tilt_rad=sigmas.tilt_rad,
            sigma_azimuth_rad=sigmas.azimuth_rad,
            sigma_height_m=sigmas.height_m,
            sigma_pixel_px=sigmas.pixel_px if intrinsics is not None else 0.0,
            intrinsics=intrinsics,
            height_per_tilt_m_rad=sigmas.height_per_tilt_m_rad,
        )
        # The UAV's north differs from the landmark's by the meridian convergence.
        gamma = bearing - (look_rad + math.pi)
        c, s = math.cos(gamma), math.sin(gamma)
        rot = np.array([[c, -s], [s, c]])
        cov = rot @ cov_local @ rot.T
        J = np.asarray(los.jacobian_ne)
        tilt_slow_rad = min(sigmas.tilt_slow_rad, sigmas.tilt_rad)
        tilt_column = (J[:, 1] + J[:, 3] * sigmas.height_per_tilt_m_rad) * tilt_slow_rad
        slow = rot @ np.column_stack([J[:, 2] * sigmas.azimuth_rad, J[:, 3] * sigmas.height_m, tilt_column])
    return LocateResult(
        lat_deg=lat,
        lon_deg=lon,
        alt_m=landmark_alt_m - los.down_m,
        north_m=range_m * math.cos(bearing),
        east_m=range_m * math.sin(bearing),
        ground_range_m=range_m,
        bearing_from_landmark_rad=bearing,
        cov_ne_m2=cov,
        model=model,
        slow_ne_m=slow,
    )
