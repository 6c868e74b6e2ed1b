"""``pbvs-companion fc-check``: does the flight controller's configuration match the output mode?

It reads from the live FC (``fc.endpoint``, or ``--endpoint``) every parameter of the file shipped
for its autopilot and ``fc.output.mode`` (``pbvs_companion/fc/params/``), and names each one that
differs, with the value expected. ``--saved FILE`` checks a parameter file saved from the FC
instead; ``--print-params`` prints the shipped file, to load it whole from a ground station.
Exit status: 0 every line as expected, 1 a parameter differs or is missing (or no FC answered),
2 bad input.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from pathlib import Path

from pbvs_companion.cli._args import endpoint, float_in, input_file
from pbvs_companion.errors import InputError, LinkError
from pbvs_companion.fc.paramfile import MAX_PARAM_FILE_BYTES
from pbvs_companion.files import MAX_CONFIG_BYTES

MODES = ("gps_input", "vision_position", "global_position_sensor")


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "fc-check",
        help="check the flight controller's parameters against the configured output mode",
        description=__doc__.splitlines()[0].split(": ", 1)[1],
    )
    files = (
        ("--config", MAX_CONFIG_BYTES, "the daemon's config (endpoint, mode, signing)"),
        ("--params", MAX_PARAM_FILE_BYTES, "check against this file, not the shipped one"),
        ("--saved", MAX_PARAM_FILE_BYTES, "a parameter file saved from the FC, instead of a live FC"),
    )
    for flag, max_bytes, help_text in files:
        parser.add_argument(flag, type=input_file(max_bytes), metavar="FILE", help=help_text)
    parser.add_argument(
        "--endpoint", type=endpoint, metavar="EP", help="instead of fc.endpoint, e.g. tcp:127.0.0.1:5762"
    )
    parser.add_argument("--mode", choices=MODES, help="instead of fc.output.mode")
    parser.add_argument(
        "--timeout", type=float_in(0.0, 600.0, lo_open=True, unit="s"), default=10.0, metavar="S", help="default 10 s"
    )
    parser.add_argument(
        "--autopilot", choices=("ardupilot", "px4"), help="with --saved or --print-params (a live FC says itself)"
    )
    parser.add_argument("--print-params", action="store_true", help="print the shipped file for the mode and exit")
    parser.set_defaults(func=run)
    return parser


def _fc_config(args: argparse.Namespace):  # -> FcConfig
    from pydantic import ValidationError

    from pbvs_companion.config import load_config, validation_problems
    from pbvs_companion.config.fc import FcConfig

    fc = load_config(args.config).fc if args.config is not None else FcConfig()
    updates: dict[str, object] = {}
    if args.endpoint is not None:
        updates["endpoint"] = args.endpoint
    if args.mode is not None:
        updates["output"] = {**fc.output.model_dump(), "mode": args.mode}
    if updates:
        try:
            fc = FcConfig.model_validate({**fc.model_dump(), **updates})
        except ValidationError as exc:
            problems = validation_problems(exc)
            raise InputError("; ".join(f"fc.{path}: {reason}" for path, reason in problems)) from None
    return fc


def _expected(args: argparse.Namespace, autopilot: str, fc, *, add_ons: bool = True) -> tuple[list, str]:
    """The lines to check; PX4's AGP slot ID must be the daemon's ``fc.output.sensor_id``; with
    ``[fc.landing_target]`` on an ArduPilot, the precision-landing add-on's lines too."""
    import dataclasses

    from pbvs_companion.fc.paramfile import load_param_file, precland_param_path, shipped_param_path

    mode = fc.output.mode
    path = args.params if args.params is not None else shipped_param_path(autopilot, mode)
    specs = load_param_file(path)
    if autopilot == "px4" and mode == "global_position_sensor":
        specs = [
            dataclasses.replace(s, value=float(fc.output.sensor_id)) if s.name == "EKF2_AGP0_ID" else s for s in specs
        ]
    if add_ons and autopilot == "ardupilot" and fc.landing_target.enabled and args.params is None:
        return [*specs, *load_param_file(precland_param_path())], f"{path} + {precland_param_path().name}"
    return specs, str(path)


def _report(checks: list, mode: str) -> int:
    from pbvs_companion.fc.paramfile import format_check

    for check in checks:
        print(format_check(check, mode))
    count = {s: sum(c.status == s for c in checks) for s in ("ok", "differs", "missing", "adapt")}
    failed = count["differs"] + count["missing"]
    print(
        f"{len(checks)} parameters: {count['ok']} ok, {count['differs']} differ, {count['missing']} missing, "
        f"{count['adapt']} yours to adapt ([wiring]/[measured]): {'FAIL' if failed else 'PASS'}"
    )
    if failed:
        print(
            "Load the file whole and reboot (GPS*_TYPE and VISO_TYPE take effect at boot); see docs/flight-controller.md."
        )
    return 1 if failed else 0


def run(args: argparse.Namespace) -> int:
    from pbvs_companion.fc.paramfile import check_params, load_param_file

    fc = _fc_config(args)
    mode = fc.output.mode
    if args.print_params:
        if args.autopilot is None:
            raise InputError("--print-params needs --autopilot")
        _, path = _expected(args, args.autopilot, fc, add_ons=False)
        sys.stdout.write(Path(path).read_text(encoding="utf-8"))
        return 0
    if args.saved is not None:
        if args.autopilot is None:
            raise InputError("--saved needs --autopilot (a saved file does not say which autopilot wrote it)")
        specs, path = _expected(args, args.autopilot, fc)
        saved = {s.name: s.value for s in load_param_file(args.saved)}
        print(f"pbvs-companion fc-check: {args.saved} ({args.autopilot}), fc.output.mode {mode}, against {path}")
        return _report(check_params(specs, saved), mode)
    return asyncio.run(_check_live(args, fc))


async def _check_live(args: argparse.Namespace, fc) -> int:
    from pbvs_companion.fc.codec import load_signing_key
    from pbvs_companion.fc.paramfile import check_params, load_param_file, shipped_names
    from pbvs_companion.fc.paramread import read_fc_params

    mode = fc.output.mode
    key = load_signing_key(fc.signing_key_file) if fc.signing_key_file is not None else None
    # Without --params, every name any shipped file sets: the autopilot is known only once it answers.
    names = [s.name for s in load_param_file(args.params)] if args.params is not None else shipped_names()
    try:
        found = await read_fc_params(
            fc.endpoint, names, source_system=fc.source_system, signing_key=key, timeout_s=args.timeout
        )
    except LinkError as exc:
        print(f"pbvs-companion fc-check: error: {exc}", file=sys.stderr)
        return 1
    if found.autopilot not in ("ardupilot", "px4"):
        raise InputError(f"the autopilot on {fc.endpoint} is neither ArduPilot nor PX4: no parameter file for it")
    specs, path = _expected(args, found.autopilot, fc)
    print(
        f"pbvs-companion fc-check: {found.autopilot} (system {found.system}) on {fc.endpoint}, "
        f"fc.output.mode {mode}, against {path}"
    )
    return _report(check_params(specs, found.values), mode)


def main(argv: list[str] | None = None) -> int:
    """Run this subcommand alone (``python -m pbvs_companion.cli.fc_check``)."""
    from pbvs_companion.cli import main as cli_main

    return cli_main(["fc-check", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
