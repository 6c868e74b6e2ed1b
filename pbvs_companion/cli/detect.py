"""``pbvs-companion detect IMAGE...``: check that the camera sees the landmark in photos or video frames."""

from __future__ import annotations

import argparse
import json
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from pbvs_companion.messages import Detection
    from pbvs_companion.vision.detector import Detector, Gray

# Photos (e.g. 5664x4248) are detected at reduced scale, then refined at full resolution.
_PHOTO_WORK_PX = 4_000_000
# Not a real-time path: look for markers down to 0.5 % of the image's larger side (28 px in a
# 5664 px photo), below OpenCV's default 0.75 %, at full resolution (ArucoDetector.search).
_PHOTO_MIN_MARKER_FRAC = 0.005


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("detect", help="find landmarks in image files (field check)")
    parser.add_argument("images", metavar="IMAGE", nargs="+")
    parser.add_argument("--detector", choices=("aruco", "chessboard", "contour"), default="aruco")
    parser.add_argument("--dictionary", default="4X4_50", help="ArUco dictionary (default 4X4_50)")
    parser.add_argument("--pattern", default="8x6", help="chessboard inner corners COLSxROWS (default 8x6)")
    parser.add_argument("--json", action="store_true", help="one JSON line per image")
    parser.set_defaults(func=run)
    return parser


def _detect_all(detector: Detector, gray: Gray) -> list[Detection]:
    """The detector over the whole image; an ArUco detector also searches it at full resolution,
    where the reduced pass (ArUco3 on at most 4 Mpx) loses markers under ~100 px of a 24 MP photo."""
    dets = detector.detect(gray, None, 0)
    search = getattr(detector, "search", None)
    if search is None:
        return dets
    from pbvs_companion.vision.aruco import merge_detections

    return merge_detections(search(gray, None, 0, _PHOTO_MIN_MARKER_FRAC * max(gray.shape)), dets)


def run(args: argparse.Namespace) -> int:
    import cv2

    from pbvs_companion.errors import InputError
    from pbvs_companion.vision import make_detector, parse_pattern
    from pbvs_companion.vision.images import read_gray

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our one-line message is enough

    extra = {"min_marker_frac": _PHOTO_MIN_MARKER_FRAC} if args.detector == "aruco" else {}
    detector = make_detector(
        args.detector,
        dictionary=args.dictionary,
        pattern=parse_pattern(args.pattern),
        max_work_px=_PHOTO_WORK_PX,
        **extra,
    )
    status = 0
    for path in args.images:
        try:
            gray = read_gray(path)  # applies the EXIF orientation, as viewers do
        except InputError as exc:
            print(f"pbvs-companion detect: error: {exc}", file=sys.stderr)
            status = 2
            continue
        h, w = gray.shape
        dets = _detect_all(detector, gray)
        if args.json:
            doc = {
                "image": path,
                "width": w,
                "height": h,
                "detections": [
                    {
                        "id": d.marker_id,
                        "center_px": [round(d.center_px[0], 3), round(d.center_px[1], 3)],
                        "corners_px": [[round(u, 3), round(v, 3)] for u, v in d.corners_px],
                        "quality": round(d.quality, 3),
                    }
                    for d in dets
                ],
            }
            print(json.dumps(doc), flush=True)
        else:
            print(f"{path}: {w}x{h}, {len(dets)} {args.detector} detection{'s' if len(dets) != 1 else ''}")
            for d in dets:
                ident = f"id {d.marker_id}" if d.marker_id is not None else "board"
                print(f"  {ident}: centre ({d.center_px[0]:.2f}, {d.center_px[1]:.2f}) px, quality {d.quality:.2f}")
    return status
