"""``pbvs-companion check-config FILE``: validate a config without starting anything."""

from __future__ import annotations

import argparse

from pbvs_companion.config import load_config


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("check-config", help="validate a TOML config file")
    parser.add_argument("file", metavar="FILE")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    load_config(args.file)
    print("ok")
    return 0
