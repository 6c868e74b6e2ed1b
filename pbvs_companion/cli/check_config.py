"""``pbvs-companion check-config FILE``: validate a config without starting anything.

It runs what ``run`` runs before it starts (:func:`pbvs_companion.daemon.startup.load_startup`),
so a config that passes here is not refused when the service starts. Deprecated keys and
sections for a gimbal backend that is not selected are warnings on stderr; the exit status stays 0.
"""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("check-config", help="validate a TOML config file and everything it names")
    parser.add_argument("file", metavar="FILE")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.daemon.startup import load_startup

    startup = load_startup(args.file)
    # Deprecated keys and unused sections: the config runs, and the user learns what to change.
    for path, reason in startup.warnings:
        print(f"warning: {path}: {reason}", file=sys.stderr)
    print("ok")
    return 0
