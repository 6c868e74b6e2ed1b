"""The accuracy benchmark of issue 7: ``pbvs-companion sim`` for seeds 1-5, the worst seed vs the targets.

Usage: python tools/accuracy_seeds.py [--seeds 1 2 3 4 5] [--scenarios paper-field paper-sim]
                                      [--duration S] [--json FILE]

Each run is ``python -m pbvs_companion sim --scenario S --seed N --report FILE --quiet`` in its own
process, one after another (never in parallel: the wall-time target is measured). Per run it prints
the error radius mean and RMSE, the lock fraction, the filter's predicted 1-sigma radius over the
RMSE, the worst error over the 1-sigma radius claimed (fix by fix), the wall time and the process's peak RSS (``wait4`` rusage: the simulator and the daemon in
one process, so an upper bound on the daemon's). Then, per scenario, the worst seed against the
issue's targets table (PASS/FAIL each) and the machine. Exit status 0 only if every target passed.
With ``--duration`` shorter than the scenario's the figures prove the tool, not the targets.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# issue 7, "Targets": (key, limit, kind); the statistics are over all fixes after first lock.
TARGETS: dict[str, list[tuple[str, float, str]]] = {
    "paper-sim": [("mean_m", 0.03, "max"), ("rmse_m", 0.04, "max")],
    "paper-field": [
        ("mean_m", 0.35, "max"),
        ("rmse_m", 0.45, "max"),
        ("lock_fraction", 0.99, "min"),
        ("sigma_ratio", 1.5, "factor"),
        ("wall_over_sim", 1.0, "max"),  # a 90 s run in <= 90 s of wall time
        ("peak_rss_mb", 300.0, "max"),  # the daemon's steady RSS <= 300 MB (this is sim + daemon)
    ],
}
PAPER = {"paper-sim": "the paper: 0.110 m / 0.121 m", "paper-field": "the paper: 0.874 m / 1.079 m"}


@dataclass(frozen=True, slots=True)
class RunFigures:
    scenario: str
    seed: int
    duration_s: float
    fixes: int
    mean_m: float
    rmse_m: float
    lock_fraction: float
    predicted_sigma_m: float
    sigma_ratio: float
    worst_error_over_sigma: float
    wall_s: float
    wall_over_sim: float
    peak_rss_mb: float
    returncode: int


def _num(value: object) -> float:
    return float(value) if isinstance(value, int | float) and value is not None else math.nan


def run_one(scenario: str, seed: int, duration_s: float | None, work_dir: Path) -> RunFigures:
    """One ``sim`` run in a child process; wall time and peak RSS from wait4."""
    report_path = work_dir / f"{scenario}-seed{seed}.json"
    cmd = [sys.executable, "-m", "pbvs_companion", "sim", "--scenario", scenario, "--seed", str(seed)]
    if duration_s is not None:
        cmd += ["--duration", f"{duration_s:g}"]
    cmd += ["--report", str(report_path), "--quiet"]
    t0 = time.monotonic()
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert proc.stderr is not None
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall_s = time.monotonic() - t0
    if proc.returncode != 0 or not report_path.is_file():
        sys.stderr.write(err.decode(errors="replace")[-2000:])
        report: dict = {}
    else:
        report = json.loads(report_path.read_text(encoding="utf-8"))
    radius = report.get("error_radius_m") or {}
    rmse = _num(radius.get("rmse"))
    sigma = _num(report.get("predicted_sigma_m"))
    duration = _num(report.get("duration_s")) if report else (duration_s or math.nan)
    return RunFigures(
        scenario=scenario,
        seed=seed,
        duration_s=duration,
        fixes=int(report.get("fixes") or 0),
        mean_m=_num(radius.get("mean")),
        rmse_m=rmse,
        lock_fraction=_num(report.get("lock_fraction")),
        predicted_sigma_m=sigma,
        sigma_ratio=sigma / rmse if rmse > 0.0 else math.nan,
        worst_error_over_sigma=_num(report.get("worst_error_over_sigma")),
        wall_s=wall_s,
        wall_over_sim=wall_s / duration if duration > 0.0 else math.nan,
        peak_rss_mb=usage.ru_maxrss / 1024.0,  # kB on Linux
        returncode=proc.returncode,
    )


def _badness(value: float, limit: float, kind: str) -> float:
    """How far past (>0) or inside (<=0) its limit a value is, comparable across seeds."""
    if not math.isfinite(value) or (kind == "factor" and value <= 0.0):
        return math.inf
    if kind == "max":
        return value - limit
    if kind == "min":
        return limit - value
    return abs(math.log(value)) - math.log(limit)


def judge(runs: list[RunFigures], scenario: str) -> list[tuple[str, str, float, int, bool]]:
    """(target, limit text, worst value, its seed, PASS) for each target of ``scenario``."""
    out = []
    for key, limit, kind in TARGETS.get(scenario, []):
        worst = max(runs, key=lambda r: _badness(getattr(r, key), limit, kind))
        value = getattr(worst, key)
        text = {"max": f"<= {limit:g}", "min": f">= {limit:g}", "factor": f"within x{limit:g} of 1"}[kind]
        out.append((key, text, value, worst.seed, _badness(value, limit, kind) <= 0.0))
    return out


def machine() -> str:
    load = os.getloadavg()
    return (
        f"{platform.platform()}, {platform.machine()} {platform.processor() or ''}".rstrip()
        + f", {os.cpu_count()} cores, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f},"
        + f" Python {platform.python_version()}"
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5], metavar="N")
    parser.add_argument("--scenarios", nargs="+", default=["paper-field", "paper-sim"], metavar="NAME")
    parser.add_argument("--duration", type=float, metavar="S", help="override every scenario's duration")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write every figure as JSON")
    args = parser.parse_args(argv)
    if args.duration is not None and not args.duration > 0.0:
        parser.error("--duration must be positive")

    print(f"machine at start: {machine()}")
    runs: list[RunFigures] = []
    header = (
        f"{'scenario':<13}{'seed':>5}{'fixes':>7}{'mean m':>9}{'RMSE m':>9}{'lock':>7}"
        f"{'sigma/RMSE':>11}{'err/sig max':>12}{'wall s':>8}{'wall/sim':>9}{'peak RSS MB':>12}"
    )
    print(header)
    with tempfile.TemporaryDirectory(prefix="pbvs-accuracy-") as tmp:
        for scenario in args.scenarios:
            for seed in args.seeds:
                r = run_one(scenario, seed, args.duration, Path(tmp))
                runs.append(r)
                note = "" if r.returncode == 0 else f"  (exit status {r.returncode})"
                print(
                    f"{r.scenario:<13}{r.seed:>5}{r.fixes:>7}{r.mean_m:>9.3f}{r.rmse_m:>9.3f}{r.lock_fraction:>7.3f}"
                    f"{r.sigma_ratio:>11.2f}{r.worst_error_over_sigma:>12.2f}{r.wall_s:>8.1f}{r.wall_over_sim:>9.2f}{r.peak_rss_mb:>12.0f}{note}",
                    flush=True,
                )

    all_pass = True
    verdicts: dict[str, list[dict]] = {}
    for scenario in args.scenarios:
        mine = [r for r in runs if r.scenario == scenario]
        results = judge(mine, scenario)
        if not results:
            print(f"\n{scenario}: no targets in the issue's table")
            continue
        print(f"\n{scenario}, worst of seeds {' '.join(str(s) for s in args.seeds)} ({PAPER.get(scenario, '')}):")
        verdicts[scenario] = []
        for key, text, value, seed, ok in results:
            all_pass &= ok
            print(f"  {key:<14}{value:>9.3f}  target {text:<16} seed {seed:<3} {'PASS' if ok else 'FAIL'}")
            verdicts[scenario].append({"target": key, "limit": text, "worst": value, "seed": seed, "pass": ok})
    if args.duration is not None:
        print(f"\nnote: --duration {args.duration:g} s; the targets are for the scenarios' own durations")
    print(f"machine at end: {machine()}")
    print("the run's peak RSS is the whole sim process (simulator + daemon): an upper bound on the daemon's")
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {"machine": machine(), "runs": [asdict(r) for r in runs], "targets": verdicts},
                indent=2,
            )
            + "\n",
            encoding="utf-8",
        )
    return 0 if all_pass else 1


if __name__ == "__main__":
    sys.exit(main())
