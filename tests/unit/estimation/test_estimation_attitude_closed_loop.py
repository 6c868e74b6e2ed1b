"""The AHRS in the simulator's world (tools/ahrs_closed_loop.py): emulator + vehicle truth, offline."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.sim.scenario import load_scenario, with_overrides

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "tools"))
import ahrs_closed_loop as harness

# 30 s of paper-field: the hover with gusts, shake and jitter, then the first leg's acceleration.
_DURATION_S = 30.0


@pytest.fixture(scope="module")
def scenario():
    return with_overrides(load_scenario("paper-field"), seed=2)


@pytest.fixture(scope="module")
def default_run(scenario):
    return harness.run(scenario, AttitudeConfig(), duration_s=_DURATION_S)


def test_default_ahrs_holds_tilt_and_azimuth_in_the_paper_field_world(default_run) -> None:
    r = default_run
    assert r.samples > 3000
    # 10-30 s, just after the acquisition phase: worse than the 90 s run's 0.32 deg worst seed.
    assert r.tilt.rms_deg <= 0.6
    assert r.azimuth.rms_deg <= 0.8
    assert r.roll.rms_deg <= 0.7
    # Honest sigmas: the error in units of the reported sigma is about 1, not 5.
    assert 0.3 < r.tilt.nees_rms < 2.0


def test_the_old_defaults_were_worse_in_this_world(scenario, default_run) -> None:
    """Rejection 2 deg rejects the gusts' 3 deg of apparent tilt almost always: the regression guard."""
    old = AttitudeConfig(gain=0.5, acceleration_rejection_deg=2.0, bias_gain_per_s2=0.05, gyro_trapezoid=False)
    r_old = harness.run(scenario, old, duration_s=_DURATION_S)
    assert default_run.tilt.rms_deg < 0.5 * r_old.tilt.rms_deg


def test_external_acceleration_removes_the_kinematic_tilt_error(scenario, default_run) -> None:
    r = harness.run(scenario, AttitudeConfig(), duration_s=_DURATION_S, external_accel=harness.truth_accel)
    assert r.tilt.rms_deg <= 0.15
    assert r.tilt.rms_deg < 0.6 * default_run.tilt.rms_deg
    assert r.roll.rms_deg <= 0.3


@pytest.fixture(scope="module")
def fc_velocity_runs(scenario):
    """The daemon's own external acceleration: the FC's 10 Hz velocity in cm/s, differentiated."""
    aligned = harness.run(scenario, AttitudeConfig(), duration_s=_DURATION_S, fc_velocity_hz=10.0)
    held = harness.run(
        scenario, AttitudeConfig(external_accel_align=False), duration_s=_DURATION_S, fc_velocity_hz=10.0
    )
    return aligned, held


def test_the_fc_velocity_span_aligned_reference_beats_the_held_acceleration(fc_velocity_runs) -> None:
    # The held acceleration is 0.1-0.25 s old (the middle of its span, then its low-pass): the
    # gusts' and the first leg's acceleration changes leak into the tilt. Over the span itself
    # the comparison is exact.
    # Measured (10-30 s, seed 2, the EKF velocity's own wandering error included): tilt 0.18 vs
    # 0.31 deg RMS, roll 0.20 vs 0.26 deg, azimuth max 0.87 vs 0.89 deg.
    aligned, held = fc_velocity_runs
    assert aligned.tilt.rms_deg <= 0.25
    assert aligned.tilt.rms_deg < 0.7 * held.tilt.rms_deg
    assert aligned.roll.rms_deg < 0.85 * held.roll.rms_deg
    assert aligned.azimuth.max_deg <= 1.05 * held.azimuth.max_deg
