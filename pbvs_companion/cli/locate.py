"""``pbvs-companion locate``: one fix from hand-entered angles (a field tool)."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math

from pbvs_companion.cli._args import finite_float, non_negative_float, positive_float
from pbvs_companion.errors import InputError
from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.declination import declination_rad
from pbvs_companion.model.locate import Sigmas, locate
from pbvs_companion.model.uncertainty import horizontal_accuracy_m


def _floats(text: str, count: int, what: str) -> tuple[float, ...]:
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


def _landmark(text: str) -> tuple[float, ...]:
    lat, lon, alt = _floats(text, 3, "LAT,LON,ALT_M")
    if not -90.0 <= lat <= 90.0:
        raise argparse.ArgumentTypeError(f"latitude {lat} is outside [-90, 90]")
    if not -180.0 <= lon <= 180.0:
        raise argparse.ArgumentTypeError(f"longitude {lon} is outside [-180, 180]")
    return lat, lon, alt


def _tilt(text: str) -> float:
    value = finite_float(text)
    if not 0.0 <= value < 90.0:
        raise argparse.ArgumentTypeError(f"tilt must be in [0, 90) degrees from nadir, got {text!r}")
    return value


def _date(text: str) -> dt.date:
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YYYY-MM-DD, got {text!r}") from None


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "locate",
        help="one position fix from hand-entered camera angles",
        description="Solve the UAV's latitude/longitude from the camera's tilt and azimuth on a surveyed landmark.",
    )
    parser.add_argument("--landmark", required=True, type=_landmark, metavar="LAT,LON,ALT_M")
    parser.add_argument("--height-above-landmark", required=True, type=positive_float, metavar="M")
    parser.add_argument("--tilt", required=True, type=_tilt, metavar="DEG", help="optical axis from nadir")
    parser.add_argument("--azimuth", required=True, type=finite_float, metavar="DEG", help="where the camera looks")
    parser.add_argument("--azimuth-ref", choices=("true", "magnetic"), default="true")
    parser.add_argument("--date", type=_date, metavar="YYYY-MM-DD", help="for the declination (default today)")
    parser.add_argument("--roll", type=finite_float, default=0.0, metavar="DEG")
    parser.add_argument("--pixel", type=lambda t: _floats(t, 2, "U,V"), metavar="U,V")
    parser.add_argument("--intrinsics", type=lambda t: _floats(t, 4, "FX,FY,CX,CY"), metavar="FX,FY,CX,CY")
    parser.add_argument("--model", choices=("wgs84", "spherical"), default="wgs84")
    parser.add_argument("--sigma-tilt-deg", type=non_negative_float, metavar="D")
    parser.add_argument("--sigma-azimuth-deg", type=non_negative_float, metavar="D")
    parser.add_argument("--sigma-height-m", type=non_negative_float, metavar="M")
    parser.add_argument("--sigma-pixel-px", type=non_negative_float, metavar="PX")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    lat, lon, alt = args.landmark
    if args.pixel is not None and args.intrinsics is None:
        raise InputError("argument --pixel: needs --intrinsics FX,FY,CX,CY")
    intrinsics = None
    if args.intrinsics is not None:
        fx, fy, cx, cy = args.intrinsics
        if fx <= 0.0 or fy <= 0.0:
            raise InputError("argument --intrinsics: focal lengths must be positive")
        intrinsics = Intrinsics(fx, fy, cx, cy)
    declination = 0.0
    if args.azimuth_ref == "magnetic":
        declination = declination_rad(lat, lon, args.date or dt.date.today(), alt)
    sigma_values = (args.sigma_tilt_deg, args.sigma_azimuth_deg, args.sigma_height_m, args.sigma_pixel_px)
    sigmas = None
    if any(v is not None for v in sigma_values):
        sigmas = Sigmas(
            tilt_rad=math.radians(args.sigma_tilt_deg or 0.0),
            azimuth_rad=math.radians(args.sigma_azimuth_deg or 0.0),
            height_m=args.sigma_height_m or 0.0,
            pixel_px=args.sigma_pixel_px or 0.0,
        )
    result = locate(
        lat,
        lon,
        alt,
        args.height_above_landmark,
        math.radians(args.tilt),
        math.radians(args.azimuth) + declination,
        roll_rad=math.radians(args.roll),
        pixel_px=args.pixel,
        intrinsics=intrinsics,
        model=args.model,
        sigmas=sigmas,
    )
    out: dict[str, object] = {
        "lat_deg": result.lat_deg,
        "lon_deg": result.lon_deg,
        "alt_m": result.alt_m,
        "ground_range_m": result.ground_range_m,
        "bearing_from_landmark_deg": math.degrees(result.bearing_from_landmark_rad) % 360.0,
        "declination_deg": math.degrees(declination),
        "model": result.model,
    }
    if result.cov_ne_m2 is not None:
        out["sigma_north_m"] = math.sqrt(result.cov_ne_m2[0, 0])
        out["sigma_east_m"] = math.sqrt(result.cov_ne_m2[1, 1])
        out["horiz_accuracy_m"] = horizontal_accuracy_m(result.cov_ne_m2)
    if args.json:
        print(json.dumps(out))
    else:
        line = (
            f"UAV at {result.lat_deg:.8f}, {result.lon_deg:.8f}, {result.alt_m:.2f} m "
            f"({result.ground_range_m:.2f} m from the landmark, bearing {out['bearing_from_landmark_deg']:.1f} deg, "
            f"{result.model}"
        )
        if declination:
            line += f", declination {out['declination_deg']:+.2f} deg"
        if "horiz_accuracy_m" in out:
            line += f", 1-sigma {out['horiz_accuracy_m']:.2f} m"
        print(line + ")")
    return 0
