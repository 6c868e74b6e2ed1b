"""The simulated FC's ATTITUDE_QUATERNION heading error and SCALED_PRESSURE (sim/offtheshelf.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.fc.codec import MavCodec
from pbvs_companion.fc.inbound import field_reason
from pbvs_companion.gimbal.mavlink_gimbal import euler_from_quaternion
from pbvs_companion.model.atmosphere import pressure_altitude_m
from pbvs_companion.sim.fc_peer import AutopilotPeer
from pbvs_companion.sim.offtheshelf import install_fc_model
from pbvs_companion.sim.scenario import Scenario, parse_scenario
from pbvs_companion.sim.vehicle import VehicleState

_YAW = 0.7


def _state(t_s: float) -> VehicleState:
    z = np.zeros(3)
    return VehicleState(t_s, np.array([0.0, 0.0, -5.0]), z, z, 0.05, -0.02, _YAW, np.eye(3), z, 0.0, 0.0, 0.0)


def _decoded(msg):
    return MavCodec(255, 0).feed(MavCodec(1, 1).encode(msg))[0]


def _yaws(seed: int, n: int = 400) -> tuple[float, np.ndarray]:
    data = Scenario().model_dump()
    data["seed"] = seed
    scenario = parse_scenario(data)
    peer = AutopilotPeer()
    bias = install_fc_model(peer, scenario, _state, 0)
    yaws = []
    for i in range(n):
        msg = _decoded(peer._attitude_quaternion(peer._truth, i * 20_000_000))
        assert field_reason(msg) is None  # what the daemon's boundary accepts
        _, _, yaw = euler_from_quaternion(msg.q1, msg.q2, msg.q3, msg.q4)
        yaws.append(yaw)
    return bias, np.asarray(yaws)


def test_the_heading_carries_a_per_run_bias_and_white_noise_of_the_scenario():
    bias, yaws = _yaws(1)
    error_deg = np.degrees(yaws - _YAW)
    assert np.mean(error_deg) == pytest.approx(math.degrees(bias), abs=0.05)
    assert np.std(error_deg) == pytest.approx(0.3, rel=0.15)
    biases = [math.degrees(_yaws(seed, 2)[0]) for seed in range(1, 61)]
    assert np.std(biases) == pytest.approx(1.0, rel=0.3)  # 1-sigma 1 deg over runs
    assert len(set(biases)) == len(biases)


def test_scaled_pressure_is_the_vehicle_height_through_the_isa():
    peer = AutopilotPeer()
    install_fc_model(peer, Scenario(), _state, 0)
    heights = []
    for i in range(200):
        msg = _decoded(peer._scaled_pressure(peer._truth, i * 100_000_000))
        assert field_reason(msg) is None
        heights.append(pressure_altitude_m(msg.press_abs * 100.0))
    # Landmark 0 at 10 m MSL, the vehicle 5 m above it; 0.15 m white, the drift a fraction of 0.5 m.
    assert np.mean(heights) == pytest.approx(15.0, abs=0.3)
    assert np.std(heights) == pytest.approx(0.15, rel=0.3)
