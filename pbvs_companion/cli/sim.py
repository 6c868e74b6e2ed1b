"""``pbvs-companion sim``: the real daemon against the built-in simulator, with the paper's Table 2."""

from __future__ import annotations

import argparse
import json
import sys

from pbvs_companion.cli._args import endpoint, float_in, input_file, int_in, output_file
from pbvs_companion.errors import InputError
from pbvs_companion.files import MAX_CONFIG_BYTES

# The scenario's own limit (pbvs_companion.sim.scenario.Scenario.duration_s); under a second no
# fix is made.
_MIN_DURATION_S, _MAX_DURATION_S = 1.0, 3600.0


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sim",
        help="run the daemon against a simulated aircraft and report its accuracy (the main job)",
        description="Run the real daemon, through the gimbal emulator on a pty, a rendered camera and an autopilot "
        "test peer on loopback, and print its accuracy laid out like the paper's Table 2.",
    )
    source = parser.add_mutually_exclusive_group()
    source.add_argument(
        "--scenario", default="paper-field", metavar="NAME", help="a built-in scenario (default paper-field)"
    )
    source.add_argument(
        "--config", type=input_file(MAX_CONFIG_BYTES), metavar="FILE", help="your own scenario file (same keys)"
    )
    parser.add_argument("--duration", type=float_in(_MIN_DURATION_S, _MAX_DURATION_S, unit="s"), metavar="S")
    parser.add_argument("--seed", type=int_in(0, 2**32 - 1), metavar="N")
    parser.add_argument(
        "--spoof-rate",
        type=float_in(0.0, 100.0, unit="m/s"),
        metavar="M_S",
        help="the GNSS spoofer's drift rate of a scenario with [gnss.spoof] (gnss-spoof: 0.5)",
    )
    parser.add_argument(
        "--gimbal",
        choices=("stm32", "siyi", "mavlink"),
        help="the emulated gimbal and the daemon's backend (default: the scenario's gimbal.backend, stm32)",
    )
    parser.add_argument("--report", type=output_file, metavar="FILE.json")
    parser.add_argument("--plot", type=output_file, metavar="FILE.png")
    parser.add_argument("--record", type=output_file, metavar="FILE")
    parser.add_argument(
        "--fc-endpoint", type=endpoint, metavar="EP", help="an external flight controller, e.g. tcp:127.0.0.1:5760"
    )
    parser.add_argument(
        "--truth-from-fc",
        action="store_true",
        help="take the vehicle truth from the FC's simulator (ArduPilot SIMSTATE, PX4 SIH "
        "HIL_STATE_QUATERNION) instead of the scenario's route; needs --fc-endpoint",
    )
    parser.add_argument("--realtime", action="store_true", help="pace the simulation to the wall clock")
    parser.add_argument(
        "--fc-output-mode",
        choices=("gps_input", "vision_position", "global_position_sensor"),
        help="the daemon's fc.output.mode (default gps_input), e.g. against SITL loaded with that mode's parameters",
    )
    parser.add_argument(
        "--ui",
        type=_listen,
        metavar="HOST:PORT",
        help="serve the operator's web page while it flies, e.g. 127.0.0.1:8080 (implies --realtime)",
    )
    parser.add_argument(
        "--set",
        type=_daemon_key,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a daemon config key over the scenario's, e.g. camera.process_every_n=2 (the degrade ladder, "
        "docs/performance.md); repeatable",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.set_defaults(func=run)
    return parser


def _listen(value: str) -> str:
    from pbvs_companion.config.ui import split_listen

    try:
        split_listen(value)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


class _Progress:
    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and sys.stderr.isatty()
        self._last = -1

    def __call__(self, done_s: float, total_s: float) -> None:
        if not self.enabled:
            return
        width = 40
        filled = int(width * min(1.0, done_s / total_s))
        if filled == self._last and done_s < total_s:
            return
        self._last = filled
        sys.stderr.write(f"\r  [{'#' * filled}{'.' * (width - filled)}] {done_s:5.1f} / {total_s:.0f} s simulated")
        if done_s >= total_s:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _daemon_key(text: str) -> tuple[list[str], object]:
    """KEY=VALUE: a dotted daemon config key and a TOML value (a bare word is a string)."""
    import tomllib

    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r}: KEY=VALUE expected, e.g. camera.process_every_n=2")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip().split("."), value


def _overrides(sets: list[tuple[list[str], object]]) -> dict[str, object] | None:
    out: dict[str, object] = {}
    for dotted, value in sets:
        table = out
        for part in dotted[:-1]:
            table = table.setdefault(part, {})  # type: ignore[assignment]
        table[dotted[-1]] = value
    return out or None


def _base_config(args: argparse.Namespace) -> dict[str, object] | None:
    base: dict[str, object] = {"version": 1}
    if args.fc_output_mode is not None:
        base["fc"] = {"output": {"mode": args.fc_output_mode}}
    if args.ui is not None:
        base["ui"] = {"listen": args.ui}
    return base if len(base) > 1 else None


def run(args: argparse.Namespace) -> int:
    import logging

    from pbvs_companion.report import format_report
    from pbvs_companion.sim.runner import SimOptions, run_simulation
    from pbvs_companion.sim.scenario import load_scenario, with_overrides

    if args.truth_from_fc and args.fc_endpoint is None:
        raise InputError("--truth-from-fc needs --fc-endpoint (the simulated FC whose SIMSTATE is the truth)")
    scenario = load_scenario(args.config if args.config is not None else args.scenario)
    if args.spoof_rate is not None and scenario.gnss.spoof is None:
        raise InputError(f"--spoof-rate: scenario {scenario.name} has no [gnss.spoof]")
    scenario = with_overrides(
        scenario, duration_s=args.duration, seed=args.seed, gimbal=args.gimbal, spoof_rate_m_s=args.spoof_rate
    )
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    print(
        f"pbvs-companion sim: scenario {scenario.name}, seed {scenario.seed}, {scenario.duration_s:.0f} s, "
        f"gimbal {scenario.gimbal.backend}",
        file=sys.stderr,
    )
    result = run_simulation(
        SimOptions(
            scenario=scenario,
            record=args.record,
            fc_endpoint=args.fc_endpoint,
            truth_from_fc=args.truth_from_fc,
            realtime=args.realtime or args.ui is not None,
            base_config=_base_config(args),
            overrides=_overrides(args.set),
            progress=_Progress(not args.quiet),
        )
    )
    print(format_report(result.report))
    print(f"wall time {result.wall_s:.1f} s for {scenario.duration_s:.0f} s simulated")
    if args.report is not None:
        args.report.write_text(json.dumps(result.report, indent=2) + "\n", encoding="utf-8")
    if args.plot is not None:
        from pbvs_companion.sim.plot import plot_run

        plot_run(result.trace, args.plot, title=f"{scenario.name} (seed {scenario.seed})")
    servo = result.report.get("servo")
    if servo is not None and not servo["measured"]:
        # A servo-step run that could not see its step measured nothing: it must not pass as a figure.
        print(f"pbvs-companion sim: no servo step measured: {servo['reason']}", file=sys.stderr)
        return 1
    return 0
