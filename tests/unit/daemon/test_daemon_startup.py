"""``check-config`` and ``run`` share one start-up: every config ``run`` refuses at start, the check refuses.

The refusals are the ones a config can pass every key's check and still meet at start: a file it
names (calibration, signing key) missing, unreadable, garbage or for another camera, an ArUco
dictionary OpenCV does not have or an id beyond it, and a date the magnetic model does not cover.
``run`` is the console command (a real process); the check runs in-process.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pbvs_companion.cli import main
from pbvs_companion.config import parse_config
from pbvs_companion.daemon.app import Daemon
from pbvs_companion.daemon.startup import load_startup, prepare
from pbvs_companion.errors import ConfigError

GOOD = """version = 1
[[site.landmarks]]
marker_id = 7
lat_deg = 26.05
lon_deg = 119.19
alt_m = 10.0
[site.declination]
date = 2026-06-01
[gimbal.stm32]
serial_url = "{d}/no-such-tty"
[fc]
endpoint = "udpin:127.0.0.1:45999"
[daemon]
status_file = "{d}/status.json"
"""


def _calibration(d: Path, name: str, **fields) -> str:
    doc = {"width": 1920, "height": 1080, "fx": 2000.0, "fy": 2000.0, "cx": 960.0, "cy": 540.0} | fields
    (d / name).write_text(json.dumps(doc))
    return str(d / name)


def _refusals(d: Path) -> dict[str, tuple[str, str]]:
    """name: (the config text, the key its one line must name)."""
    (d / "garbage.json").write_text("{{{ not json")
    (d / "open.key").write_bytes(b"k" * 32)
    os.chmod(d / "open.key", 0o644)
    (d / "open.token").write_text("t" * 24)
    os.chmod(d / "open.token", 0o644)
    (d / "short.token").write_text("t" * 8)
    os.chmod(d / "short.token", 0o600)
    ui = "[ui]\nlisten = '0.0.0.0:8080'\ntoken_file = '{}'\n"
    cam = "[camera]\ncalibration_file = '{}'\n"
    key = "[fc]\nsigning_key_file = '{}'\n"
    return {
        "calibration missing": (cam.format(d / "none.json"), "camera.calibration_file"),
        "calibration garbage": (cam.format(d / "garbage.json"), "camera.calibration_file"),
        "calibration a directory": (cam.format(d), "camera.calibration_file"),
        "calibration of another size": (
            cam.format(_calibration(d, "vga.json", width=640, height=480)),
            "camera.calibration_file",
        ),
        "calibration of 3 px focal length": (
            cam.format(_calibration(d, "tiny.json", fx=3.0)),
            "camera.calibration_file",
        ),
        "calibration with infinite fx": (
            cam.format(_calibration(d, "inf.json", fx=float("inf"))),  # Python's JSON writes Infinity
            "camera.calibration_file",
        ),
        "calibration with 8 coefficients": (
            cam.format(_calibration(d, "rational.json", dist=[0, 0, 0, 0, 0, 0.1, 0, 0])),
            "camera.calibration_file",
        ),
        "signing key missing": (key.format(d / "none.key"), "fc.signing_key_file"),
        "signing key /dev/zero": (key.format("/dev/zero"), "fc.signing_key_file"),
        "signing key readable by others": (key.format(d / "open.key"), "fc.signing_key_file"),
        "page token missing": (ui.format(d / "none.token"), "ui.token_file"),
        "page token readable by others": (ui.format(d / "open.token"), "ui.token_file"),
        "page token too short": (ui.format(d / "short.token"), "ui.token_file"),
        "unknown ArUco dictionary": ("[vision]\naruco_dictionary = 'NOPE'\n", "vision.aruco_dictionary"),
        "marker id beyond the dictionary": ("@marker_id = 60", "site.landmarks.0.marker_id"),
        "date outside the WMM": ("@2019-01-01", "site.declination.date"),
        # A gimbal without an IMU of its own cannot feed the AHRS: one line, before anything starts.
        "gimbal siyi with the AHRS": (
            "[gimbal]\nbackend = 'siyi'\n[estimation.attitude]\nmode = 'ahrs'\n",
            "estimation.attitude.mode",
        ),
        "gimbal mavlink with the AHRS": (
            "[gimbal]\nbackend = 'mavlink'\n[estimation.attitude]\nmode = 'ahrs'\n",
            "estimation.attitude.mode",
        ),
    }


def _config_text(d: Path, extra: str) -> str:
    text = GOOD.format(d=d)
    if extra == "@marker_id = 60":
        return text.replace("marker_id = 7", "marker_id = 60")
    if extra == "@2019-01-01":
        return text.replace("2026-06-01", "2019-01-01")
    if extra.startswith("[fc]"):
        return text.replace("[fc]\n", extra)
    if extra.startswith("[gimbal]"):
        return text.replace("[gimbal.stm32]\n", extra + "[gimbal.stm32]\n")
    return text + extra


@pytest.fixture(scope="module")
def refusals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    d = tmp_path_factory.mktemp("startup")
    out = {}
    for name, (extra, key) in _refusals(d).items():
        path = d / f"{name.replace(' ', '_').replace('/', '')}.toml"
        path.write_text(_config_text(d, extra))
        out[name] = (path, key)
    (d / "good.toml").write_text(GOOD.format(d=d))
    out["good"] = (d / "good.toml", "")
    return out


@pytest.fixture(scope="module")
def run_refusals(refusals) -> dict[str, tuple[int, str]]:
    """What ``pbvs-companion run --config FILE`` does with each: exit status and stderr, in parallel."""
    procs = {
        name: subprocess.Popen(
            [sys.executable, "-m", "pbvs_companion", "run", "--config", str(path)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, (path, _) in refusals.items()
        if name != "good"
    }
    out = {}
    for name, proc in procs.items():
        try:
            # Eighteen interpreters importing OpenCV at once take a minute on a busy 2-core host;
            # only a run that has started (no refusal) waits this out.
            _, err = proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:  # it started: not a refusal
            proc.kill()
            _, err = proc.communicate()
            out[name] = (-1, err)
            continue
        out[name] = (proc.returncode, err)
    return out


NAMES = [
    "calibration missing",
    "calibration garbage",
    "calibration a directory",
    "calibration of another size",
    "calibration of 3 px focal length",
    "calibration with infinite fx",
    "calibration with 8 coefficients",
    "signing key missing",
    "signing key /dev/zero",
    "signing key readable by others",
    "page token missing",
    "page token readable by others",
    "page token too short",
    "unknown ArUco dictionary",
    "marker id beyond the dictionary",
    "date outside the WMM",
    "gimbal siyi with the AHRS",
    "gimbal mavlink with the AHRS",
]


@pytest.mark.parametrize("name", NAMES)
def test_what_run_refuses_at_start_check_config_refuses_with_the_same_line(refusals, run_refusals, capsys, name):
    path, key = refusals[name]
    run_code, run_err = run_refusals[name]
    assert run_code == 2, (name, run_err[-2000:])
    assert "Traceback" not in run_err
    assert main(["check-config", str(path)]) == 2
    check_err = capsys.readouterr().err
    assert check_err.splitlines() == run_err.splitlines()
    assert len(check_err.splitlines()) == 1
    assert check_err.startswith(f"{key}: "), check_err


def test_the_good_config_passes_the_check_and_builds_the_daemon(refusals, capsys):
    path, _ = refusals["good"]
    assert main(["check-config", str(path)]) == 0
    assert capsys.readouterr().out.strip() == "ok"
    startup = load_startup(path)
    daemon = Daemon(startup.config, startup=startup)
    assert daemon.tracker is startup.tracker
    assert daemon.intrinsics == startup.intrinsics


def test_the_daemon_builds_what_it_needs_through_the_same_start_up(refusals):
    # Without a prepared start-up (the simulator, tests), the daemon prepares its own: same refusal.
    path, key = refusals["calibration missing"]
    import tomllib

    config = parse_config(tomllib.loads(Path(path).read_text()))
    with pytest.raises(ConfigError) as from_daemon:
        Daemon(config)
    with pytest.raises(ConfigError) as from_prepare:
        prepare(config)
    assert from_daemon.value.problems == from_prepare.value.problems
    assert from_daemon.value.problems[0][0] == key


def test_today_outside_the_wmm_is_a_start_up_refusal(refusals, monkeypatch):
    from pbvs_companion import clock

    path, _ = refusals["good"]
    import tomllib

    data = tomllib.loads(Path(path).read_text())
    del data["site"]["declination"]
    config = parse_config(data)
    clock.install(lambda: 0)
    monkeypatch.setattr(clock, "_wall_source", lambda: 1_950_000_000 * 1_000_000_000)  # 2031-10
    try:
        with pytest.raises(ConfigError) as info:
            prepare(config)
    finally:
        clock.uninstall()
    ((key, reason),) = info.value.problems
    assert key == "site.declination.date"
    assert reason.startswith("today: 2031-")
