"""Issue 23's time-offset target: simulated recordings with a wrong camera latency, recovered by the tool.

Usage: python tools/time_offset_check.py [--errors-ms 5 15 30] [--seeds 1 2 3] [--scenario paper-field]
                                         [--duration S] [--keep DIR]

For each latency error and seed: ``pbvs-companion sim --record`` with the scenario's
``camera.latency_error_ms`` set (the daemon's configured latency is too long by that much), then
``pbvs-companion time-offset --json`` on the recording, both as a user runs them, one at a time.
Prints the recovered error, its 1-sigma, how far off it is, the IMU stamps' lag behind the truth
(the gimbal link's least delay, which the daemon's clock sync cannot see and the tool rightly
finds: the frames are matched to those stamps), the pairs dropped as false detections, and
whether it is within 2 ms of the error and within its 1-sigma of the error plus that lag. Exit status 0 only if every run is within 2 ms.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
_WITHIN_S = 0.002


def _scenario_file(scenario: str, error_ms: float, work: Path) -> Path:
    text = (REPO / "pbvs_companion" / "sim" / "scenarios" / f"{scenario}.toml").read_text(encoding="utf-8")
    key = f"latency_error_ms = {error_ms!r}"
    if "latency_error_ms = 0.0" in text:
        text = text.replace("latency_error_ms = 0.0", key)
    elif "\n[camera]\n" in text:
        text = text.replace("\n[camera]\n", f"\n[camera]\n{key}\n", 1)
    else:
        text += f"\n[camera]\n{key}\n"
    path = work / f"{scenario}-{error_ms:g}ms.toml"
    path.write_text(text, encoding="utf-8")
    if tomllib.loads(text)["camera"]["latency_error_ms"] != error_ms:
        raise SystemExit(f"could not set camera.latency_error_ms in {scenario}.toml")
    return path


def _run(scenario_file: Path, seed: int, duration_s: float | None, work: Path) -> dict:
    record = work / f"{scenario_file.stem}-seed{seed}.pbvsrec"
    report = record.with_suffix(".json")
    sim = [sys.executable, "-m", "pbvs_companion", "sim", "--config", str(scenario_file), "--seed", str(seed)]
    sim += ["--record", str(record), "--report", str(report), "--quiet"]
    sim += ["--duration", str(duration_s)] if duration_s else []
    subprocess.run(sim, check=True, stdout=subprocess.DEVNULL, cwd=REPO)
    lag_ms = json.loads(report.read_text(encoding="utf-8"))["simulator"].get("imu_stamp_lag_ms")
    done = subprocess.run(
        [sys.executable, "-m", "pbvs_companion", "time-offset", str(record), "--json"],
        capture_output=True,
        text=True,
        cwd=REPO,
        check=False,
    )
    if done.returncode != 0:
        return {"error": done.stderr.strip()}
    return {**json.loads(done.stdout), "imu_stamp_lag_ms": lag_ms}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--errors-ms", type=float, nargs="+", default=[5.0, 15.0, 30.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--scenario", default="paper-field")
    parser.add_argument("--duration", type=float, default=None, help="seconds simulated (default the scenario's)")
    parser.add_argument("--keep", type=Path, default=None, help="keep the recordings and sim reports in this directory")
    args = parser.parse_args()
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}")
    print(
        f"{'error ms':>9} {'seed':>4} {'found ms':>9} {'sigma ms':>9} {'off ms':>7} {'lag ms':>7} {'pairs':>6} {'drop':>4}  within"
    )
    ok = True
    with tempfile.TemporaryDirectory() as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        for error_ms in args.errors_ms:
            scenario_file = _scenario_file(args.scenario, error_ms, work)
            for seed in args.seeds:
                result = _run(scenario_file, seed, args.duration, work)
                if "error" in result:
                    ok = False
                    print(f"{error_ms:9.1f} {seed:4d}  {result['error']}")
                    continue
                # The IMU's stamps are late by the link's least delay (the simulator knows it): what
                # the tool finds, and the daemon needs, is the frames' offset from those stamps.
                lag_ms = result["imu_stamp_lag_ms"] or 0.0
                off_ms = result["offset_ms"] - error_ms
                within = abs(off_ms) <= _WITHIN_S * 1e3
                covered = abs(off_ms - lag_ms) <= result["sigma_ms"]
                ok &= within
                print(
                    f"{error_ms:9.1f} {seed:4d} {result['offset_ms']:9.2f} {result['sigma_ms']:9.2f} "
                    f"{off_ms:7.2f} {lag_ms:7.2f} {result['pairs']:6d} {result['outliers']:4d}  {'2 ms' if within else 'NO'}"
                    f"{', 1-sigma of error + lag' if covered else ''}"
                )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
