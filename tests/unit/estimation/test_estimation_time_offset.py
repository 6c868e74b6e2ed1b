from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.errors import InputError
from pbvs_companion.estimation.quaternion import from_rotation_vector, to_matrix
from pbvs_companion.estimation.time_offset import TimeOffsetSettings, _grouped_median, estimate_time_offset
from pbvs_companion.model.camera import Intrinsics, project_point

INTRINSICS = Intrinsics(2058.7, 2058.7, 959.5, 539.5, (-0.05, 0.01, 0.0, 0.0, 0.0))
IMU_PERIOD_S = 0.005
FRAME_PERIOD_S = 1.0 / 30.0


def _camera_to_world(t_s: float, amplitude_rad: float) -> np.ndarray:
    """The camera's attitude: a sum of sinusoids, like a gimbal servoing under vibration."""
    angle = sum(a * np.sin(2.0 * np.pi * f * t_s + i) for i, (f, a) in enumerate(((0.7, 1.0), (1.9, 0.5), (3.3, 0.25))))
    return to_matrix(from_rotation_vector(amplitude_rad * angle * np.array([1.0, 0.8, 0.3])))


def _gyro(t_s: float, amplitude_rad: float, dt_s: float = 1e-4) -> np.ndarray:
    dR = _camera_to_world(t_s, amplitude_rad).T @ _camera_to_world(
        t_s + dt_s, amplitude_rad
    )  # increment in the camera frame
    return np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2.0 * dt_s)


def _record(
    offset_s: float, *, seed: int, duration_s: float = 40.0, amplitude_rad: float = 0.08, jitter_s: float = 0.010
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Detections whose stamps are ``offset_s`` early (plus jitter), a biased noisy gyro, and a
    landmark that drifts across the view as the vehicle moves."""
    rng = np.random.default_rng(seed)
    imu_t_s = np.arange(0.0, duration_s, IMU_PERIOD_S)
    gyro = np.array([_gyro(t, amplitude_rad) for t in imu_t_s])
    gyro += rng.normal(0.0, 0.002, gyro.shape) + np.array([0.01, -0.005, 0.002])
    frame_t_s = np.arange(0.3, duration_s - 0.3, FRAME_PERIOD_S)
    centers = np.array(
        [
            project_point(_camera_to_world(t, amplitude_rad).T @ np.array([0.3 + 0.02 * t, 0.1, 10.0]), INTRINSICS)
            for t in frame_t_s
        ]
    )
    centers += rng.normal(0.0, 0.2, centers.shape)
    stamps_s = frame_t_s - offset_s + rng.normal(0.0, jitter_s, frame_t_s.size)
    return np.round(stamps_s * 1e9).astype(np.int64), centers, np.round(imu_t_s * 1e9).astype(np.int64), gyro


@settings(max_examples=8, deadline=None)
@given(offset_ms=st.floats(-60.0, 60.0), seed=st.integers(0, 2**16))
def test_the_offset_is_recovered_within_its_sigma(offset_ms: float, seed: int) -> None:
    det_t, centers, imu_t, gyro = _record(offset_ms / 1e3, seed=seed)
    result = estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    error_s = result.offset_s - offset_ms / 1e3
    assert abs(error_s) <= max(3.0 * result.sigma_s, 0.0005), result
    assert result.sigma_s < 0.002
    assert result.sigma_s >= result.sigma_curvature_s


def test_the_sign_is_what_to_add_to_the_frame_times() -> None:
    det_t, centers, imu_t, gyro = _record(0.030, seed=3)
    late = estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    early = estimate_time_offset(det_t + 60_000_000, centers, imu_t, gyro, INTRINSICS)
    assert late.offset_s == pytest.approx(0.030, abs=0.002)
    assert early.offset_s == pytest.approx(-0.030, abs=0.002)


def test_no_gimbal_motion_is_refused_not_guessed() -> None:
    det_t, centers, imu_t, gyro = _record(0.010, seed=4, amplitude_rad=0.0)
    with pytest.raises(InputError, match=r"did not turn enough|undetermined"):
        estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)


def test_an_offset_beyond_the_search_is_refused() -> None:
    det_t, centers, imu_t, gyro = _record(0.150, seed=5)
    with pytest.raises(InputError, match="edge of the"):
        estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS, TimeOffsetSettings(search_s=0.05))


def test_too_few_detections_and_unordered_imu_are_refused() -> None:
    det_t, centers, imu_t, gyro = _record(0.0, seed=6, duration_s=1.0)
    with pytest.raises(InputError, match="pairs of consecutive detections"):
        estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    with pytest.raises(InputError, match="not in time order"):
        estimate_time_offset(det_t, centers, imu_t[::-1], gyro, INTRINSICS)
    with pytest.raises(InputError, match="missing"):
        estimate_time_offset(det_t, centers, [], [], INTRINSICS)


def _bursts(record, frames_per_burst: int, every_s: float):
    """The record's detections kept only in short bursts, ``every_s`` apart: a landmark the
    tracker keeps for a few frames at a time (a wrong latency under the gimbal's jitter)."""
    det_t, centers, imu_t, gyro = record
    t_s = (det_t - det_t[0]) / 1e9
    keep = np.flatnonzero((t_s % every_s) < (frames_per_burst - 0.5) * FRAME_PERIOD_S)
    return det_t[keep], centers[keep], imu_t, gyro


def test_a_few_pairs_in_many_windows_are_enough_where_the_gimbal_turns() -> None:
    # Bursts of 3 frames every 3 s, stamped to 0.5 ms: about 23 pairs in 10 windows, fewer than
    # the 40 pairs once required.
    record = _record(0.030, seed=7, amplitude_rad=0.3, jitter_s=0.0005)
    det_t, centers, imu_t, gyro = _bursts(record, 3, 3.0)
    result = estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    assert result.pairs < 40
    assert result.windows >= 5
    assert abs(result.offset_s - 0.030) <= max(3.0 * result.sigma_s, 0.0005), result


def test_pairs_crowded_into_few_windows_are_refused() -> None:
    # 25 frames in one burst: enough pairs, but one window cannot say how certain they are.
    det_t, centers, imu_t, gyro = _bursts(_record(0.010, seed=8), 25, 60.0)
    with pytest.raises(InputError, match="windows"):
        estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)


def test_the_sigma_carries_the_imu_time_base_the_record_cannot_reveal() -> None:
    det_t, centers, imu_t, gyro = _record(0.020, seed=9, jitter_s=0.0005)
    statistical = estimate_time_offset(
        det_t, centers, imu_t, gyro, INTRINSICS, TimeOffsetSettings(imu_stamp_sigma_s=0.0)
    )
    result = estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    assert statistical.sigma_s == max(statistical.sigma_curvature_s, statistical.sigma_bootstrap_s)
    assert result.offset_s == statistical.offset_s
    assert result.sigma_s == pytest.approx(np.hypot(statistical.sigma_s, TimeOffsetSettings().imu_stamp_sigma_s))


def test_false_detections_are_dropped_not_averaged_in() -> None:
    # A template match found where a wrong prediction looked: hundreds of pixels from the
    # landmark. Least squares let three of them move a 30 ms offset by several ms and called it
    # uncertain by 5-8 ms (a simulated record: 10.8 +- 5.4 ms); they must be dropped instead.
    record = _record(0.030, seed=7, duration_s=20.0, amplitude_rad=0.3, jitter_s=0.0005)
    det_t, clean, imu_t, gyro = _bursts(record, 4, 1.0)
    centers = clean.copy()
    false = [9, 30, 51]
    centers[false] += np.array([500.0, -150.0])
    result = estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)
    without = estimate_time_offset(det_t, clean, imu_t, gyro, INTRINSICS)
    assert abs(result.offset_s - 0.030) <= max(3.0 * result.sigma_s, 0.0005), result
    assert abs(result.offset_s - without.offset_s) <= 0.25 * without.sigma_s, (result, without)
    assert result.sigma_s < 0.002
    assert result.outliers >= len(false)


def test_detections_that_follow_no_gyro_motion_are_refused() -> None:
    det_t, centers, imu_t, gyro = _bursts(_record(0.030, seed=8, duration_s=20.0, amplitude_rad=0.3), 4, 1.0)
    centers = np.random.default_rng(8).uniform((0.0, 0.0), (1919.0, 1079.0), centers.shape)
    with pytest.raises(InputError, match=r"agree with the gyro|uncertain by|edge of the|windows"):
        estimate_time_offset(det_t, centers, imu_t, gyro, INTRINSICS)


@settings(max_examples=30, deadline=None)
@given(groups=st.lists(st.integers(0, 5), min_size=1, max_size=40), seed=st.integers(0, 2**16))
def test_the_grouped_median_is_each_groups_median(groups: list[int], seed: int) -> None:
    values = np.random.default_rng(seed).normal(size=len(groups))
    group = np.array(groups, dtype=np.int64)
    medians = _grouped_median(values, group)
    for g in range(group.max() + 1):
        expected = np.median(values[group == g]) if np.any(group == g) else np.nan
        np.testing.assert_equal(medians[g], expected)
