"""``pbvs-companion run --config FILE``: the daemon, as systemd runs it."""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import sys
from pathlib import Path

from pbvs_companion.config import PbvsConfig, load_config


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("run", help="run the companion daemon")
    parser.add_argument("--config", required=True, type=Path, metavar="FILE")
    parser.add_argument("--record", type=Path, metavar="FILE", help="flight record file (default: in record_dir)")
    parser.set_defaults(func=run)
    return parser


def configure_logging(level: str) -> None:
    # The journal stamps every line itself; a terminal user gets the time.
    fmt = (
        "%(levelname)s %(name)s: %(message)s"
        if not sys.stderr.isatty()
        else "%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    logging.basicConfig(level=getattr(logging, level), format=fmt, stream=sys.stderr, force=True)


def record_path(config: PbvsConfig, explicit: Path | None) -> Path | None:
    if explicit is not None:
        return explicit
    if config.daemon.record_dir is None:
        return None
    import datetime as dt

    from pbvs_companion import clock

    stamp = dt.datetime.fromtimestamp(clock.wall_ns() / 1e9, dt.UTC).strftime("%Y%m%dT%H%M%SZ")
    return config.daemon.record_dir / f"flight-{stamp}.pbvsrec"


async def serve(config: PbvsConfig, record: Path | None, config_text: str) -> int:
    from pbvs_companion.daemon.app import Daemon
    from pbvs_companion.daemon.recorder import Recorder

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    recorder = None
    if record is not None:
        recorder = Recorder(record, max_bytes=int(config.daemon.record_max_mb * 1e6), metadata={"config": config_text})
    try:
        await Daemon(config, recorder=recorder).run(stop)
    finally:
        if recorder is not None:
            recorder.close()
    return 0


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)  # exits 2 with every key.path: reason before anything starts
    configure_logging(config.daemon.log_level)
    return asyncio.run(serve(config, record_path(config, args.record), args.config.read_text(encoding="utf-8")))
