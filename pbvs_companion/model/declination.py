"""Magnetic declination and field from the World Magnetic Model (pygeomag's WMM2025).

Every magnetic azimuth is turned into a true one with it: the paper's assumption 4 (docs/model.md).
"""

from __future__ import annotations

import datetime as dt
import math
from functools import lru_cache

from pygeomag import GeoMag

from pbvs_companion.errors import InputError


def decimal_year(date: dt.date) -> float:
    """The date as a decimal year (2025.0 = 1 January 2025), as the WMM takes it."""
    start = dt.date(date.year, 1, 1)
    days_in_year = (dt.date(date.year + 1, 1, 1) - start).days
    return date.year + (date - start).days / days_in_year


@lru_cache(maxsize=1)
def _model() -> GeoMag:
    return GeoMag()


def wmm_valid_dates() -> tuple[dt.date, dt.date]:
    """The first and last day the World Magnetic Model in use is valid for (its 5-year life span)."""
    first_year, last_year = _model().life_span
    return dt.date(int(first_year), 1, 1), dt.date(int(last_year), 1, 1)


def wmm_date_problem(date: dt.date) -> str | None:
    """Why the World Magnetic Model cannot be evaluated on ``date``, or None if it can."""
    first, last = wmm_valid_dates()
    if first <= date <= last:
        return None
    return f"{date.isoformat()} is outside the World Magnetic Model's {first.isoformat()} to {last.isoformat()}"


@lru_cache(maxsize=256)
def _wmm(lat_deg: float, lon_deg: float, alt_km: float, year: float) -> tuple[float, float, float, float]:
    try:
        result = _model().calculate(glat=lat_deg, glon=lon_deg, alt=alt_km, time=year)
    except Exception as exc:  # pygeomag raises bare Exceptions outside the model's validity
        raise InputError(f"World Magnetic Model: {exc}") from None
    return result.d, result.x, result.y, result.z


def declination_rad(lat_deg: float, lon_deg: float, date: dt.date, alt_m: float = 0.0) -> float:
    """Declination (east of true north positive) at a place and date, in radians."""
    d_deg, _, _, _ = _wmm(round(lat_deg, 4), round(lon_deg, 4), round(alt_m / 1000.0, 2), round(decimal_year(date), 3))
    return math.radians(d_deg)


def magnetic_field_ned_ut(
    lat_deg: float, lon_deg: float, date: dt.date, alt_m: float = 0.0
) -> tuple[float, float, float]:
    """The main field vector (north, east, down) in microtesla."""
    _, x_nt, y_nt, z_nt = _wmm(
        round(lat_deg, 4), round(lon_deg, 4), round(alt_m / 1000.0, 2), round(decimal_year(date), 3)
    )
    return x_nt / 1000.0, y_nt / 1000.0, z_nt / 1000.0


def true_azimuth_rad(magnetic_azimuth_rad: float, declination: float) -> float:
    """A magnetic azimuth turned into a true one: true = magnetic + declination (east positive)."""
    return magnetic_azimuth_rad + declination
