"""``pbvs-companion camera-check SOURCE``: open a camera exactly as the daemon does and measure it.

Prints, at the end, one JSON object: frames, fps, dropped, reopens, stalls, width_px, height_px,
timestamp_kind, arrival_jitter_ms, stamp_jitter_ms (of the exposure times the daemon uses) and
decode_ms {p50, p99}, handoff_age_ms {p50, p99} (the
newest frame's age when the reader took it), detections (frames with a landmark found, null
without --detector). A source that cannot be opened exits 2 with one line (docs/cameras.md).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import sys
from typing import Any

from pbvs_companion.cli._args import float_in, input_file

# Long enough for an RTSP open (5 s timeout) and its first keyframe.
_FIRST_FRAME_WAIT_S = 8.0
_MAX_CONFIG_BYTES = 1 << 20


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("camera-check", help="open a camera as the daemon does and measure its frames")
    parser.add_argument("source", metavar="SOURCE", help="as camera.source: /dev/video0, rtsp://..., picamera2, a file")
    parser.add_argument("--seconds", type=float_in(0.5, 3600.0, unit="s"), default=10.0, help="how long (default 10)")
    parser.add_argument("--detector", choices=("aruco", "chessboard", "contour"), help="count frames with a landmark")
    parser.add_argument(
        "--config", type=input_file(_MAX_CONFIG_BYTES), help="take [camera] (size, transport, ...) from it"
    )
    parser.add_argument("--transport", choices=("tcp", "udp"), help="RTSP transport (default: the config's, tcp)")
    parser.add_argument("--json", action="store_true", help="print only the JSON object")
    parser.set_defaults(func=run)
    return parser


def _camera_config(args: argparse.Namespace) -> tuple[Any, Any]:
    """The [camera] section with SOURCE in it, and the vision section; InputError for a bad one."""
    from pydantic import ValidationError

    from pbvs_companion.config import parse_config, read_toml_text
    from pbvs_companion.config.camera import CameraConfig
    from pbvs_companion.config.vision import VisionConfig
    from pbvs_companion.errors import InputError

    config = parse_config(read_toml_text(args.config)[0]) if args.config else None
    data = config.camera.model_dump() if config is not None else {}
    data["source"] = args.source
    if args.transport:
        data["rtsp_transport"] = args.transport
    try:
        camera = CameraConfig.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise InputError(f"{args.source!r}: {first['msg'].removeprefix('Value error, ')}") from None
    return camera, config.vision if config is not None else VisionConfig()


def run(args: argparse.Namespace) -> int:
    import logging

    # The one-line error below says what failed; the link's own lines would repeat it (FFmpeg's
    # are silenced for every command in pbvs_companion/cli/__init__.py).
    logger = logging.getLogger("pbvs_companion")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        return _run(args)
    finally:
        logger.setLevel(level)


def _run(args: argparse.Namespace) -> int:
    import cv2

    from pbvs_companion.daemon.sources import frame_source_from_config, source_problem
    from pbvs_companion.errors import InputError

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our one-line message is enough
    camera, vision = _camera_config(args)
    problem = source_problem(camera)
    if problem is not None:
        raise InputError(problem)
    detector = None
    if args.detector:
        from pbvs_companion.vision import make_detector

        detector = make_detector(args.detector, dictionary=vision.aruco_dictionary, pattern=vision.chessboard_pattern)
    source = frame_source_from_config(camera, check_size=args.config is not None)
    report = asyncio.run(_check(source, args.seconds, detector, progress=not args.json))
    print(json.dumps(report), flush=True)
    return 0


async def _first_frame(source: Any) -> Any:
    """The first frame; InputError with the source's own reason if it fails before one arrives."""
    from pbvs_companion.errors import InputError

    loop = asyncio.get_running_loop()
    deadline = loop.time() + _FIRST_FRAME_WAIT_S
    waiter = asyncio.ensure_future(source.next_frame())
    try:
        while not waiter.done():
            health = source.health()
            if health.frames == 0 and health.errors > 0 and health.last_error:
                raise InputError(health.last_error)
            if loop.time() > deadline:
                raise InputError(f"no frame within {_FIRST_FRAME_WAIT_S:g} s")
            await asyncio.wait({waiter}, timeout=0.05)
        return waiter.result()
    finally:
        waiter.cancel()


async def _check(source: Any, seconds: float, detector: Any, *, progress: bool) -> dict[str, Any]:
    from pbvs_companion import clock

    await source.start()
    try:
        frame = await _first_frame(source)
        start = source.health()
        seqs, arrivals, stamps, ages, decodes = [], [], [], [], []
        detections = 0
        loop = asyncio.get_running_loop()
        t_end = loop.time() + seconds
        next_progress = loop.time() + 1.0
        while True:
            ages.append(clock.monotonic_ns() - frame.t_arrival_ns)
            seqs.append(frame.seq)
            arrivals.append(frame.t_arrival_ns)
            stamps.append(frame.t_exposure_ns)
            decodes.append(frame.decode_ns)
            if detector is not None:
                found = await loop.run_in_executor(None, detector.detect, frame.gray, None, frame.t_exposure_ns)
                detections += bool(found)
            if progress and loop.time() >= next_progress:
                next_progress += 1.0
                h = source.health()
                print(f"{h.frames - start.frames} frames, state {h.state.value}, stalls {h.stalls}", file=sys.stderr)
            remaining = t_end - loop.time()
            if remaining <= 0:
                break
            try:
                frame = await asyncio.wait_for(source.next_frame(), remaining)
            except TimeoutError:
                break
        end = source.health()
    finally:
        await source.stop()
    arrival_jitter, stamp_jitter = _jitter_ns(seqs, arrivals), _jitter_ns(seqs, stamps)
    report = _report(start, end, arrivals, ages, decodes, detections if detector is not None else None)
    return report | {
        "arrival_jitter_ms": _percentiles_ms(arrival_jitter),
        "stamp_jitter_ms": _percentiles_ms(stamp_jitter),
    }


def _percentiles_ms(values_ns: list[int] | list[float]) -> dict[str, float | None]:
    import numpy as np

    if not values_ns:
        return {"p50": None, "p99": None}
    a = np.asarray(values_ns, dtype=float) / 1e6
    return {"p50": round(float(np.percentile(a, 50)), 3), "p99": round(float(np.percentile(a, 99)), 3)}


def _jitter_ns(seqs: list[int], times_ns: list[int]) -> list[float]:
    """Each frame interval's distance from the median interval (an interval over a frame the
    slot dropped counts as its share per frame)."""
    import numpy as np

    steps = np.diff(np.asarray(seqs, dtype=float))
    gaps = np.diff(np.asarray(times_ns, dtype=float))
    ok = steps > 0
    if not ok.any():
        return []
    per_frame = gaps[ok] / steps[ok]
    return np.abs(per_frame - np.median(per_frame)).tolist()


def _report(
    start: Any,
    end: Any,
    arrivals: list[int],
    ages: list[int],
    decodes: list[int],
    detections: int | None,
) -> dict[str, Any]:
    frames = end.frames - start.frames + 1  # the first frame was before `start`
    span_s = (arrivals[-1] - arrivals[0]) / 1e9 if len(arrivals) > 1 else 0.0
    return {
        "frames": frames,
        "fps": round((len(arrivals) - 1 + (end.dropped - start.dropped)) / span_s, 2) if span_s > 0 else 0.0,
        "dropped": end.dropped - start.dropped,
        "reopens": end.reopens,
        "stalls": end.stalls,
        "width_px": end.width_px,
        "height_px": end.height_px,
        "timestamp_kind": end.timestamp_kind,
        # Of the arrivals here, and of the exposure times the daemon uses (what of it is left).
        "arrival_jitter_ms": None,
        "stamp_jitter_ms": None,
        "handoff_age_ms": _percentiles_ms(ages),
        "decode_ms": _percentiles_ms(decodes),
        "detections": detections,
        "state": end.state.value,
        "last_error": end.last_error,
    }
