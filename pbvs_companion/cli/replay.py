"""``pbvs-companion replay FILE``: re-run attitude, height, fix and filter on a flight recording."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pbvs_companion.cli._args import input_file, output_file
from pbvs_companion.errors import ConfigError, InputError
from pbvs_companion.files import MAX_CONFIG_BYTES


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "replay",
        help="re-run the estimators on a flight recording with another config (tuning)",
        description="Feed a recording from `run` or `sim --record` through the daemon's estimation chain "
        "(attitude, height, per-frame fix, position filter) with the recorded config, or with the keys of "
        "--config on top of it, and print the sim report: against the truth when the recording has it, "
        "otherwise against the flight controller's GNSS while it was good.",
    )
    # Checked by replay_file (a regular file), as the library call checks it.
    parser.add_argument("file", type=Path, metavar="FILE", help="a .pbvsrec recording")
    parser.add_argument(
        "--config",
        type=input_file(MAX_CONFIG_BYTES),
        metavar="FILE",
        help="a daemon config (TOML); its keys override the recorded config's",
    )
    parser.add_argument("--report", type=output_file, metavar="FILE.json")
    parser.add_argument("--plot", type=output_file, metavar="FILE.png")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.config import read_toml
    from pbvs_companion.replay import replay_file
    from pbvs_companion.report import format_report

    override = None
    if args.config is not None:
        try:
            override = read_toml(args.config)
        except ConfigError as exc:
            raise InputError(f"argument --config: {exc}") from None
    result = replay_file(args.file, override=override)
    info = result.report["replay"]
    print(format_report(result.report, command="replay"))
    vs = info["vs_recorded_m"]
    reference = "the recorded truth" if result.reference == "truth" else "the FC's GNSS while it was good"
    print(f"scored against {reference}: {info['estimates_scored']} of {info['estimates']} estimates")
    if vs["median"] is not None:
        print(
            f"vs recorded    {info['recorded_estimates']} recorded estimates; replayed minus recorded "
            f"median {vs['median']:.4f} m, max {vs['max']:.4f} m"
        )
    speed = info["samples"] / result.wall_s if result.wall_s > 0 else float("inf")
    print(f"replayed {info['records']} records ({info['samples']} inputs) in {result.wall_s:.1f} s ({speed:.0f}/s)")
    if result.cut_off:
        print("warning: the recording is cut off (power loss?); replayed up to its end", file=sys.stderr)
    if info["ignored_keys"]:
        keys = ", ".join(info["ignored_keys"])
        print(f"note: replay does not re-run what these keys act on (the recording's stands): {keys}", file=sys.stderr)
    if info["capped"]:
        print("warning: the recording stopped at its size cap (daemon.record_max_mb)", file=sys.stderr)
    if result.dropped:
        print(f"warning: the recorder dropped {result.dropped} records (a full disk?)", file=sys.stderr)
    if args.report is not None:
        args.report.write_text(json.dumps(result.report, indent=2) + "\n", encoding="utf-8")
    if args.plot is not None:
        from pbvs_companion.sim.plot import plot_run

        plot_run(result.trace, args.plot, title=f"replay of {args.file.name} ({result.reference})")
    return 0
