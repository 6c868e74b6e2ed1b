"""A wrong camera.latency_ms: recorded through the real daemon, then measured by `time-offset` as a user runs it."""

from __future__ import annotations

import json
import tomllib

import pytest
from faults_support import fast_scenario

from pbvs_companion.cli import main
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import parse_scenario

pytestmark = pytest.mark.virtual_clock

# The target: the error recovered within 2 ms. Measured here (seed 3, 30 s, 15 ms):
# 14.9 ms, 1-sigma 0.5 ms, from 225 detection pairs.
WITHIN_S = 0.002
LATENCY_ERROR_MS = 15.0


def test_time_offset_recovers_a_wrong_latency_from_a_recorded_flight(tmp_path, capsys) -> None:
    data = fast_scenario(world_s=30.0, seed=3).model_dump()
    data["camera"]["latency_error_ms"] = LATENCY_ERROR_MS
    record = tmp_path / "flight.pbvsrec"
    result = run_simulation(SimOptions(scenario=parse_scenario(data), work_dir=tmp_path, record=record))
    assert result.report["fixes"] > 20, result.report
    configured_ms = data["camera"]["latency_mean_ms"] + LATENCY_ERROR_MS

    capsys.readouterr()
    assert main(["time-offset", str(record), "--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert found["configured_latency_ms"] == pytest.approx(configured_ms)
    error_ms = found["offset_ms"] - LATENCY_ERROR_MS
    assert abs(error_ms) <= WITHIN_S * 1e3, found
    assert abs(error_ms) <= 3.0 * found["sigma_ms"], found
    assert found["latency_ms"] == pytest.approx(data["camera"]["latency_mean_ms"], abs=WITHIN_S * 1e3)

    # The printed snippet is a config a user can paste: it parses and names the corrected key.
    assert main(["time-offset", str(record)]) == 0
    snippet = capsys.readouterr().out
    assert tomllib.loads(snippet)["camera"]["latency_ms"] == pytest.approx(found["latency_ms"], abs=0.05)
