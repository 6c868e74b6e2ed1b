"""``pbvs-companion mag-calibrate``: hard/soft-iron calibration from a recorded rotation."""

from __future__ import annotations

import argparse
import datetime as dt
import math
from pathlib import Path

import numpy as np

from pbvs_companion.errors import InputError
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.magcal import fit_ellipsoid, to_config_toml


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "mag-calibrate",
        help="fit magnetometer hard/soft iron from a recording of the gimbal turned through many directions",
    )
    parser.add_argument("input", type=Path, help="a flight record (.pbvsrec) or a CSV of mx,my,mz in uT")
    parser.add_argument("--site", metavar="LAT,LON", help="scale to the WMM field strength there")
    parser.add_argument("--date", type=dt.date.fromisoformat, help="WMM date (default today)")
    parser.add_argument("--out", type=Path, help="also write the TOML snippet to this file")
    parser.set_defaults(func=run)
    return parser


def _readings(path: Path) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"argument input: no such file {str(path)!r}")
    if path.suffix == ".csv":
        try:
            data = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
        except ValueError as exc:
            raise InputError(f"argument input: not a CSV of three numbers per line: {exc}") from None
        if data.shape[1] != 3:
            raise InputError("argument input: a CSV needs three columns mx,my,mz")
        return data
    from pbvs_companion.daemon.recorder import read_records

    try:
        mags = [r["mag_ut"] for r in read_records(path) if r.get("kind") == "ImuSample"]
    except (OSError, ValueError) as exc:
        raise InputError(f"argument input: not a readable flight record: {exc}") from None
    return np.asarray(mags, dtype=float).reshape(-1, 3)


def run(args: argparse.Namespace) -> int:
    readings = _readings(args.input)
    strength = None
    if args.site:
        try:
            lat, lon = (float(v) for v in args.site.split(","))
        except ValueError:
            raise InputError("argument --site: expected LAT,LON") from None
        strength = math.hypot(*magnetic_field_ned_ut(lat, lon, args.date or dt.date.today()))
    cal = fit_ellipsoid(readings, field_strength_ut=strength)
    snippet = to_config_toml(cal)
    print(snippet, end="")
    if args.out:
        args.out.write_text(snippet, encoding="utf-8")
    return 0
