"""``pbvs-companion time-offset``: the camera's latency from a recording, against the gimbal IMU."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from pbvs_companion.cli._args import float_in, input_file
from pbvs_companion.errors import InputError
from pbvs_companion.estimation.time_offset import TimeOffset, TimeOffsetSettings, estimate_time_offset


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "time-offset",
        help="estimate the camera-to-IMU time offset from a recording with gimbal motion; prints camera.latency_ms",
    )
    parser.add_argument("record", type=input_file(None), help="a flight record (run or sim --record)")
    parser.add_argument(
        "--search-ms", type=float_in(1.0, 500.0, unit="ms"), default=100.0, help="search +- this (default 100)"
    )
    parser.add_argument(
        "--window-s",
        type=float_in(0.2, 30.0, unit="s"),
        default=1.0,
        help="the vehicle's own image drift is removed per window this long (default 1)",
    )
    parser.add_argument("--json", action="store_true", help="print a JSON object instead of the TOML snippet")
    parser.set_defaults(func=run)
    return parser


def _read(path: Path) -> tuple[Any, list[int], list[Any], list[int], list[Any]]:
    from pbvs_companion.daemon.recorder import RecordError, iter_entries
    from pbvs_companion.messages import Detection, ImuSample
    from pbvs_companion.replay import replay_config

    header: dict[str, Any] | None = None
    imu_t: list[int] = []
    gyro: list[Any] = []
    det_t: list[int] = []
    centers: list[Any] = []
    try:
        for entry in iter_entries(path):
            message = entry.message
            if header is None:
                header = entry.record
            elif isinstance(message, ImuSample):
                imu_t.append(message.t_ns)
                gyro.append(message.gyro_rad_s)
            elif isinstance(message, Detection):
                det_t.append(message.t_ns)
                centers.append(message.center_px)
    except RecordError as exc:
        raise InputError(f"argument record: {exc}") from None
    assert header is not None
    return replay_config(header), imu_t, gyro, det_t, centers


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.daemon.startup import intrinsics_from_config

    config, imu_t, gyro, det_t, centers = _read(args.record)
    if not imu_t:
        raise InputError("argument record: no gimbal IMU samples (ImuSample) in the recording")
    settings = TimeOffsetSettings(search_s=args.search_ms / 1e3, window_s=args.window_s)
    result = estimate_time_offset(det_t, centers, imu_t, gyro, intrinsics_from_config(config), settings)
    configured_ms = config.camera.latency_ms
    latency_ms = configured_ms - result.offset_s * 1e3
    if latency_ms < 0.0:
        raise InputError(
            f"the frames are {result.offset_s * 1e3:.1f} ms later than the IMU says, more than "
            f"camera.latency_ms = {configured_ms:g}: check camera.timestamp_source"
        )
    print(
        json.dumps(_json(result, configured_ms, latency_ms))
        if args.json
        else _snippet(result, configured_ms, latency_ms)
    )
    return 0


def _json(result: TimeOffset, configured_ms: float, latency_ms: float) -> dict[str, Any]:
    return {
        "latency_ms": round(latency_ms, 2),
        "configured_latency_ms": configured_ms,
        "offset_ms": round(result.offset_s * 1e3, 3),
        "sigma_ms": round(result.sigma_s * 1e3, 3),
        "sigma_curvature_ms": round(result.sigma_curvature_s * 1e3, 3),
        "sigma_bootstrap_ms": round(result.sigma_bootstrap_s * 1e3, 3),
        "pairs": result.pairs,
        "outliers": result.outliers,
        "windows": result.windows,
        "residual_px": round(result.residual_px, 3),
        "rate_rms_deg_s": round(result.rate_rms_rad_s * 57.29577951308232, 2),
    }


def _snippet(result: TimeOffset, configured_ms: float, latency_ms: float) -> str:
    return (
        f"# time-offset: the frames' times were {result.offset_s * 1e3:+.1f} ms off "
        f"(1-sigma {result.sigma_s * 1e3:.1f} ms, {result.pairs} detection pairs"
        f"{f' and {result.outliers} dropped as false detections' if result.outliers else ''}, "
        f"residual {result.residual_px:.1f} px); configured {configured_ms:g} ms\n"
        f"[camera]\nlatency_ms = {latency_ms:.1f}"
    )
