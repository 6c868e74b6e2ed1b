"""The FC peer's precision landing: LANDING_TARGET read as AC_PrecLand reads it, the descent steered onto the pad."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.fc.landing_target import BodyTarget, landing_target
from pbvs_companion.sim.precland import SteeredTruth, pad_ne_m, target_ned_m
from pbvs_companion.sim.scenario import load_scenario
from pbvs_companion.sim.vehicle import VehicleTruth

_NS = 1_000_000_000


def test_both_forms_and_both_frames_give_the_target() -> None:
    R_nb = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # yaw 90 deg: nose east
    msg = landing_target(BodyTarget(0, 1.0, 0.5, 8.0), 0)
    assert msg is not None
    assert target_ned_m(msg, R_nb) == pytest.approx([-0.5, 1.0, 8.0])
    msg.position_valid = 0  # the angles alone, with the range
    assert target_ned_m(msg, R_nb) == pytest.approx([-0.5, 1.0, 8.0])
    msg.frame = mavlink2.MAV_FRAME_LOCAL_FRD  # AC_PrecLand: target_vec_unit_ned.rotate_xy(-yaw_rad)
    assert target_ned_m(msg, R_nb) == pytest.approx([0.5, -1.0, 8.0])
    msg.frame = mavlink2.MAV_FRAME_LOCAL_NED  # ArduPilot: "Plnd: Frame not supported"
    assert target_ned_m(msg, R_nb) is None


class _Clock:
    def __init__(self) -> None:
        self.t_ns = 0

    def __call__(self) -> int:
        return self.t_ns


def _truth_seen(steered: SteeredTruth, pad_ne: tuple[float, float], t_s: float) -> BodyTarget:
    s = steered.state(t_s, geodetic=False)
    to_pad = np.array([pad_ne[0], pad_ne[1], 0.0]) - np.asarray(s.position_ned_m)
    f, r, d = (float(v) for v in np.asarray(s.R_nb).T @ to_pad)
    return BodyTarget(0, f, r, d)


def test_the_descent_is_steered_onto_the_pad_and_only_by_what_arrives() -> None:
    scenario = load_scenario("land-on-landmark")
    assert scenario.landing is not None
    base = VehicleTruth(scenario)
    pad = pad_ne_m(scenario)
    runs = {}
    for send in (False, True):
        clock = _Clock()
        steered = SteeredTruth(base, scenario.landing, clock, 0)
        for k in range(int(scenario.duration_s * 100)):
            t_s = k / 100
            clock.t_ns = round(t_s * _NS)
            steered.advance(t_s)
            height = -steered.state(t_s, geodetic=False).position_ned_m[2]
            if send and k % 10 == 0 and height > 2.0:  # 10 Hz, until the pad no longer fits the frame
                # Seen PLND_LAG before its arrival, as the daemon's latency makes it.
                msg = landing_target(_truth_seen(steered, pad, max(t_s - scenario.landing.lag_s, 0.0)), 0)
                assert msg is not None
                steered.on_message(msg)
        runs[send] = steered.report(pad)
    start_off_m = math.hypot(scenario.route.start_north_m - pad[0], scenario.route.start_east_m - pad[1])
    assert runs[False]["landing_error_m"] == pytest.approx(start_off_m, abs=0.3)  # nothing steers it
    assert runs[False]["target_acquired_s"] is None
    assert runs[True]["touchdown_s"] is not None
    assert runs[True]["landing_error_m"] < 0.15
    assert runs[True]["target_acquired_s"] == pytest.approx(scenario.landing.land_at_s, abs=0.11)


def test_a_target_in_a_frame_arducopter_refuses_is_counted_not_used() -> None:
    scenario = load_scenario("land-on-landmark")
    assert scenario.landing is not None
    steered = SteeredTruth(VehicleTruth(scenario), scenario.landing, lambda: 20 * _NS, 0)
    msg = landing_target(BodyTarget(0, 1.0, 0.0, 8.0), 0)
    assert msg is not None
    msg.frame = mavlink2.MAV_FRAME_GLOBAL
    assert steered.on_message(msg) is False
    assert (steered.targets, steered.refused, steered.acquired_s) == (0, 1, None)


def test_a_wild_target_is_refused_by_the_filter_as_arducopters_is() -> None:
    """PLND_EST_TYPE 1: an innovation past NIS 3 is refused (up to 3 in a row), the place held."""
    scenario = load_scenario("land-on-landmark")
    assert scenario.landing is not None
    clock = _Clock()
    steered = SteeredTruth(VehicleTruth(scenario), scenario.landing, clock, 0)
    pad = pad_ne_m(scenario)
    for k in range(30):  # 3 s of honest targets at 10 Hz during the hover
        t_s = 5.0 + k / 10
        clock.t_ns = round(t_s * _NS)
        steered.advance(t_s)
        msg = landing_target(_truth_seen(steered, pad, t_s - scenario.landing.lag_s), 0)
        assert msg is not None
        steered.on_message(msg)
    before = steered.target_ne()
    assert before is not None
    assert np.hypot(*(before - pad)) < 0.05
    wild = landing_target(BodyTarget(0, 5.0, 0.0, 10.0), 0)  # 5 m off where the pad is
    assert wild is not None
    steered.on_message(wild)
    after = steered.target_ne()
    assert after is not None
    assert np.hypot(*(after - before)) < 0.01
