"""Which landmark to look at: the best fix now and ahead, handed over before it is lost, without flapping."""

from __future__ import annotations

import numpy as np
import pytest

from pbvs_companion.config import parse_config
from pbvs_companion.config.site import LandmarkConfig
from pbvs_companion.control.landmark_choice import DEAD_RECKONING_MAX_S, LandmarkChooser, dead_reckoned_position
from pbvs_companion.messages import PositionEstimate, VehicleVelocity
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic

LAT, LON, ALT = 26.054807, 119.198058, 10.0
FX_PX = 2058.9  # 1920 px at 50 deg HFOV
_NS = 1_000_000_000


def _corridor(n: int = 8, spacing_m: float = 30.0, side_m: float = 0.5) -> list[LandmarkConfig]:
    out = []
    for k in range(n):
        lat, lon = offset_ne_to_geodetic(LAT, LON, spacing_m * k, 5.0 if k % 2 else -5.0)
        out.append(LandmarkConfig(marker_id=k, lat_deg=lat, lon_deg=lon, alt_m=ALT, size_m=side_m))
    return out


def test_along_a_corridor_each_marker_is_chosen_in_turn_and_handed_over_while_still_in_view() -> None:
    chooser = LandmarkChooser(_corridor(), FX_PX)
    chosen: list[int] = []
    velocity = np.array([3.0, 0.0])
    for i in range(int(210 / 3.0 * 30)):  # 3 m/s at 30 frames/s, from 0 to 210 m north
        t_ns = round(i / 30 * _NS)
        position = np.array([3.0 * i / 30, 0.0])
        before = chooser.current
        choice = chooser.choose(t_ns, position, 8.0, velocity)
        assert choice is not None
        if choice.changed and before is not None:
            # The one handed over is still visible here: both can be tracked for a moment.
            assert np.isfinite(chooser.sigmas_m(position, 8.0)[before])
            assert choice.index == before + 1
        chosen.append(choice.index)
    assert sorted(set(chosen)) == list(range(8))
    assert chooser.handovers == 7  # one per marker: no flapping
    assert chooser.used == set(range(8))


def test_the_direction_of_travel_picks_the_one_ahead() -> None:
    landmarks = _corridor(2, spacing_m=24.0)
    midway = np.array([12.0, 0.0])
    ahead = LandmarkChooser(landmarks, FX_PX).choose(0, midway, 8.0, np.array([3.0, 0.0]))
    behind = LandmarkChooser(landmarks, FX_PX).choose(0, midway, 8.0, np.array([-3.0, 0.0]))
    assert ahead is not None
    assert behind is not None
    assert (ahead.marker_id, behind.marker_id) == (1, 0)


def test_hysteresis_holds_a_choice_between_two_equal_landmarks() -> None:
    chooser = LandmarkChooser(_corridor(2, spacing_m=20.0), FX_PX)
    rng = np.random.default_rng(3)
    for i in range(600):  # 20 s hovering at the midpoint, with 0.5 m of wander
        position = np.array([10.0, 0.0]) + rng.normal(0.0, 0.5, 2)
        chooser.choose(round(i / 30 * _NS), position, 8.0, rng.normal(0.0, 0.3, 2))
    assert chooser.handovers == 0


def test_a_closer_landmark_wins_and_an_excluded_one_is_never_chosen() -> None:
    chooser = LandmarkChooser(_corridor(3), FX_PX)
    near_first = chooser.choose(0, np.array([10.0, 0.0]), 8.0)
    assert near_first is not None
    assert near_first.marker_id == 0
    other = LandmarkChooser(_corridor(3), FX_PX).choose(0, np.array([10.0, 0.0]), 8.0, excluded=[0])
    assert other is not None
    assert other.marker_id == 1


def test_nothing_within_reach_is_no_choice() -> None:
    chooser = LandmarkChooser(_corridor(2), FX_PX)
    assert chooser.choose(0, np.array([500.0, 0.0]), 8.0) is None
    assert chooser.choose(0, np.array([0.0, 0.0]), 0.2) is None  # below the landmarks' plane


def test_lost_along_a_map_the_last_estimate_is_carried_on_with_the_fc_velocity() -> None:
    estimate = PositionEstimate(0, LAT, LON, ALT + 8.0, (3.0, 0.0, 0.0), (0.01, 0, 0, 0.01), 0.2, 0.05, 0, True)
    velocity = VehicleVelocity(5 * _NS, (3.0, 1.0, 0.0))
    position = dead_reckoned_position(5 * _NS, estimate, velocity)
    assert position is not None
    assert local_ne_m(LAT, LON, position[0], position[1]) == pytest.approx((15.0, 5.0), abs=1e-3)
    assert position[2] == ALT + 8.0
    assert dead_reckoned_position(5 * _NS, estimate, VehicleVelocity(3 * _NS, (3.0, 1.0, 0.0))) is None  # stale
    late = round((DEAD_RECKONING_MAX_S + 1.0) * _NS)
    assert dead_reckoned_position(late, estimate, VehicleVelocity(late, (3.0, 1.0, 0.0))) is None
    assert dead_reckoned_position(5 * _NS, None, velocity) is None


def test_the_config_sets_how_far_from_the_nadir_a_landmark_is_seen() -> None:
    landmarks = _corridor(2, spacing_m=20.0)
    overhead_of_0 = np.zeros(2)  # 22 m from landmark 1, 8 m up: 70 deg from its nadir
    assert np.all(np.isfinite(LandmarkChooser(landmarks, FX_PX).sigmas_m(overhead_of_0, 8.0)))
    config = parse_config(
        {
            "version": 1,
            "site": {"landmarks": [lm.model_dump() for lm in landmarks], "declination": {"date": "2026-01-01"}},
            "servo": {"landmark_choice": {"max_off_nadir_deg": 60.0}},
        }
    )
    narrow = LandmarkChooser(config.site.all_landmarks, FX_PX, config=config.servo.landmark_choice)
    sigmas = narrow.sigmas_m(overhead_of_0, 8.0)
    assert np.isfinite(sigmas[0])
    assert sigmas[1] == np.inf


def test_companions_in_view_are_the_other_visible_landmarks_where_the_seen_one_puts_them() -> None:
    import math

    from pbvs_companion.control.landmark_choice import companions_in_view, seen_azimuth_correction_rad
    from pbvs_companion.model.camera import Intrinsics, project_point
    from pbvs_companion.model.rotation import camera_to_ned, rot_z

    intrinsics = Intrinsics(FX_PX, FX_PX, 959.5, 539.5)
    landmarks = []
    for k, (n, e) in enumerate(((0.0, 0.0), (4.0, 0.0), (40.0, 10.0))):  # a pair, and one far off
        lat, lon = offset_ne_to_geodetic(LAT, LON, n, e)
        landmarks.append(LandmarkConfig(marker_id=k, lat_deg=lat, lon_deg=lon, alt_m=ALT, size_m=0.5))
    chooser = LandmarkChooser(landmarks, FX_PX, initial=0)
    cam_ned = np.array([-8.0, 5.0, -8.0])
    lat, lon = offset_ne_to_geodetic(LAT, LON, float(cam_ned[0]), float(cam_ned[1]))
    position = (lat, lon, ALT + 8.0)
    aim = np.array([2.0, 0.0, 0.0]) - cam_ned
    R_true = camera_to_ned(0.0, math.atan2(math.hypot(aim[0], aim[1]), aim[2]), math.atan2(aim[1], aim[0]))
    R_att = rot_z(math.radians(-35.0)) @ R_true  # the attitude's azimuth 35 deg off (no magnetometer)

    def seen_px(ned):
        return project_point(R_true.T @ (np.asarray(ned) - cam_ned), intrinsics)

    turn = seen_azimuth_correction_rad(position, (LAT, LON, ALT), R_att, seen_px([0.0, 0.0, 0.0]), intrinsics)
    assert turn == pytest.approx(math.radians(35.0), abs=1e-6)
    assert companions_in_view(chooser, position, 8.0, R_att, intrinsics, (1920, 1080)) == []  # off the frame
    found = companions_in_view(chooser, position, 8.0, rot_z(turn) @ R_att, intrinsics, (1920, 1080))
    assert len(found) == 1  # landmark 1; landmark 0 is the one looked at, landmark 2 too far
    assert found[0][:2] == pytest.approx(seen_px([4.0, 0.0, 0.0]), abs=0.5)  # the geodesy: millimetres
    assert 40.0 < found[0][2] < 80.0  # its side, foreshortened, at 13 m
    assert companions_in_view(chooser, position, 8.0, rot_z(turn) @ R_att, intrinsics, (1920, 1080), [1]) == []
