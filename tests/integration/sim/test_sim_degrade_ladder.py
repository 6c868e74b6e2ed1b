"""The degrade ladder in the simulator through the daemon's own keys (sim --set): every n-th
exposure rendered, frames averaged down to the daemon's camera size (docs/performance.md)."""

from __future__ import annotations

import pytest

from pbvs_companion.cli import main
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, parse_scenario

pytestmark = [pytest.mark.integration, pytest.mark.virtual_clock]


def test_the_rung_keys_reach_the_camera_and_the_daemon_still_locks(tmp_path):
    # gnss-dropout (a 1 m ArUco 10 m away) at 640x360, 30 fps, no blur: cheap to render.
    data = load_scenario("gnss-dropout").model_dump()
    data.update(duration_s=6.0, seed=2)
    data["camera"].update(width_px=640, height_px=360, frame_rate_hz=30.0, motion_blur=False)
    scenario = parse_scenario(data)
    cam = scenario.camera
    rung = {
        "camera": {
            "process_every_n": 2,
            "width_px": 320,
            "height_px": 180,
            "fx_px": cam.fx_px / 2,
            "fy_px": cam.fy_px / 2,
            "cx_px": (cam.cx_px - 0.5) / 2,
            "cy_px": (cam.cy_px - 0.5) / 2,
        }
    }
    seen = {}

    async def started(*, daemon, camera, **_):
        seen["daemon"], seen["camera"] = daemon, camera
        return False

    result = run_simulation(
        SimOptions(scenario=scenario, work_dir=tmp_path, overrides=rung, hooks={"started": started})
    )
    camera = seen["camera"]
    assert seen["daemon"].config.camera.process_every_n == 2
    # Half the exposures never rendered; the frames handed over at the daemon's size.
    assert camera.skipped >= 0.4 * scenario.duration_s * cam.frame_rate_hz
    assert camera.health().width_px == 320
    # The truth in the daemon's pixels: the servo holds the landmark near the centre, (159.5, 89.5).
    centres = [t.center_px for t in camera.truth_log if t.visible and t.center_px is not None]
    assert len(centres) > 10
    u, v = (sorted(c[k] for c in centres)[len(centres) // 2] for k in (0, 1))
    assert abs(u - 159.5) < 40.0, (u, v)
    assert abs(v - 89.5) < 30.0, (u, v)
    report = result.report
    figures = {k: report[k] for k in ("fixes", "lock_fraction", "simulator")}
    assert report["fixes"] > 10, figures


def test_a_bad_daemon_key_exits_2_with_one_line(capsys):
    assert main(["sim", "--scenario", "paper-field", "--duration", "2", "--set", "camera.process_every_n=0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "camera.process_every_n: Input should be greater than or equal to 1"
