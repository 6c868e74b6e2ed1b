"""The vision benchmark: rendered 1920x1080 frames along a flight path, every detector through the tracker.

Frames with the landmark follow a path where the camera orbits the landmark at 5-12 m height
and 0-60 deg tilt while the gimbal wobbles (up to ~17 px/frame of image motion, ~7 px of blur)
and sensor noise; frames without a landmark fly the same path over a landmark-free ground with the
same clutter statistics. Each detector runs through its own :class:`Tracker` on one thread.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import cv2
import numpy as np

from pbvs_companion.model.rotation import camera_to_ned, rot_x, rot_y
from pbvs_companion.vision.camera import PinholeCamera
from pbvs_companion.vision.detector import Detector
from pbvs_companion.vision.render import ArucoLandmark, ChessboardLandmark, RenderedFrame, Scene, render_frame
from pbvs_companion.vision.tracker import Tracker

FRAME_RATE_HZ = 30.0
MATCH_TOL_PX = 3.0  # a detection farther than this from the truth is a wrong detection
ACQUIRE_SAMPLE_EVERY = 5
EXPOSURE_FRACTION = 0.4  # exposure time / frame interval: sets the motion blur

ARUCO_SCENE = Scene(
    landmarks=(ArucoLandmark(marker_id=7, side_m=0.8, dictionary="4X4_50", yaw_rad=0.3),), ground_seed=1
)
CHESSBOARD_SCENE = Scene(landmarks=(ChessboardLandmark(cols=9, rows=7, square_m=0.2, yaw_rad=-0.4),), ground_seed=2)


@dataclass(frozen=True, slots=True)
class PathPose:
    """One frame's camera pose and exposure effects."""

    t_ns: int
    R_nc: np.ndarray
    camera_pos_ned_m: np.ndarray
    blur_motion_px: tuple[float, float]
    noise_sigma: float


def flight_path(n_frames: int, camera: PinholeCamera, seed: int = 0) -> Iterator[PathPose]:
    """Camera poses looking at the origin from 0-60 deg tilt, with gimbal wobble, blur and noise."""
    rng = np.random.default_rng(seed)
    prev_uv: tuple[float, float] | None = None
    for i in range(n_frames):
        t = i / FRAME_RATE_HZ
        tilt = math.radians(60.0) * (0.5 - 0.5 * math.cos(2 * math.pi * t / 20.0))
        azimuth = 2 * math.pi * t / 30.0
        height = 8.5 + 3.5 * math.sin(2 * math.pi * t / 11.0)
        ground_range = height * math.tan(tilt)
        pos = np.array([-ground_range * math.cos(azimuth), -ground_range * math.sin(azimuth), -height])
        roll = math.radians(10.0) * math.sin(2 * math.pi * t / 7.0)
        ex = math.radians(4.0) * math.sin(2 * math.pi * t / 3.1)
        ey = math.radians(5.0) * math.sin(2 * math.pi * t / 2.3 + 1.0)
        R_nc = camera_to_ned(roll, tilt, azimuth) @ rot_x(ex) @ rot_y(ey)
        # Image motion of the landmark centre over the frame interval -> blur over the exposure.
        pc = R_nc.T @ (np.zeros(3) - pos)
        uv = (camera.fx_px * pc[0] / pc[2] + camera.cx_px, camera.fy_px * pc[1] / pc[2] + camera.cy_px)
        if prev_uv is None:
            motion = (0.0, 0.0)
        else:
            motion = (EXPOSURE_FRACTION * (uv[0] - prev_uv[0]), EXPOSURE_FRACTION * (uv[1] - prev_uv[1]))
        prev_uv = uv
        jitter = rng.normal(0.0, 1.0, 2)
        yield PathPose(
            t_ns=round(t * 1e9),
            R_nc=R_nc,
            camera_pos_ned_m=pos,
            blur_motion_px=(motion[0] + float(jitter[0]), motion[1] + float(jitter[1])),
            noise_sigma=float(rng.uniform(1.5, 4.0)),
        )


def render_path(
    scene: Scene, camera: PinholeCamera, n_frames: int, seed: int
) -> Iterator[tuple[PathPose, RenderedFrame]]:
    rng = np.random.default_rng(seed + 1000)
    for pose in flight_path(n_frames, camera, seed):
        frame = render_frame(
            scene,
            camera,
            pose.R_nc,
            pose.camera_pos_ned_m,
            rng,
            blur_motion_px=pose.blur_motion_px,
            noise_sigma=pose.noise_sigma,
        )
        yield pose, frame


@dataclass
class _Stats:
    track_ms: list[float]
    acquire_ms: list[float]
    frame_ms: list[float]
    center_err_px: list[float]
    landmark_frames: int = 0
    hits: int = 0
    wrong: int = 0
    free_frames: int = 0
    false_frames: int = 0
    skipped: int = 0

    def summary(self) -> dict[str, float | int | None]:
        def pct(v: list[float], q: float) -> float | None:
            return round(float(np.percentile(v, q)), 3) if v else None

        mean_ms = float(np.mean(self.frame_ms)) if self.frame_ms else float("nan")
        return {
            "track_p50_ms": pct(self.track_ms, 50),
            "track_p99_ms": pct(self.track_ms, 99),
            "acquire_p50_ms": pct(self.acquire_ms, 50),
            "acquire_p99_ms": pct(self.acquire_ms, 99),
            "fps": round(1000.0 / mean_ms, 1) if mean_ms > 0 else None,
            "detect_rate": round(self.hits / self.landmark_frames, 4) if self.landmark_frames else None,
            "center_err_px_p50": pct(self.center_err_px, 50),
            "center_err_px_p99": pct(self.center_err_px, 99),
            "false_detection_rate": round(self.false_frames / self.free_frames, 4) if self.free_frames else None,
            "wrong_detections": self.wrong,
            "landmark_frames": self.landmark_frames,
            "no_landmark_frames": self.free_frames,
            "skipped_frames": self.skipped,
        }


def default_detectors(budget_ms: float) -> dict[str, tuple[Detector, Scene]]:
    """Each detector with the scene it is benchmarked on."""
    from pbvs_companion.vision.aruco import ArucoDetector
    from pbvs_companion.vision.chessboard import ChessboardDetector
    from pbvs_companion.vision.contour import ContourDetector

    board = CHESSBOARD_SCENE.landmarks[0]
    assert isinstance(board, ChessboardLandmark)
    return {
        "aruco": (ArucoDetector("4X4_50", ids=[7]), ARUCO_SCENE),
        "chessboard": (ChessboardDetector(board.inner_corners), CHESSBOARD_SCENE),
        "contour": (ContourDetector(board.inner_corners), CHESSBOARD_SCENE),
    }


def run_bench(
    n_frames: int = 600,
    *,
    budget_ms: float = 20.0,
    detectors: dict[str, tuple[Detector, Scene]] | None = None,
    camera: PinholeCamera | None = None,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, object]:
    """Run the benchmark; returns the JSON document (see the issue for its keys)."""
    cv2.setNumThreads(1)
    camera = camera or PinholeCamera(1920, 1080, 2058.9, 2058.9, 959.5, 539.5)
    detectors = detectors or default_detectors(budget_ms)
    n_free = max(1, n_frames // 3)
    stats = {name: _Stats([], [], [], []) for name in detectors}
    by_scene: dict[Scene, list[str]] = {}
    for name, (_, scene) in detectors.items():
        by_scene.setdefault(scene, []).append(name)

    def tracker_for(det: Detector) -> Tracker:
        return Tracker(det, camera.width_px, camera.height_px, budget_ms=budget_ms)

    for scene, names in by_scene.items():
        trackers = {n: tracker_for(detectors[n][0]) for n in names}
        cold = {n: tracker_for(detectors[n][0]) for n in names}
        if progress:
            progress(f"scene with {type(scene.landmarks[0]).__name__}: {n_frames} frames for {', '.join(names)}")
        for i, (pose, frame) in enumerate(render_path(scene, camera, n_frames, seed)):
            truth = frame.truths[0]
            for n in names:
                st = stats[n]
                tr = trackers[n]
                t0 = time.perf_counter_ns()
                result = tr.update(frame.gray, pose.t_ns)
                ms = (time.perf_counter_ns() - t0) / 1e6
                st.frame_ms.append(ms)
                (st.acquire_ms if result.acquiring else st.track_ms).append(ms)
                st.skipped += int(result.skipped)
                if not truth.visible:
                    continue
                st.landmark_frames += 1
                if result.primary is not None:
                    err = math.hypot(
                        result.primary.center_px[0] - truth.center_px[0],
                        result.primary.center_px[1] - truth.center_px[1],
                    )
                    id_ok = truth.marker_id is None or result.primary.marker_id == truth.marker_id
                    if err <= MATCH_TOL_PX and id_ok:
                        st.hits += 1
                        st.center_err_px.append(err)
                    else:
                        st.wrong += 1
                if i % ACQUIRE_SAMPLE_EVERY == 0:
                    cold[n].reset()
                    t0 = time.perf_counter_ns()
                    cold[n].update(frame.gray, pose.t_ns)
                    ms = (time.perf_counter_ns() - t0) / 1e6
                    st.acquire_ms.append(ms)
        free_scene = Scene(landmarks=(), ground_seed=scene.ground_seed + 100)
        trackers = {n: tracker_for(detectors[n][0]) for n in names}
        if progress:
            progress(f"landmark-free ground: {n_free} frames for {', '.join(names)}")
        for pose, frame in render_path(free_scene, camera, n_free, seed + 1):
            for n in names:
                st = stats[n]
                tr = trackers[n]
                t0 = time.perf_counter_ns()
                result = tr.update(frame.gray, pose.t_ns)
                ms = (time.perf_counter_ns() - t0) / 1e6
                (st.acquire_ms if result.acquiring else st.track_ms).append(ms)
                st.free_frames += 1
                st.false_frames += int(bool(result.detections))
    return {
        "resolution": [camera.width_px, camera.height_px],
        "threads": 1,
        "frames": n_frames,
        "no_landmark_frames": n_free,
        "budget_ms": budget_ms,
        "machine": {
            "cpu": cpu_model(),
            "cores": _cpu_count(),
            "python": platform.python_version(),
            "opencv": cv2.__version__,
        },
        "detectors": {name: st.summary() for name, st in stats.items()},
    }


def _cpu_count() -> int:
    import os

    return os.cpu_count() or 1


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo, or the platform's guess."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()
