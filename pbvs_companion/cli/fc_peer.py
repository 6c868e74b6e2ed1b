"""``pbvs-companion fc-peer``: run the autopilot test double (ArduPilot or PX4) on loopback."""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence

from pbvs_companion.cli._args import float_in, geo_point, input_file, output_file, port
from pbvs_companion.errors import LinkError
from pbvs_companion.files import MAX_CONFIG_BYTES, MAX_KEY_BYTES

# A week: longer runs are "until killed" (no --duration).
_MAX_DURATION_S = 7 * 86400.0


def _listen(text: str) -> str:
    kind, _, rest = text.partition(":")
    host, _, number = rest.rpartition(":")
    if kind not in ("udp", "tcp") or not host:
        raise argparse.ArgumentTypeError(f"expected udp:HOST:PORT or tcp:HOST:PORT, got {text!r}")
    port(number)
    return text


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("fc-peer", help="run the autopilot test peer (a MAVLink test double)")
    parser.add_argument(
        "--listen", required=True, type=_listen, metavar="udp:HOST:PORT|tcp:HOST:PORT", help="port 0 picks a free one"
    )
    parser.add_argument("--autopilot", choices=("ardupilot", "px4"), default="ardupilot")
    parser.add_argument(
        "--profile", type=input_file(MAX_CONFIG_BYTES), metavar="FILE", help="GNSS profile (.toml or .json)"
    )
    parser.add_argument("--position", type=geo_point, default=(-35.363261, 149.165230, 584.0), metavar="LAT,LON,ALT_M")
    parser.add_argument(
        "--origin", type=geo_point, metavar="LAT,LON,ALT_M", help="EKF origin (default: none until set)"
    )
    parser.add_argument("--home", type=geo_point, metavar="LAT,LON,ALT_M")
    parser.add_argument("--signing-key-file", type=input_file(MAX_KEY_BYTES), metavar="FILE")
    parser.add_argument(
        "--record", type=output_file, metavar="FILE.jsonl", help="write every received message as a JSON line"
    )
    parser.add_argument(
        "--duration",
        type=float_in(0.0, _MAX_DURATION_S, lo_open=True, unit="s"),
        metavar="S",
        help="exit after S seconds (default: run until killed)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.fc.codec import load_signing_key
    from pbvs_companion.fc.encoders import GeoOrigin
    from pbvs_companion.sim.fc_peer import GnssProfile, PeerRunOptions, load_profile, run_peer

    opts = PeerRunOptions(
        listen=args.listen,
        autopilot=args.autopilot,
        profile=load_profile(args.profile) if args.profile else GnssProfile(),
        signing_key=load_signing_key(args.signing_key_file) if args.signing_key_file else None,
        origin=GeoOrigin(*args.origin) if args.origin else None,
        home=GeoOrigin(*args.home) if args.home else None,
        lat_deg=args.position[0],
        lon_deg=args.position[1],
        alt_m=args.position[2],
        duration_s=args.duration,
        record=args.record,
    )

    def ready(peer: object) -> None:
        print(f"listening on {peer.address}", flush=True)  # type: ignore[attr-defined]

    try:
        asyncio.run(run_peer(opts, ready))
    except KeyboardInterrupt:
        pass
    except (OSError, LinkError) as exc:
        print(f"pbvs-companion fc-peer: error: {exc}", file=sys.stderr)
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Run this subcommand alone (``python -m pbvs_companion.cli.fc_peer``): the CLI's own entry point."""
    from pbvs_companion.cli import main as cli_main

    return cli_main(["fc-peer", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
