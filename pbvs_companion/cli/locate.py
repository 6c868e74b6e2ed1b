"""``pbvs-companion locate``: one fix from hand-entered angles (a field tool)."""

from __future__ import annotations

import argparse
import json
import math

from pbvs_companion.cli._args import finite_float, float_in, floats, geo_point, today_for_wmm, wmm_date
from pbvs_companion.config.camera import MAX_FOV_DEG, MIN_FOCAL_PX
from pbvs_companion.errors import GeometryError, InputError
from pbvs_companion.model.camera import Intrinsics
from pbvs_companion.model.declination import declination_rad
from pbvs_companion.model.locate import Sigmas, locate
from pbvs_companion.model.uncertainty import horizontal_accuracy_m

_MAX_PIXEL = 100_000.0
_MAX_FOCAL_PX = 1e6
_MAX_HEIGHT_M = 10_000.0
_EARTH_RADIUS_M = 6_371_000.0


def _tilt(text: str) -> float:
    value = finite_float(text)
    if not 0.0 <= value < 90.0:
        raise argparse.ArgumentTypeError(f"tilt must be in [0, 90) degrees from nadir, got {text!r}")
    return value


def _pixel(text: str) -> tuple[float, ...]:
    u, v = floats(text, 2, "U,V")
    if not (abs(u) <= _MAX_PIXEL and abs(v) <= _MAX_PIXEL):
        raise argparse.ArgumentTypeError(f"pixel {text!r} is beyond +-{_MAX_PIXEL:g} px")
    return u, v


def _intrinsics(text: str) -> tuple[float, ...]:
    fx, fy, cx, cy = floats(text, 4, "FX,FY,CX,CY")
    if not (MIN_FOCAL_PX <= fx <= _MAX_FOCAL_PX and MIN_FOCAL_PX <= fy <= _MAX_FOCAL_PX):
        raise argparse.ArgumentTypeError(f"focal lengths must be {MIN_FOCAL_PX:g} to {_MAX_FOCAL_PX:g} px")
    if not (0.0 <= cx <= _MAX_PIXEL and 0.0 <= cy <= _MAX_PIXEL):
        raise argparse.ArgumentTypeError(f"the principal point must be within 0 to {_MAX_PIXEL:g} px")
    return fx, fy, cx, cy


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "locate",
        help="one position fix from hand-entered camera angles",
        description="Solve the UAV's latitude/longitude from the camera's tilt and azimuth on a surveyed landmark.",
    )
    parser.add_argument("--landmark", required=True, type=geo_point, metavar="LAT,LON,ALT_M")
    parser.add_argument(
        "--height-above-landmark", required=True, type=float_in(0.1, _MAX_HEIGHT_M, unit="m"), metavar="M"
    )
    parser.add_argument("--tilt", required=True, type=_tilt, metavar="DEG", help="optical axis from nadir")
    parser.add_argument(
        "--azimuth", required=True, type=float_in(-360.0, 360.0), metavar="DEG", help="where the camera looks"
    )
    parser.add_argument("--azimuth-ref", choices=("true", "magnetic"), default="true")
    parser.add_argument("--date", type=wmm_date, metavar="YYYY-MM-DD", help="for the declination (default today)")
    parser.add_argument("--roll", type=float_in(-180.0, 180.0), default=0.0, metavar="DEG")
    parser.add_argument("--pixel", type=_pixel, metavar="U,V")
    parser.add_argument("--intrinsics", type=_intrinsics, metavar="FX,FY,CX,CY")
    parser.add_argument("--model", choices=("wgs84", "spherical"), default="wgs84")
    parser.add_argument("--sigma-tilt-deg", type=float_in(0.0, 30.0), metavar="D")
    parser.add_argument("--sigma-azimuth-deg", type=float_in(0.0, 180.0), metavar="D")
    parser.add_argument("--sigma-height-m", type=float_in(0.0, 1000.0), metavar="M")
    parser.add_argument("--sigma-pixel-px", type=float_in(0.0, 1000.0), metavar="PX")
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
        intrinsics = Intrinsics(fx, fy, cx, cy)
        if args.pixel is not None:
            off_axis_deg = math.degrees(math.atan(math.hypot((args.pixel[0] - cx) / fx, (args.pixel[1] - cy) / fy)))
            if off_axis_deg > MAX_FOV_DEG / 2.0:
                raise InputError(f"argument --pixel: {off_axis_deg:.1f} deg off the optical axis, outside any view")
    declination = 0.0
    if args.azimuth_ref == "magnetic":
        declination = declination_rad(lat, lon, args.date or today_for_wmm(), alt)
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
    # The landmark plane is flat only to the horizon: a line of sight that meets it beyond the
    # horizon of a camera that high meets the ground (or nothing) first.
    height_m = args.height_above_landmark
    horizon_m = math.sqrt(2.0 * _EARTH_RADIUS_M * height_m + height_m * height_m)
    if result.ground_range_m > horizon_m:
        raise GeometryError(
            f"the line of sight meets the landmark plane {result.ground_range_m / 1000:.0f} km away, "
            f"beyond the {horizon_m / 1000:.0f} km horizon"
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
