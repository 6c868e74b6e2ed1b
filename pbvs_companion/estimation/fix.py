"""The per-frame fix: detection + attitude at exposure + height -> model.locate -> Fix with covariance."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.estimation.attitude_history import AttitudeHistory
from pbvs_companion.messages import Detection, Fix, HeightEstimate
from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.locate import Sigmas, locate

# The share of the attitude's tilt 1-sigma that wanders over seconds: all of it. The AHRS is a
# complementary filter, so its tilt error is its accelerometer reference's (vibration, the FC
# velocity's error, the gyro bias's residual) low-passed with the time constant 1/gain (3.3 s at
# the default 0.3). Measured offline (simulator, tools/ahrs_closed_loop.py's world, paper-field
# seeds 1-2, gnss-dropout seed 3), its autocorrelation is 0.91-0.94 after the position filter's
# 0.25 s and 0.64-0.77 after 1 s: nothing the filter's averaging can remove (docs/estimation.md).
TILT_SLOW_SHARE = 1.0


def row_exposure_ns(t_ns: int, row_px: float, readout_s: float, image_height_px: float) -> int:
    """When row ``row_px`` of a rolling-shutter frame stamped ``t_ns`` (its middle row's exposure)
    was exposed: the stabilisation jitter turns the camera at 1-2.5 rad/s, so a board 300 rows
    from the middle (5.6 ms at a 20-ms readout) is seen 8-14 mrad turned from the stamp's attitude,
    0.1-0.2 m at 14 m."""
    if readout_s <= 0.0 or image_height_px <= 0.0:
        return t_ns
    return t_ns + round((float(row_px) / image_height_px - 0.5) * readout_s * 1e9)


def compute_fix(
    detection: Detection,
    history: AttitudeHistory,
    height: HeightEstimate,
    intrinsics: Intrinsics,
    landmark: tuple[float, float, float],
    *,
    landmark_id: int | None = None,
    sigma_pixel_px: float = 1.0,
    lever_arm_body_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    R_nb: NDArray[np.float64] | None = None,
    model: str = "wgs84",
    rolling_shutter: tuple[float, float] | None = None,
) -> Fix | None:
    """The fix for one detection, using the attitude at its exposure time; None if none is in the history.

    ``landmark`` is ``(lat_deg, lon_deg, alt_m)``. Sigmas come from the attitude estimator, the
    height filter and the detector; GeometryError propagates for a ray that misses the plane.
    ``rolling_shutter`` = ``(readout_s, image_height_px)``: the landmark's centre row was exposed
    at its own instant (:func:`row_exposure_ns`), and the camera's attitude is taken there.
    """
    t_att_ns = detection.t_ns
    if rolling_shutter is not None:
        t_att_ns = row_exposure_ns(detection.t_ns, detection.center_px[1], *rolling_shutter)
    att = history.attitude_at(t_att_ns)
    if att is None:
        return None
    # A height from landmark ranges shares the tilt's error: the rays it was measured along came
    # from the same attitude. Counted as independent, the two would be counted twice.
    split = height.sigma_independent_m is not None
    sigmas = Sigmas(
        tilt_rad=att.sigma_tilt_rad,
        azimuth_rad=att.sigma_azimuth_rad,
        roll_rad=att.sigma_roll_rad,
        height_m=height.sigma_independent_m if split else height.sigma_m,  # type: ignore[arg-type]
        pixel_px=sigma_pixel_px,
        height_per_tilt_m_rad=height.tilt_coupling_m_per_rad if split else 0.0,
        tilt_slow_rad=TILT_SLOW_SHARE * att.sigma_tilt_rad,
    )
    result = locate(
        landmark[0],
        landmark[1],
        landmark[2],
        height.height_above_landmark_m,
        att.tilt_rad,
        att.azimuth_rad,
        roll_rad=att.roll_rad,
        pixel_px=detection.center_px,
        intrinsics=intrinsics,
        lever_arm_body_m=lever_arm_body_m,
        R_nb=R_nb,
        model=model,  # type: ignore[arg-type]
        sigmas=sigmas,
    )
    cov = result.cov_ne_m2 if result.cov_ne_m2 is not None else np.full((2, 2), math.nan)
    return Fix(
        t_ns=detection.t_ns,
        landmark_id=landmark_id,
        lat_deg=result.lat_deg,
        lon_deg=result.lon_deg,
        alt_m=result.alt_m,
        north_m=result.north_m,
        east_m=result.east_m,
        cov_ne_m2=(float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 0]), float(cov[1, 1])),
        sigma_alt_m=height.sigma_m,
        slow_ne_m=None if result.slow_ne_m is None else tuple(float(v) for v in result.slow_ne_m.ravel()),  # type: ignore[arg-type]
    )
