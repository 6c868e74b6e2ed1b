"""``pbvs-companion mag-calibrate``: hard/soft-iron calibration from a recorded rotation."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from pbvs_companion.cli._args import input_file, lat_lon, output_file, today_for_wmm, wmm_date
from pbvs_companion.errors import InputError
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.magcal import fit_ellipsoid, to_config_toml


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "mag-calibrate",
        help="fit magnetometer hard/soft iron from a recording of the gimbal turned through many directions",
    )
    parser.add_argument("input", type=input_file(None), help="a flight record (.pbvsrec) or a CSV of mx,my,mz in uT")
    parser.add_argument("--site", type=lat_lon, metavar="LAT,LON", help="scale to the WMM field strength there")
    parser.add_argument("--date", type=wmm_date, metavar="YYYY-MM-DD", help="WMM date (default today)")
    parser.add_argument("--out", type=output_file, help="also write the TOML snippet to this file")
    parser.set_defaults(func=run)
    return parser


# The magnetometer readings of any real gimbal: the Earth's field plus hard iron, in uT.
_MAX_FIELD_UT = 5000.0


def _readings(path: Path) -> np.ndarray:
    if path.suffix == ".csv":
        try:
            data = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
        except (ValueError, OSError) as exc:
            raise InputError(f"argument input: not a CSV of three numbers per line: {exc}") from None
        if data.shape[1] != 3:
            raise InputError("argument input: a CSV needs three columns mx,my,mz")
        bad = np.nonzero(~np.all(np.isfinite(data) & (np.abs(data) <= _MAX_FIELD_UT), axis=1))[0]
        if bad.size:
            raise InputError(
                f"argument input: reading {bad[0] + 1} is not three finite values within +-{_MAX_FIELD_UT:g} uT"
            )
        return data
    from pbvs_companion.daemon.recorder import RecordError, iter_messages
    from pbvs_companion.messages import ImuSample

    try:
        mags = [m.mag_ut for m in iter_messages(path, (ImuSample,))]
    except RecordError as exc:
        raise InputError(f"argument input: {exc}") from None
    return np.asarray(mags, dtype=float).reshape(-1, 3)


def run(args: argparse.Namespace) -> int:
    readings = _readings(args.input)
    strength = None
    if args.site:
        lat, lon = args.site
        strength = math.hypot(*magnetic_field_ned_ut(lat, lon, args.date or today_for_wmm()))
    cal = fit_ellipsoid(readings, field_strength_ut=strength)
    snippet = to_config_toml(cal)
    print(snippet, end="")
    if args.out:
        args.out.write_text(snippet, encoding="utf-8")
    return 0
