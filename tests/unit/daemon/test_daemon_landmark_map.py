"""The daemon with a map: it looks at the landmark the chooser names, hands over, and fuses every landmark seen."""

from __future__ import annotations

import pytest

from pbvs_companion import events
from pbvs_companion.config import parse_config
from pbvs_companion.control.modes import Mode
from pbvs_companion.daemon.app import Daemon
from pbvs_companion.messages import Detection, HeightEstimate, PositionEstimate, VehicleVelocity
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic

LAT, LON, ALT = 26.054807, 119.198058, 10.0
T_NS = 50_000_000_000


def _daemon(tmp_path) -> tuple[Daemon, list]:
    landmarks = []
    for k in range(3):
        lat, lon = offset_ne_to_geodetic(LAT, LON, 30.0 * k, 0.0 if k % 2 == 0 else 10.0)
        landmarks.append({"marker_id": k, "lat_deg": lat, "lon_deg": lon, "alt_m": ALT, "size_m": 0.5})
    config = parse_config(
        {
            "version": 1,
            "site": {"landmarks": landmarks, "declination": {"source": "fixed"}},
            "daemon": {"status_file": str(tmp_path / "status.json")},
        }
    )
    seen: list = []
    daemon = Daemon(config, observers=(seen.append,))
    daemon.height.estimate = lambda t_ns: HeightEstimate(t_ns, 8.0, 0.2)  # type: ignore[method-assign]
    return daemon, seen


def _flying_at(daemon: Daemon, north_m: float) -> None:
    lat, lon = offset_ne_to_geodetic(LAT, LON, north_m, 5.0)
    daemon._last_estimate = PositionEstimate(
        T_NS, lat, lon, ALT + 8.0, (3.0, 0.0, 0.0), (0.01, 0, 0, 0.01), 0.2, 0.05, 0, True
    )


def test_along_the_map_the_gimbal_and_the_tracker_turn_to_the_next_landmark(tmp_path) -> None:
    daemon, seen = _daemon(tmp_path)
    _flying_at(daemon, 2.0)
    daemon._choose_landmark(T_NS)
    assert daemon._target_id == 0
    assert daemon.tracker.target_id is None  # nothing changed yet
    _flying_at(daemon, 20.0)
    daemon._choose_landmark(T_NS)
    assert daemon._target_id == 1
    assert daemon.tracker.target_id == 1
    first = daemon.config.site.all_landmarks[1]
    assert daemon._target == (first.lat_deg, first.lon_deg, first.alt_m)  # where pointing turns the gimbal
    chosen = [e for e in seen if isinstance(e, events.LandmarkChosen)]
    assert [(e.previous, e.landmark_id) for e in chosen] == [(0, 1)]
    status = daemon.status()["landmarks"]
    assert status["target"] == 1
    assert status["handovers"] == 1
    assert status["refused"] == 0


def test_a_landmark_seen_that_is_not_the_one_chosen_is_fused_but_not_servoed_on(tmp_path, monkeypatch) -> None:
    daemon, _ = _daemon(tmp_path)
    _flying_at(daemon, 20.0)
    daemon._choose_landmark(T_NS)
    fused: list[int | None] = []
    # Every landmark seen in the frame goes to the chain together (its fixes, or their resection).
    monkeypatch.setattr(daemon.pipeline, "on_frame", lambda seen: fused.extend(lm.marker_id for _, lm in seen) or [])
    old = Detection(T_NS, (100.0, 900.0), (), 0, 1.0, "aruco")
    daemon._fixes_from_frame(type("F", (), {"t_exposure_ns": T_NS, "seq": 1})(), T_NS, (old,))
    assert fused == [0]
    assert daemon.counters.detections == 0  # the servo waits for landmark 1
    assert daemon.modes.mode is Mode.SEARCH
    new = Detection(T_NS + 1, (960.0, 540.0), (), 1, 1.0, "aruco")
    daemon._fixes_from_frame(type("F", (), {"t_exposure_ns": T_NS + 1, "seq": 2})(), T_NS + 1, (old, new))
    assert fused == [0, 0, 1]
    assert daemon.counters.detections == 1
    assert daemon.modes.mode is Mode.ACQUIRE


def test_a_landmark_refused_for_good_is_never_chosen(tmp_path) -> None:
    daemon, _ = _daemon(tmp_path)
    daemon.pipeline.gate.convicted.add(1)
    _flying_at(daemon, 20.0)
    daemon._choose_landmark(T_NS)
    assert daemon._target_id != 1


def test_lost_along_the_map_the_gimbal_still_points_where_the_fc_velocity_carried_us(tmp_path) -> None:
    daemon, _ = _daemon(tmp_path)
    _flying_at(daemon, 2.0)  # an estimate at T_NS, 10 s before now
    now = T_NS + 10_000_000_000
    daemon._fc_velocity = VehicleVelocity(now, (3.0, 0.0, 0.0))
    position = daemon._pointing_position(now)
    assert position is not None
    assert local_ne_m(LAT, LON, position[0], position[1]) == pytest.approx((32.0, 5.0), abs=0.01)
