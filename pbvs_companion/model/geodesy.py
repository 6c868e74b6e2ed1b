"""From a landmark, a ground range and an azimuth to the UAV's latitude and longitude.

``wgs84`` (the default) solves the direct geodesic on the ellipsoid; ``spherical`` is the paper's
Eq. 1-3 with its azimuth corrected. Both, and what they leave out: docs/model.md.
"""

from __future__ import annotations

import functools
import math
from typing import Literal

from geographiclib.geodesic import Geodesic

from pbvs_companion.errors import InputError

GeodesyModel = Literal["wgs84", "spherical"]
MEAN_EARTH_RADIUS_M = 6_371_008.8  # IUGG mean radius R1
_GEODESIC = Geodesic.WGS84
_DIRECT_MASK = Geodesic.LATITUDE | Geodesic.LONGITUDE | Geodesic.AZIMUTH
_INVERSE_MASK = Geodesic.DISTANCE | Geodesic.AZIMUTH


def _wrap_deg(angle_deg: float) -> float:
    return (angle_deg + 180.0) % 360.0 - 180.0


def _check_latlon(lat_deg: float, lon_deg: float) -> None:
    if not -90.0 <= lat_deg <= 90.0:
        raise InputError(f"latitude {lat_deg} is outside [-90, 90]")
    if not math.isfinite(lon_deg):
        raise InputError("longitude is not a finite number")


def landmark_to_uav(
    lat_deg: float,
    lon_deg: float,
    ground_range_m: float,
    azimuth_to_landmark_rad: float,
    model: GeodesyModel = "wgs84",
) -> tuple[float, float, float]:
    """The UAV's (lat_deg, lon_deg, bearing_from_landmark_rad).

    ``azimuth_to_landmark_rad`` is the horizontal direction from the UAV toward the landmark
    measured at the UAV, clockwise from true north; ``bearing_from_landmark_rad`` is A_AZ, the
    azimuth at the landmark toward the UAV.
    """
    _check_latlon(lat_deg, lon_deg)
    if ground_range_m < 0.0 or not math.isfinite(ground_range_m):
        raise InputError("ground range must be a finite, non-negative distance")
    look_deg = math.degrees(azimuth_to_landmark_rad)
    if model == "spherical":
        bearing_rad = azimuth_to_landmark_rad + math.pi
        lat1, lon1 = _spherical_direct(lat_deg, lon_deg, ground_range_m, bearing_rad)
        return lat1, lon1, math.atan2(math.sin(bearing_rad), math.cos(bearing_rad))
    if model != "wgs84":
        raise InputError(f"unknown geodesy model {model!r}")
    if ground_range_m == 0.0:
        return lat_deg, lon_deg, math.radians(_wrap_deg(look_deg + 180.0))
    # At the UAV the geodesic from the landmark continues away from it: azi2 = look - 180. Start
    # from azi1 = look + 180, then turn the line about the landmark by the azimuth it missed by
    # (the meridian convergence). Turning it by delta moves the UAV s * delta to the right of the
    # line; a local step is exact to s * delta^2 / 2 (40 um at 500 m and 80 deg of latitude), and
    # saves a second direct solve.
    azi1 = look_deg + 180.0
    out = _GEODESIC.Direct(lat_deg, lon_deg, azi1, ground_range_m, _DIRECT_MASK)
    delta_rad = math.radians(_wrap_deg(look_deg - 180.0 - out["azi2"]))
    lat1, lon1 = out["lat2"], out["lon2"]
    if delta_rad:
        step_m = ground_range_m * delta_rad
        right_rad = math.radians(out["azi2"] + 90.0)
        meridian_m, prime_vertical_m = _radii_of_curvature_m(lat1)
        lat1 += math.degrees(step_m * math.cos(right_rad) / meridian_m)
        lon1 += math.degrees(step_m * math.sin(right_rad) / (prime_vertical_m * math.cos(math.radians(lat1))))
    return lat1, _wrap_deg(lon1), math.radians(_wrap_deg(azi1)) + delta_rad


def _radii_of_curvature_m(lat_deg: float) -> tuple[float, float]:
    """WGS84 meridian and prime-vertical radii of curvature at a latitude."""
    e2 = _GEODESIC.f * (2.0 - _GEODESIC.f)
    w2 = 1.0 - e2 * math.sin(math.radians(lat_deg)) ** 2
    return _GEODESIC.a * (1.0 - e2) / w2**1.5, _GEODESIC.a / math.sqrt(w2)


def _spherical_direct(lat_deg: float, lon_deg: float, distance_m: float, bearing_rad: float) -> tuple[float, float]:
    """Paper Eq. 1-3 on a sphere; Eq. 3's arcsin is taken through atan2 so it never folds."""
    alpha = math.radians(90.0 - lat_deg)  # colatitude of P2
    beta = distance_m / MEAN_EARTH_RADIUS_M  # Eq. 2's beta = s / R (radians here)
    cos_phi = math.cos(alpha) * math.cos(beta) + math.sin(alpha) * math.sin(beta) * math.cos(bearing_rad)  # Eq. 2
    phi = math.acos(max(-1.0, min(1.0, cos_phi)))
    # Eq. 3: sin(dL) = sin(beta) sin(A) / sin(phi); the cosine from the spherical cosine rule
    # fixes the quadrant that arcsin alone loses.
    sin_dl = math.sin(beta) * math.sin(bearing_rad) * math.sin(alpha)
    cos_dl = math.cos(beta) - math.cos(alpha) * cos_phi
    delta_lon = math.atan2(sin_dl, cos_dl) if (sin_dl or cos_dl) else 0.0
    return 90.0 - math.degrees(phi), _wrap_deg(lon_deg + math.degrees(delta_lon))  # Eq. 1


# A fix's offset is asked for three times (the landmark gate, the chain, the filter's update) and
# the inverse geodesic is ~50 us of Python each time: the newest few are kept.
@functools.lru_cache(maxsize=8)
def local_ne_m(ref_lat_deg: float, ref_lon_deg: float, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """North/east offset (m) of a point from a reference, along the geodesic (mm-exact within km)."""
    out = _GEODESIC.Inverse(ref_lat_deg, ref_lon_deg, lat_deg, lon_deg, _INVERSE_MASK)
    azi = math.radians(out["azi1"])
    return out["s12"] * math.cos(azi), out["s12"] * math.sin(azi)


def offset_ne_to_geodetic(ref_lat_deg: float, ref_lon_deg: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Inverse of :func:`local_ne_m`."""
    distance = math.hypot(north_m, east_m)
    if distance == 0.0:
        return ref_lat_deg, ref_lon_deg
    out = _GEODESIC.Direct(ref_lat_deg, ref_lon_deg, math.degrees(math.atan2(east_m, north_m)), distance, _DIRECT_MASK)
    return out["lat2"], _wrap_deg(out["lon2"])
