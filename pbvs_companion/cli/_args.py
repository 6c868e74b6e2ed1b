"""argparse value types shared by the subcommands: each rejects its input with a one-line reason.

Numbers are finite and in a physical range, dates inside the World Magnetic Model, input files
regular and under a size cap, output paths writable, all checked before any work starts; argparse
prints ``argument --x: reason`` and exits 2 (docs/faults.md, "The command line").
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
from collections.abc import Callable
from pathlib import Path

from pbvs_companion.errors import InputError

# The landmark altitudes the config takes (pbvs_companion.config.site.LandmarkConfig.alt_m).
MIN_ALT_M, MAX_ALT_M = -500.0, 9000.0


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _check_range(value: float, lo: float, hi: float, *, lo_open: bool, text: str, unit: str) -> None:
    below = value <= lo if lo_open else value < lo
    if below or value > hi:
        bracket = "(" if lo_open else "["
        raise argparse.ArgumentTypeError(f"{text!r} is outside {bracket}{lo:g}, {hi:g}]{unit}")


def float_in(lo: float, hi: float, *, lo_open: bool = False, unit: str = "") -> Callable[[str], float]:
    """A finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""

    def parse(text: str) -> float:
        value = finite_float(text)
        _check_range(value, lo, hi, lo_open=lo_open, text=text, unit=f" {unit}" if unit else "")
        return value

    parse.__name__ = "number"
    return parse


def int_in(lo: int, hi: int) -> Callable[[str], int]:
    """A whole number in ``[lo, hi]``."""

    def parse(text: str) -> int:
        try:
            value = int(text, 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
        if not lo <= value <= hi:
            raise argparse.ArgumentTypeError(f"{text!r} is outside [{lo}, {hi}]")
        return value

    parse.__name__ = "whole number"
    return parse


def port(text: str) -> int:
    """A TCP/UDP port, 0 (pick a free one) to 65535."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0.0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    value = finite_float(text)
    if value < 0.0:
        raise argparse.ArgumentTypeError(f"must not be negative, got {text!r}")
    return value


def floats(text: str, count: int, what: str) -> tuple[float, ...]:
    """``count`` comma-separated finite numbers."""
    parts = text.split(",")
    if len(parts) != count:
        raise argparse.ArgumentTypeError(f"expected {count} comma-separated numbers ({what}), got {text!r}")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number in {text!r} ({what})") from None
    if not all(math.isfinite(v) for v in values):
        raise argparse.ArgumentTypeError(f"non-finite number in {text!r}")
    return values


def _check_lat_lon(lat: float, lon: float) -> None:
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"latitude {lat:g} is outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise argparse.ArgumentTypeError(f"longitude {lon:g} is outside [-180, 180]")


def lat_lon(text: str) -> tuple[float, float]:
    """``LAT,LON`` in degrees."""
    lat, lon = floats(text, 2, "LAT,LON")
    _check_lat_lon(lat, lon)
    return lat, lon


def geo_point(text: str) -> tuple[float, float, float]:
    """``LAT,LON,ALT_M``: degrees, and metres above mean sea level within the config's range."""
    lat, lon, alt = floats(text, 3, "LAT,LON,ALT_M")
    _check_lat_lon(lat, lon)
    if not MIN_ALT_M <= alt <= MAX_ALT_M:
        raise argparse.ArgumentTypeError(f"altitude {alt:g} m is outside [{MIN_ALT_M:g}, {MAX_ALT_M:g}]")
    return lat, lon, alt


def wmm_date(text: str) -> dt.date:
    """``YYYY-MM-DD`` on a day the World Magnetic Model in use covers."""
    from pbvs_companion.model.declination import wmm_date_problem

    try:
        date = dt.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YYYY-MM-DD, got {text!r}") from None
    problem = wmm_date_problem(date)
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return date


def today_for_wmm() -> dt.date:
    """Today, or InputError if the World Magnetic Model in use does not cover it."""
    from pbvs_companion.model.declination import wmm_date_problem

    today = dt.date.today()
    problem = wmm_date_problem(today)
    if problem is not None:
        raise InputError(f"today: {problem}; give --date")
    return today


def input_file(max_bytes: int) -> Callable[[str], Path]:
    """An existing regular file of at most ``max_bytes``."""
    from pbvs_companion.files import FileError, check_input_file

    def parse(text: str) -> Path:
        try:
            return check_input_file(text, max_bytes)
        except FileError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = "file"
    return parse


def output_file(text: str) -> Path:
    """A path a file can be written to now (not a directory; its directory exists and takes it)."""
    from pbvs_companion.files import FileError, check_output_path

    try:
        return check_output_path(text)
    except FileError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def endpoint(text: str) -> str:
    """A MAVLink endpoint, as ``fc.endpoint`` takes it."""
    from pbvs_companion.config.fc import check_endpoint

    try:
        return check_endpoint(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None


__all__ = [
    "endpoint",
    "finite_float",
    "float_in",
    "floats",
    "geo_point",
    "input_file",
    "int_in",
    "lat_lon",
    "non_negative_float",
    "output_file",
    "port",
    "positive_float",
    "today_for_wmm",
    "wmm_date",
]
