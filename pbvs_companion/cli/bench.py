"""``pbvs-companion bench``: time every detector through the tracker on rendered 1920x1080 frames."""

from __future__ import annotations

import argparse
import json
import sys

from pbvs_companion.cli._args import float_in, int_in


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("bench", help="benchmark the landmark detectors on rendered frames")
    parser.add_argument(
        "--frames", type=int_in(10, 100_000), default=600, help="frames with the landmark per scene (default 600)"
    )
    parser.add_argument(
        "--budget-ms", type=float_in(0.5, 1000.0), default=20.0, help="tracker frame budget (default 20)"
    )
    parser.add_argument("--seed", type=int_in(0, 2**32 - 1), default=0)
    parser.add_argument("--json", action="store_true", help="print the JSON document instead of a table")
    parser.set_defaults(func=run)
    return parser


_COLUMNS = (
    ("track_p50_ms", "track p50 ms"),
    ("track_p99_ms", "track p99 ms"),
    ("acquire_p99_ms", "acquire p99 ms"),
    ("fps", "fps"),
    ("detect_rate", "detect rate"),
    ("false_detection_rate", "false rate"),
    ("center_err_px_p50", "centre err p50 px"),
)


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.sim.vision_bench import run_bench

    progress = None if args.json else (lambda msg: print(msg, file=sys.stderr, flush=True))
    result = run_bench(args.frames, budget_ms=args.budget_ms, seed=args.seed, progress=progress)
    if args.json:
        print(json.dumps(result))
        return 0
    m = result["machine"]
    w, h = result["resolution"]
    print(f"{w}x{h}, 1 thread, {result['frames']} frames with the landmark + {result['no_landmark_frames']} without")
    print(f"machine: {m['cpu']}, {m['cores']} cores, python {m['python']}, opencv {m['opencv']}")
    header = f"{'detector':<12}" + "".join(f"{label:>19}" for _, label in _COLUMNS)
    print(header)
    for name, row in result["detectors"].items():
        cells = "".join(f"{'-' if row[key] is None else row[key]:>19}" for key, _ in _COLUMNS)
        print(f"{name:<12}{cells}")
    return 0
