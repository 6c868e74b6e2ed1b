"""``pbvs-companion calibrate INPUT... --square-m S``: camera intrinsics from chessboard images or a video."""

from __future__ import annotations

import argparse

from pbvs_companion.cli._args import float_in, int_in, output_file


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("calibrate", help="calibrate the camera from chessboard images or a video")
    parser.add_argument("inputs", metavar="INPUT", nargs="+", help="image files and/or video files")
    parser.add_argument("--pattern", default="8x6", help="inner corners COLSxROWS (default 8x6)")
    parser.add_argument(
        "--square-m", type=float_in(0.0, 5.0, lo_open=True), required=True, help="side of one square, metres"
    )
    parser.add_argument(
        "--output", "-o", type=output_file, default="camera.json", help="calibration file to write (JSON)"
    )
    parser.add_argument("--every", type=int_in(1, 100_000), default=15, help="use every N-th video frame (default 15)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    import cv2

    from pbvs_companion.vision import parse_pattern
    from pbvs_companion.vision.calibration import calibrate, iter_views
    from pbvs_companion.vision.camera import save_calibration

    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # our one-line message is enough
    result = calibrate(iter_views(args.inputs, args.every), parse_pattern(args.pattern), args.square_m)
    cam = result.camera
    save_calibration(cam, args.output)
    print(f"board found in {result.views_used} of {result.views_total} views")
    print(
        f"fx {cam.fx_px:.2f}  fy {cam.fy_px:.2f}  cx {cam.cx_px:.2f}  cy {cam.cy_px:.2f}  ({cam.width_px}x{cam.height_px})"
    )
    print("dist " + " ".join(f"{k:.5f}" for k in cam.dist))
    print(f"reprojection error: {cam.rms_px:.3f} px rms (worst view {max(result.per_view_rms_px):.3f} px)")
    print(f"wrote {args.output}")
    return 0
