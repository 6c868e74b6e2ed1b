"""Motion-compensated template matching: rendered frames with known truth, rotation and blur."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from vision_helpers import CAMERA

from pbvs_companion.model.rotation import camera_to_ned
from pbvs_companion.sim.render import ChessboardLandmark, Scene, render_frame
from pbvs_companion.vision.chessboard import ChessboardDetector
from pbvs_companion.vision.template import (
    TEMPLATE_SUFFIX,
    FrameMotion,
    TemplateMatcher,
    apply_homography,
    rolling_shutter_shear,
    rotation_homography,
)
from pbvs_companion.vision.tracker import Tracker, TrackState

SCENE = Scene(landmarks=(ChessboardLandmark(9, 7, 0.1, yaw_rad=0.3),), ground_seed=3)
K = np.array([[CAMERA.fx_px, 0, CAMERA.cx_px], [0, CAMERA.fy_px, CAMERA.cy_px], [0, 0, 1.0]])
# 8 m south-west of the board and 5 m above it: the paper-field start (58 deg from nadir).
POS = np.array([-5.657, -5.657, -5.0])
AZ0, TILT0 = math.atan2(5.657, 5.657), math.atan2(8.0, 5.0)


def _render(d_az: float, d_tilt: float, blur_px: tuple[float, float] = (0.0, 0.0), seed: int = 0, scene=SCENE):
    R = camera_to_ned(0.0, TILT0 + d_tilt, AZ0 + d_az)
    frame = render_frame(scene, CAMERA, R, POS, np.random.default_rng(seed), blur_motion_px=blur_px, noise_sigma=3)
    return R, frame


def _matcher_with_template() -> tuple[TemplateMatcher, np.ndarray]:
    R0, f0 = _render(0.0, 0.0)
    dets = ChessboardDetector((8, 6)).detect(f0.gray, None, 0)
    assert dets, "the sharp reference frame must be detected"
    matcher = TemplateMatcher()
    matcher.remember(f0.gray, dets[0])
    return matcher, R0


@settings(max_examples=12, deadline=None)
@given(
    d_az=st.floats(-0.06, 0.06),
    d_tilt=st.floats(-0.04, 0.04),
    blur_u=st.floats(-30.0, 30.0),
    blur_v=st.floats(-20.0, 20.0),
)
def test_finds_the_centre_through_rotation_and_blur(d_az, d_tilt, blur_u, blur_v):
    matcher, R0 = _matcher_with_template()
    R, frame = _render(d_az, d_tilt, (blur_u, blur_v), seed=1)
    found = matcher.match(frame.gray, 33_000_000, FrameMotion(rotation_homography(K, R0, R), (blur_u, blur_v)))
    assert found is not None, f"score {matcher.last_score:.2f}"
    err = math.dist(found.center_px, frame.center_px)
    # Sub-pixel on the frames tried while building this (p50 0.4 px, worst 1.7 px with 30 px smear).
    assert err < 2.5
    assert found.detector == "chessboard" + TEMPLATE_SUFFIX
    assert 0.0 < found.quality <= 1.0


def test_no_landmark_no_match():
    matcher, R0 = _matcher_with_template()
    empty = Scene(landmarks=(), ground_seed=3)
    R, frame = _render(0.01, 0.0, (12.0, 3.0), seed=2, scene=empty)
    assert matcher.match(frame.gray, 33_000_000, FrameMotion(rotation_homography(K, R0, R), (12.0, 3.0))) is None


def test_unknown_rotation_or_stale_template_gives_nothing():
    matcher, R0 = _matcher_with_template()
    R, frame = _render(0.0, 0.0, seed=4)
    assert matcher.match(frame.gray, 33_000_000, FrameMotion(None, (0.0, 0.0))) is None
    too_late = matcher.max_age_ns + 1
    assert matcher.match(frame.gray, too_late, FrameMotion(rotation_homography(K, R0, R), (0.0, 0.0))) is None


def test_prediction_beyond_the_search_window_is_not_taken():
    # The homography says the camera did not turn, but it turned by 3 deg (about 110 px): the
    # landmark is outside the search window and no peak inside may be taken for it.
    matcher, _R0 = _matcher_with_template()
    _R, frame = _render(0.055, 0.0, seed=5)
    found = matcher.match(frame.gray, 33_000_000, FrameMotion(np.eye(3), (0.0, 0.0)))
    assert found is None or math.dist(found.center_px, frame.center_px) < 2.5


def test_tracker_skips_detection_in_smeared_frames_and_matches_instead():
    class CountingDetector(ChessboardDetector):
        calls = 0

        def detect(self, gray, roi, t_ns):
            CountingDetector.calls += 1
            return super().detect(gray, roi, t_ns)

    detector = CountingDetector((8, 6))
    tracker = Tracker(detector, 1920, 1080, budget_ms=50.0, matcher=TemplateMatcher(), detect_max_blur_px=10.0)
    R0, f0 = _render(0.0, 0.0)
    first = tracker.update(f0.gray, 0, None, FrameMotion(None, (1.0, 0.0)))
    assert first.primary is not None
    assert tracker.template_t_ns == 0
    calls = CountingDetector.calls
    R1, f1 = _render(0.02, -0.01, (25.0, 8.0), seed=6)
    second = tracker.update(f1.gray, 33_000_000, None, FrameMotion(rotation_homography(K, R0, R1), (25.0, 8.0)))
    assert CountingDetector.calls == calls, "a 26 px smear is past detect_max_blur_px: no detector call"
    assert second.state is TrackState.TRACKING
    assert second.primary is not None
    assert second.primary.detector.endswith(TEMPLATE_SUFFIX)
    assert math.dist(second.primary.center_px, f1.center_px) < 2.5


def test_tracker_without_motion_behaves_as_before():
    tracker = Tracker(ChessboardDetector((8, 6)), 1920, 1080, budget_ms=50.0, matcher=TemplateMatcher())
    _, f0 = _render(0.0, 0.0)
    assert tracker.update(f0.gray, 0).primary is not None
    assert tracker.template_t_ns is None, "no rotation known: no template is kept"
    _, f1 = _render(0.0, 0.0, (25.0, 8.0), seed=7)
    result = tracker.update(f1.gray, 33_000_000)
    assert result.primary is None or not result.primary.detector.endswith(TEMPLATE_SUFFIX)


@pytest.mark.parametrize("blur", [(0.0, 0.0), (20.0, 0.0)])
def test_rotation_homography_moves_pixels_like_the_camera(blur):
    R0, f0 = _render(0.0, 0.0)
    R1, f1 = _render(0.03, 0.02, blur)
    H = rotation_homography(K, R0, R1)
    p = H @ np.array([*f0.center_px, 1.0])
    # The camera did not move, only turn: the homography is exact for the board's centre.
    assert math.dist((p[0] / p[2], p[1] / p[2]), f1.center_px) < 1e-6


def test_plane_homography_predicts_the_view_from_a_new_position():
    # The camera flies 1.5 m north-east and 0.4 m down while turning: the plane-induced homography
    # maps the board's corners where the renderer puts them; rotation alone does not.
    R0, f0 = _render(0.0, 0.0)
    d = np.array([1.06, 1.06, 0.4])
    pos1 = POS + d
    az1, tilt1 = math.atan2(-pos1[1], -pos1[0]), math.atan2(math.hypot(pos1[0], pos1[1]), -pos1[2])
    R1 = camera_to_ned(0.0, tilt1 + 0.01, az1 - 0.02)
    f1 = render_frame(SCENE, CAMERA, R1, pos1, np.random.default_rng(0))
    H = rotation_homography(K, R0, R1, (d, -POS[2]))
    q = np.hstack([np.asarray(f0.corners_px), np.ones((4, 1))]) @ H.T
    predicted = q[:, :2] / q[:, 2:3]
    assert np.max(np.linalg.norm(predicted - np.asarray(f1.corners_px), axis=1)) < 1e-6
    q = np.hstack([np.asarray(f0.corners_px), np.ones((4, 1))]) @ rotation_homography(K, R0, R1).T
    assert np.max(np.linalg.norm(q[:, :2] / q[:, 2:3] - np.asarray(f1.corners_px), axis=1)) > 20.0


def test_carry_forward_keeps_the_sharp_pixels_for_a_later_sharp_frame():
    matcher, R0 = _matcher_with_template()
    R1, f1 = _render(0.02, -0.01, (30.0, 10.0), seed=8)
    hit = matcher.match(f1.gray, 33_000_000, FrameMotion(rotation_homography(K, R0, R1), (30.0, 10.0)))
    assert hit is not None
    assert matcher.carry_forward(hit)
    assert matcher.template_t_ns == 33_000_000
    R2, f2 = _render(0.035, -0.02, (0.0, 0.0), seed=9)
    again = matcher.match(f2.gray, 66_000_000, FrameMotion(rotation_homography(K, R1, R2), (0.0, 0.0)))
    assert again is not None
    assert math.dist(again.center_px, f2.center_px) < 2.5
    carried_score = matcher.last_score
    # The same chain with the smeared frame's own pixels as the template matches the sharp frame worse.
    smeared = TemplateMatcher()
    smeared.remember(f1.gray, hit)
    smeared.match(f2.gray, 66_000_000, FrameMotion(rotation_homography(K, R1, R2), (0.0, 0.0)))
    assert carried_score > smeared.last_score + 0.05, (carried_score, smeared.last_score)


def test_carry_forward_needs_the_match_it_follows():
    matcher, _ = _matcher_with_template()
    _, f0 = _render(0.0, 0.0)
    stranger = ChessboardDetector((8, 6)).detect(f0.gray, None, 5)[0]
    assert not matcher.carry_forward(stranger)


def test_a_landmark_partly_out_of_the_frame_is_still_matched():
    # The jitter turns the camera so far that the board's edge leaves the image: the part in
    # view (most of the template) is still matched, and its centre is measured.
    matcher, R0 = _matcher_with_template()
    R1, f1 = _render(0.0, -0.24, seed=10)
    assert not f1.visible, "the board must be partly out of the frame for this test"
    found = matcher.match(f1.gray, 33_000_000, FrameMotion(rotation_homography(K, R0, R1), (0.0, 0.0)))
    assert found is not None, matcher.last_score
    assert math.dist(found.center_px, f1.center_px) < 2.5


def test_tracker_measures_the_matched_board_where_the_detector_is_not_run():
    # The detector is not run on a smeared frame (here: on any smear); the match puts the board
    # within a pixel, and its corners are then measured in the frame: a detection, not a match,
    # with the refined board's size uncertainty for its range.
    def tracker(refine_max_blur_px: float) -> Tracker:
        return Tracker(
            ChessboardDetector((8, 6)),
            1920,
            1080,
            budget_ms=50.0,
            matcher=TemplateMatcher(),
            detect_max_blur_px=0.0,
            refine_max_blur_px=refine_max_blur_px,
            refined_size_sigma_rel=0.004,
        )

    R0, f0 = _render(0.0, 0.0)
    R1, f1 = _render(0.015, -0.01, (4.0, 2.0), seed=8)
    motion = FrameMotion(rotation_homography(K, R0, R1), (4.0, 2.0))
    refining, matching = tracker(10.0), tracker(0.0)
    for t in (refining, matching):
        assert t.update(f0.gray, 0, None, FrameMotion(None, (0.0, 0.0))).primary is not None
    refined = refining.update(f1.gray, 33_000_000, None, motion).primary
    matched = matching.update(f1.gray, 33_000_000, None, motion).primary
    assert matched is not None
    assert matched.matched
    assert matched.size_sigma_rel is None
    assert refined is not None
    assert not refined.matched
    assert refined.size_sigma_rel == 0.004
    assert refining.refined == 1
    assert matching.refined == 0
    assert math.dist(refined.center_px, f1.center_px) < 0.3
    assert math.dist(refined.center_px, f1.center_px) < math.dist(matched.center_px, f1.center_px)


@pytest.mark.parametrize("d_tilt", [-0.23, -0.24])
def test_a_landmark_at_the_frame_edge_is_found_past_a_prediction_short_of_it(d_tilt):
    # The jitter carries the board over the frame's edge and the prediction falls 10 px short:
    # the search must still reach past the prediction towards the edge. (A template reaching to
    # the edge left the window no room there, and the true peak sat on the window's edge.)
    matcher, R0 = _matcher_with_template()
    R1, f1 = _render(0.0, d_tilt, seed=11)
    assert not f1.visible, "the board must be partly out of the frame for this test"
    short_px = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 10.0], [0.0, 0.0, 1.0]])  # 10 px down, away from the top edge
    found = matcher.match(f1.gray, 33_000_000, FrameMotion(short_px @ rotation_homography(K, R0, R1), (0.0, 0.0)))
    assert found is not None, matcher.last_score
    assert math.dist(found.center_px, f1.center_px) < 2.5


@settings(max_examples=40, deadline=None)
@given(
    v_px_s=st.tuples(st.floats(-8000.0, 8000.0), st.floats(-8000.0, 8000.0)),
    reference_row_px=st.floats(0.0, 1080.0),
    q_px=st.tuples(st.floats(0.0, 1920.0), st.floats(0.0, 1080.0)),
)
def test_rolling_shutter_shear_puts_a_moving_point_in_the_row_that_sees_it(v_px_s, reference_row_px, q_px):
    row_time_s = 0.020 / 1080
    p = apply_homography(rolling_shutter_shear(v_px_s, reference_row_px, row_time_s), np.array([q_px]))[0]
    # Where the point is at the instant its row is exposed: that row must be the one it is drawn in.
    dt_s = (p[1] - reference_row_px) * row_time_s
    assert p[0] == pytest.approx(q_px[0] + v_px_s[0] * dt_s, abs=1e-6)
    assert p[1] == pytest.approx(q_px[1] + v_px_s[1] * dt_s, abs=1e-6)


def test_a_template_matches_a_rolling_shutter_frame_once_both_are_sheared_alike():
    # The jitter's pan rate at its worst, the board low in the frame: the shutter shears it by ~20 px.
    readout_s, rate_rad_s, d_tilt = 0.020, 4.0, 0.15
    h = CAMERA.height_px

    def pose(t_s: float) -> np.ndarray:
        return camera_to_ned(0.0, TILT0 + d_tilt, AZ0 + rate_rad_s * t_s)

    bands = tuple((first, pose((first + 15.0 - h / 2) / h * readout_s), POS) for first in range(0, h, 30))
    frame = render_frame(SCENE, CAMERA, pose(0.0), POS, np.random.default_rng(5), noise_sigma=3, row_bands=bands)
    matcher, R0 = _matcher_with_template()
    # As the daemon reads it: the attitude at the instant the board's row was exposed.
    row_px = frame.center_px[1]
    t_row_s = (row_px / h - 0.5) * readout_s
    H = rotation_homography(K, R0, pose(t_row_s))
    plain = matcher.match(frame.gray, 33_000_000, FrameMotion(H, (0.0, 0.0)))
    plain_score = matcher.last_score
    at = apply_homography(rotation_homography(K, pose(t_row_s), pose(t_row_s + 0.001)), np.array([frame.center_px]))
    v_px_s = tuple((at[0] - np.asarray(frame.center_px)) * 1e3)
    S = rolling_shutter_shear(v_px_s, row_px, readout_s / h)
    sheared = matcher.match(frame.gray, 33_000_000, FrameMotion(S @ H, (0.0, 0.0)))
    assert sheared is not None, f"score {matcher.last_score:.2f}"
    assert math.dist(sheared.center_px, frame.center_px) < 1.5
    # Unsheared, the match is at the edge of its threshold (or below it): the miss in flight.
    assert matcher.last_score > plain_score + 0.05, f"{plain}"
