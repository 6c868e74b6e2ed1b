"""The field errors through the real daemon: eight simulated seconds with every source on."""

from __future__ import annotations

import pytest

from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, parse_scenario

pytestmark = [pytest.mark.integration, pytest.mark.virtual_clock]


def test_every_field_error_reaches_its_sensor_and_the_report(tmp_path):
    # gnss-dropout (a 1 m ArUco 10 m away) at 640x360, 15 fps, no blur: cheap to render.
    data = load_scenario("gnss-dropout").model_dump()
    data.update(duration_s=8.0, seed=2)
    data["camera"].update(width_px=640, height_px=360, frame_rate_hz=15.0, motion_blur=False)
    field = load_scenario("field-realistic").model_dump()
    for section in ("camera", "imu", "baro"):
        keys = [k for k in field[section] if k not in data[section] or field[section][k] != data[section][k]]
        data[section].update({k: field[section][k] for k in keys if k not in ("width_px", "height_px")})
    # Not the latency error: a 10 ms timing error alone costs most of the lock (docs/simulator.md,
    # "Field errors"), and it is an old key with its own tests.
    data["camera"].update(width_px=640, height_px=360, frame_rate_hz=15.0, motion_blur=False, latency_error_ms=0.0)
    data["site"].update(survey_horizontal_sigma_m=0.03, survey_vertical_sigma_m=0.03, survey_yaw_sigma_deg=0.3)
    data["gnss"]["while_good_error"] = "gauss_markov"
    scenario = parse_scenario(data)
    assert scenario.camera.rolling_shutter_ms == 20.0
    seen = {}

    async def started(*, daemon, emulator, **_):
        seen["daemon"], seen["emulator"] = daemon, emulator
        return False

    result = run_simulation(SimOptions(scenario=scenario, work_dir=tmp_path, hooks={"started": started}))
    report = result.report
    sources = report["error_sources"]
    assert sources["rolling_shutter_ms"] == 20.0
    assert any(abs(x) > 0.0 for x in sources["boresight_deg"])
    assert sources["gnss_while_good"] == "gauss_markov"
    # The daemon was told the surveyed landmark, not the true one.
    told = seen["daemon"].config.site.landmarks[0]
    assert told.alt_m == pytest.approx(scenario.origin.alt_m - sources["survey_error_ned_m"][0][2], abs=1e-3)
    assert told.alt_m != scenario.origin.alt_m
    # Rolling shutter, boresight and the rest still leave a landmark the daemon locks on to.
    figures = {k: report[k] for k in ("fixes", "lock_fraction", "first_lock_s", "simulator")}
    assert report["fixes"] > 10, figures
    assert report["lock_fraction"] > 0.5, figures
    assert result.status["gimbal_link"] == "up"
