"""The daemon: gimbal link -> attitude/height -> frames -> tracker -> fix -> filter -> FC, and
detections -> visual servo -> gimbal rate commands.

Each loop is one named task, supervised (restarted with capped backoff if it dies of a bug, never
of a peer's garbage, which the links count and drop). Devices reconnect on their own; the daemon
judges their health by data timeouts and reports it in the status file. Nothing here reads the
system clock directly: :mod:`pbvs_companion.clock` lets the simulator run all of it on simulated
time through the very same code paths.
"""

from __future__ import annotations

import asyncio
import bisect
import collections
import concurrent.futures
import contextlib
import dataclasses
import datetime as dt
import logging
import math
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np

from pbvs_companion import clock
from pbvs_companion.config import PbvsConfig
from pbvs_companion.config.site import LandmarkConfig
from pbvs_companion.control.modes import Mode, ModeMachine
from pbvs_companion.control.servo import Motion, VisualServo
from pbvs_companion.daemon.frames import Frame, FrameSource, VideoCaptureSource
from pbvs_companion.daemon.recorder import Recorder
from pbvs_companion.daemon.sdnotify import SystemdNotifier
from pbvs_companion.daemon.status import write_status_atomically
from pbvs_companion.errors import InputError
from pbvs_companion.estimation.attitude import make_attitude_estimator
from pbvs_companion.estimation.fix import compute_fix
from pbvs_companion.estimation.height import HeightEstimator
from pbvs_companion.estimation.position_filter import Outcome, PositionFilter
from pbvs_companion.fc.link import FcLink
from pbvs_companion.fc.monitor import GnssTransition
from pbvs_companion.gimbal.link import GimbalLink
from pbvs_companion.messages import (
    AngleCommand,
    BaroSample,
    Detection,
    Fix,
    GimbalStatus,
    GnssReport,
    HeightEstimate,
    ImuSample,
    JointAngles,
    PositionEstimate,
    RateCommand,
    VehicleAttitude,
)
from pbvs_companion.model.camera import Intrinsics, normalize_pixel, project_point
from pbvs_companion.model.declination import declination_rad
from pbvs_companion.model.geodesy import local_ne_m, offset_ne_to_geodetic
from pbvs_companion.model.rotation import body_to_ned
from pbvs_companion.vision.template import TEMPLATE_SUFFIX, FrameMotion, rotation_homography

_LOGGER = logging.getLogger(__name__)
_NS = 1_000_000_000
_SUPERVISOR_BACKOFF_MAX_S = 5.0
_SUPERVISOR_HEALTHY_S = 10.0
# Between periodic writes, a change of a link's state reaches the status file within this.
_STATUS_CHANGE_POLL_S = 0.1
# Joint angles are kept this long to interpolate them at a frame's exposure time.
_JOINT_HISTORY_S = 2.0
_LATENCY_WINDOW = 2048
# A PBVS estimate older than this is no longer trusted to point the gimbal at the landmark.
_POINTING_ESTIMATE_MAX_AGE_S = 2.0
_POINTING_MAX_GNSS_HACC_M = 3.0

Observer = Callable[[str, Any], None]


@dataclasses.dataclass(slots=True)
class DaemonCounters:
    frames: int = 0
    detections: int = 0
    unknown_marker: int = 0
    fixes: int = 0
    fixes_accepted: int = 0
    fixes_rejected: int = 0
    no_attitude: int = 0
    no_height: int = 0
    geometry_errors: int = 0
    task_restarts: int = 0
    vision_errors: int = 0
    range_fused: int = 0


def intrinsics_from_config(config: PbvsConfig) -> Intrinsics:
    """The camera intrinsics: the calibration file when one is named, else the config's values."""
    from pbvs_companion.vision.camera import PinholeCamera

    camera = PinholeCamera.from_config(config.camera)
    dist = tuple(camera.dist)
    if len(dist) > 5 and any(dist[5:]):
        raise InputError("camera: the fix model takes the 5-coefficient OpenCV distortion (k1, k2, p1, p2, k3)")
    dist5 = (dist + (0.0,) * 5)[:5]
    return Intrinsics(camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px, dist5)  # type: ignore[arg-type]


def site_declination_rad(config: PbvsConfig) -> float:
    decl = config.site.declination
    if decl.source == "fixed":
        return math.radians(decl.fixed_deg)
    lm = config.site.landmarks[0]
    date = decl.date or dt.datetime.fromtimestamp(clock.wall_ns() / _NS, dt.UTC).date()
    return declination_rad(lm.lat_deg, lm.lon_deg, date, lm.alt_m)


class Daemon:
    """The whole companion. ``start()``, then ``stop()``; or ``run(stop_event)``."""

    def __init__(
        self,
        config: PbvsConfig,
        *,
        frame_source: FrameSource | None = None,
        recorder: Recorder | None = None,
        observers: tuple[Observer, ...] = (),
        notifier: SystemdNotifier | None = None,
        status_path: Path | None = None,
    ) -> None:
        self.config = config
        self.counters = DaemonCounters()
        self._observers = observers
        self._recorder = recorder
        self._notifier = notifier or SystemdNotifier()
        self._status_path = status_path if status_path is not None else config.daemon.status_file
        self.intrinsics = intrinsics_from_config(config)
        i = self.intrinsics
        self._camera_matrix = np.array([[i.fx_px, 0.0, i.cx_px], [0.0, i.fy_px, i.cy_px], [0.0, 0.0, 1.0]])
        self._distortion = np.asarray(i.distortion, dtype=float)
        self._landmarks = config.site.landmarks
        self._landmark_by_id = {lm.marker_id: lm for lm in self._landmarks if lm.marker_id is not None}
        ref = self._landmarks[0]
        self.attitude = make_attitude_estimator(config.estimation.attitude, site_declination_rad(config))
        self.height = HeightEstimator(config.estimation.height, ref.alt_m)
        self.filter = PositionFilter(config.estimation.filter, ref.lat_deg, ref.lon_deg, ref.alt_m)
        self.servo = VisualServo(config.servo, self.intrinsics)
        self.modes = ModeMachine(config.servo.modes, config.servo.search, clock.monotonic_ns())
        self.tracker = _make_tracker(config)
        self.gimbal = GimbalLink(config.gimbal, on_message=self._on_gimbal_message)
        self.fc = FcLink(
            config.fc,
            on_gnss=self._on_gnss,
            on_attitude=self._on_vehicle_attitude,
            on_transition=self._on_transition,
            on_output=self._on_output,
            signing_key=_signing_key(config),
        )
        self.frames: FrameSource = frame_source or VideoCaptureSource(
            config.camera.source,
            latency_ms=config.camera.latency_ms,
            timestamp_source=config.camera.timestamp_source,
            width_px=config.camera.width_px,
            height_px=config.camera.height_px,
        )
        # One worker for the detector: frames are processed in order, one at a time, and the event
        # loop (IMU at 200 Hz, MAVLink) never waits for OpenCV.
        self._vision_pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="vision")
        self._tasks: dict[str, asyncio.Task[None]] = {}
        self._joints: collections.deque[JointAngles] = collections.deque()
        self._vehicle: VehicleAttitude | None = None
        self._last_fix: Fix | None = None
        self._last_detection: Detection | None = None
        self._last_estimate: PositionEstimate | None = None
        self._frame_times: collections.deque[int] = collections.deque(maxlen=64)
        self._latencies_ns: collections.deque[int] = collections.deque(maxlen=_LATENCY_WINDOW)
        self._started = False
        self._errors: collections.Counter[str] = collections.Counter()
        self._takeoff_pending = config.estimation.height.reference == "takeoff"

    # --- lifecycle ------------------------------------------------------------------------------

    async def start(self) -> None:
        if self._started:
            raise RuntimeError("daemon already started")
        self._started = True
        self._event("daemon", state="starting")
        await self.gimbal.start()
        await self.fc.start()
        await self.frames.start()
        self._spawn("camera", self._camera_loop)
        self._spawn("servo", self._servo_loop)
        self._spawn("status", self._status_loop)
        self._notifier.ready()
        _LOGGER.info("pbvs-companion running: gimbal %s, FC %s", self.config.gimbal.serial_url, self.config.fc.endpoint)

    async def stop(self) -> None:
        if not self._started:
            return
        self._started = False
        self._notifier.stopping()
        tasks = list(self._tasks.values())
        self._tasks.clear()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        for name, stop in (("camera", self.frames.stop), ("fc", self.fc.stop), ("gimbal", self.gimbal.stop)):
            try:
                await stop()
            except Exception:
                _LOGGER.exception("stopping %s failed", name)
        self._vision_pool.shutdown(wait=False, cancel_futures=True)
        self._write_status()
        self._event("daemon", state="stopped")
        if self._recorder is not None:
            self._recorder.flush()

    async def run(self, stop_event: asyncio.Event) -> None:
        await self.start()
        try:
            await stop_event.wait()
        finally:
            await self.stop()

    def _spawn(self, name: str, body: Callable[[], Awaitable[None]]) -> None:
        self._tasks[name] = asyncio.create_task(self._supervise(name, body), name=name)

    async def _supervise(self, name: str, body: Callable[[], Awaitable[None]]) -> None:
        backoff_s = 0.1
        while True:
            started_ns = clock.monotonic_ns()
            try:
                await body()
                return
            except asyncio.CancelledError:
                raise
            except Exception:
                if clock.monotonic_ns() - started_ns > _SUPERVISOR_HEALTHY_S * _NS:
                    backoff_s = 0.1  # it ran fine for a while: a new fault, not a crash loop
                self.counters.task_restarts += 1
                self._errors[f"task_{name}"] += 1
                _LOGGER.exception("task %s died; restarting in %.1f s", name, backoff_s)
                await asyncio.sleep(backoff_s)
                backoff_s = min(_SUPERVISOR_BACKOFF_MAX_S, backoff_s * 2.0)

    # --- inputs ---------------------------------------------------------------------------------

    def _on_gimbal_message(self, message: Any) -> None:
        if isinstance(message, ImuSample):
            if self.attitude.update(message) is not None:
                # The vertical specific force carries the height between barometer samples.
                R_nc = self.attitude.history.rotation_at(message.t_ns)
                if R_nc is not None:
                    self.height.update_vertical_accel(message.t_ns, float((R_nc @ np.asarray(message.accel_m_s2))[2]))
        elif isinstance(message, BaroSample):
            self.height.update_baro(message)
            if self._takeoff_pending:
                # The take-off reference is taken at the first pressure reading: the daemon
                # starts with the aircraft on the ground.
                self._takeoff_pending = not self.height.update_takeoff(message.t_ns)
        elif isinstance(message, JointAngles):
            self._joints.append(message)
            while self._joints and message.t_ns - self._joints[0].t_ns > _JOINT_HISTORY_S * _NS:
                self._joints.popleft()
        elif not isinstance(message, GimbalStatus):
            return
        if self._recorder is not None:
            self._recorder.record(message)

    def _on_gnss(self, report: GnssReport) -> None:
        if self.config.estimation.height.reference == "gnss" and not self.fc.engaged:
            self.height.update_gnss(report)
        self._notify("gnss", report)

    def _on_vehicle_attitude(self, attitude: VehicleAttitude) -> None:
        self._vehicle = attitude
        if self._recorder is not None:
            self._recorder.record(attitude)

    def _on_transition(self, transition: GnssTransition) -> None:
        _LOGGER.warning("%s", transition.text())
        self._event("transition", t_ns=transition.t_ns, engaged=transition.engaged, reason=transition.reason)

    def _on_output(self, estimate: PositionEstimate, sent_ns: int) -> None:
        self._latencies_ns.append(sent_ns - estimate.t_ns)
        self._notify("fc_output", (estimate, sent_ns))
        if self._recorder is not None:
            self._recorder.event("fc_tx", t_ns=sent_ns, estimate_t_ns=estimate.t_ns, mode=self.config.fc.output.mode)

    # --- the camera pipeline --------------------------------------------------------------------

    async def _camera_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            frame = await self.frames.next_frame()
            self._frame_times.append(frame.t_arrival_ns)
            self.counters.frames += 1
            try:
                shift_px = self._predicted_shift_px(frame.t_exposure_ns)
                motion = self._frame_motion(frame.t_exposure_ns)
                result = await loop.run_in_executor(
                    self._vision_pool, self.tracker.update, frame.gray, frame.t_exposure_ns, shift_px, motion
                )
            except Exception:
                # A detector bug on one frame must not stop the camera: count it and go on.
                self.counters.vision_errors += 1
                self._errors["vision"] += 1
                _LOGGER.exception("detector failed on frame %d", frame.seq)
                continue
            self._on_frame_result(frame, result.detections)

    def _on_frame_result(self, frame: Frame, detections: tuple[Detection, ...]) -> None:
        now = clock.monotonic_ns()
        if self._recorder is not None:
            self._recorder.event("frame_result", t_ns=frame.t_exposure_ns, seq=frame.seq, detections=len(detections))
            every = self.config.daemon.record_frame_every_n
            if every and frame.seq % every == 0:
                self._record_frame(frame)
        usable = [(d, lm) for d in detections if (lm := self._landmark_for(d)) is not None]
        self._notify("frame", (frame.seq, frame.t_exposure_ns, len(usable)))
        if not usable:
            change = self.modes.on_frame(now, None)
            self._after_mode_change(change)
            return
        detection = usable[0][0]
        self._last_detection = detection
        self.counters.detections += 1
        if self._recorder is not None:
            self._recorder.record(detection)
        self._notify("detection", detection)
        joints = self._joints_at(detection.t_ns)
        if joints is not None:
            self.servo.on_detection(detection.t_ns, detection.center_px, joints)
        error_px = (detection.center_px[0] - self.intrinsics.cx_px, detection.center_px[1] - self.intrinsics.cy_px)
        self._after_mode_change(self.modes.on_frame(now, error_px))
        for det, lm in usable:
            self._fix_from(det, lm)

    def _predicted_shift_px(self, t_exposure_ns: int) -> tuple[float, float] | None:
        """Where the camera's own rotation since the last detection moved the landmark in the image.

        Gimbal stabilisation jitter moves the landmark by a hundred pixels between frames (3.3 deg
        of yaw is 120 px at 50 deg HFOV); the attitude history knows that motion, so the tracker's
        search region follows it instead of the landmark's past image velocity.
        """
        last = self._last_detection
        if last is None:
            return None
        history = self.attitude.history
        R_then = history.rotation_at(last.t_ns)
        R_now = history.rotation_at(t_exposure_ns)
        if R_then is None or R_now is None:
            return None
        x, y = normalize_pixel(last.center_px[0], last.center_px[1], self.intrinsics)
        ray_now = R_now.T @ (R_then @ np.array([x, y, 1.0]))
        if ray_now[2] <= 1e-3:
            return None
        u, v = project_point(ray_now, self.intrinsics)
        return u - last.center_px[0], v - last.center_px[1]

    def _frame_motion(self, t_exposure_ns: int) -> FrameMotion | None:
        """The camera's rotation since the tracker's template and over this exposure, in pixels."""
        history = self.attitude.history
        R_now = history.rotation_at(t_exposure_ns)
        if R_now is None:
            return None
        K = self._camera_matrix
        template_t_ns = self.tracker.template_t_ns
        R_then = history.rotation_at(template_t_ns) if template_t_ns is not None else None
        # Without the template's attitude (none yet, or older than the history) only the blur is known.
        H = rotation_homography(K, R_then, R_now) if R_then is not None else None
        half_ns = round(self.config.camera.exposure_ms * 5e5)
        last = self._last_detection
        center = last.center_px if last is not None else (self.intrinsics.cx_px, self.intrinsics.cy_px)
        blur = (0.0, 0.0)
        if half_ns > 0:
            R_start = history.rotation_at(t_exposure_ns - half_ns)
            R_end = history.rotation_at(t_exposure_ns + half_ns)
            if R_start is None or R_end is None:
                return None  # the smear is unknown: let the detector try
            p0 = _map_px(rotation_homography(K, R_now, R_start), center)
            p1 = _map_px(rotation_homography(K, R_now, R_end), center)
            blur = (p1[0] - p0[0], p1[1] - p0[1])
        return FrameMotion(H, blur)

    def _landmark_for(self, detection: Detection) -> LandmarkConfig | None:
        if detection.marker_id is None:
            return self._landmarks[0] if self._landmarks[0].marker_id is None else None
        landmark = self._landmark_by_id.get(detection.marker_id)
        if landmark is None:
            self.counters.unknown_marker += 1
        return landmark

    def _landmark_size_m(self, landmark: LandmarkConfig) -> tuple[float, float]:
        """Width and height of the landmark's outer corners as the detector reports them."""
        if landmark.kind == "aruco":
            return landmark.size_m, landmark.size_m
        cols, rows = self.config.vision.chessboard_pattern  # inner corners: one fewer than squares
        return landmark.size_m, landmark.size_m * (rows + 1) / (cols + 1)

    def _fuse_range(self, detection: Detection, landmark: LandmarkConfig) -> None:
        """The landmark's apparent size gives its range: an independent measurement of dH."""
        from pbvs_companion.vision.pose import landmark_range

        R_nc = self.attitude.history.rotation_at(detection.t_ns)
        if R_nc is None:
            return
        width_m, height_m = self._landmark_size_m(landmark)
        down_cam = R_nc.T @ np.array([0.0, 0.0, 1.0])
        measured = landmark_range(detection, width_m, height_m, self._camera_matrix, self._distortion, down_cam)
        if measured is None:
            return
        down_cosine = float((R_nc @ measured.position_cam_m)[2] / measured.range_m)
        if down_cosine <= 0.05:
            return
        # The ray's direction comes from the attitude: its tilt error moves the height too.
        att = self.attitude.history.attitude_at(detection.t_ns)
        sigma_tilt = att.sigma_tilt_rad if att is not None else 0.0
        tan_phi = math.sqrt(max(0.0, 1.0 - down_cosine**2)) / down_cosine
        sigma = math.hypot(measured.sigma_range_m, measured.range_m * tan_phi * sigma_tilt)
        alt_offset = landmark.alt_m - self._landmarks[0].alt_m
        # The height filter is about landmark 0's plane: convert the range to that plane.
        range_ref = measured.range_m + alt_offset / down_cosine
        t_ns = max(detection.t_ns, self.height.t_ns or detection.t_ns)
        if self.height.update_pnp_range(t_ns, range_ref, sigma, down_cosine):
            self.counters.range_fused += 1
        self._notify("range", measured)

    def _fix_from(self, detection: Detection, landmark: LandmarkConfig) -> None:
        att_history = self.attitude.history
        self._fuse_range(detection, landmark)
        height = self.height.estimate(detection.t_ns)
        if height is None:
            self.counters.no_height += 1
            return
        ref = self._landmarks[0]
        if landmark is not ref:
            height = HeightEstimate(
                height.t_ns, height.height_above_landmark_m + ref.alt_m - landmark.alt_m, height.sigma_m
            )
        R_nb = None
        if self._vehicle is not None:
            R_nb = body_to_ned(self._vehicle.roll_rad, self._vehicle.pitch_rad, self._vehicle.yaw_rad)
        try:
            fix = compute_fix(
                detection,
                att_history,
                height,
                self.intrinsics,
                (landmark.lat_deg, landmark.lon_deg, landmark.alt_m),
                landmark_id=landmark.marker_id,
                sigma_pixel_px=self._center_sigma_px(detection),
                lever_arm_body_m=tuple(self.config.camera.lever_arm_body_m),  # type: ignore[arg-type]
                R_nb=R_nb,
                model=self.config.site.geodesy_model,
            )
        except InputError:
            # GeometryError, or locate()'s domain check (a line of sight at or above the horizon,
            # e.g. while the attitude re-converges after a gimbal reboot): one bad fix, not a bug.
            self.counters.geometry_errors += 1
            return
        if fix is None:
            self.counters.no_attitude += 1
            return
        self.counters.fixes += 1
        self._last_fix = fix
        outcome = self.filter.update(fix)
        accepted = outcome in (Outcome.INITIALISED, Outcome.ACCEPTED, Outcome.RESET)
        if accepted:
            self.counters.fixes_accepted += 1
        else:
            self.counters.fixes_rejected += 1
        if self._recorder is not None:
            self._recorder.record(fix)
            self._recorder.event("filter", t_ns=fix.t_ns, outcome=outcome.name)
        self._notify("fix", (fix, outcome))
        if accepted:
            estimate = self.filter.estimate(fix.t_ns)
            if estimate is not None:
                self._last_estimate = estimate
                self.fc.submit(estimate)
                self._notify("estimate", estimate)
                if self._recorder is not None:
                    self._recorder.record(estimate)

    def _center_sigma_px(self, detection: Detection) -> float:
        if detection.detector.endswith(TEMPLATE_SUFFIX):
            return self.config.vision.template_sigma_px
        return self.config.vision.center_sigma_px

    def _joints_at(self, t_ns: int) -> JointAngles | None:
        joints = self._joints
        if not joints:
            return None
        times = [j.t_ns for j in joints]
        i = bisect.bisect_left(times, t_ns)
        if i == 0:
            return joints[0]
        if i == len(joints):
            return joints[-1]
        a, b = joints[i - 1], joints[i]
        w = (t_ns - a.t_ns) / max(1, b.t_ns - a.t_ns)
        return JointAngles(
            t_ns,
            a.yaw_rad + w * (b.yaw_rad - a.yaw_rad),
            a.pitch_rad + w * (b.pitch_rad - a.pitch_rad),
            a.roll_rad + w * (b.roll_rad - a.roll_rad),
        )

    def _record_frame(self, frame: Frame) -> None:
        import cv2

        ok, jpeg = cv2.imencode(".jpg", frame.gray, [cv2.IMWRITE_JPEG_QUALITY, self.config.daemon.record_jpeg_quality])
        if ok and self._recorder is not None:
            self._recorder.frame(frame.t_exposure_ns, jpeg.tobytes())

    # --- the servo ------------------------------------------------------------------------------

    def _after_mode_change(self, change: Any) -> None:
        if change is None:
            return
        _LOGGER.info("gimbal mode %s -> %s", change.old.name, change.new.name)
        self._event("mode", t_ns=change.t_ns, previous=change.old.name, mode=change.new.name)
        if change.new is Mode.SEARCH:
            self.servo.reset()

    def _pointing_command(self, now_ns: int) -> AngleCommand | None:
        """Joint angles that put landmark 0 on the optical axis, from wherever we think we are.

        Searching by sweep is the fallback: while GNSS is good (or PBVS had a fix moments ago) and
        the FC reports its attitude, the landmark's direction is known to a few degrees, which the
        field of view covers.
        """
        if self._vehicle is None:
            return None
        ref = self._landmarks[0]
        gnss = self.fc.gnss
        position: tuple[float, float, float] | None = None
        estimate = self._last_estimate
        coasting = self._coasting_position(now_ns)
        if estimate is not None and now_ns - estimate.t_ns < _POINTING_ESTIMATE_MAX_AGE_S * _NS:
            position = (estimate.lat_deg, estimate.lon_deg, estimate.alt_m)
        elif coasting is not None:
            position = coasting
        elif (
            gnss is not None
            and gnss.fix_type >= 3
            and math.isfinite(gnss.lat_deg)
            and math.isfinite(gnss.h_acc_m)
            and gnss.h_acc_m <= _POINTING_MAX_GNSS_HACC_M
        ):
            # Degraded GNSS points the camera metres off: at 10 m that is out of view, and the
            # sweep finds the landmark sooner.
            position = (gnss.lat_deg, gnss.lon_deg, gnss.alt_m)
        if position is None:
            return None
        north, east = local_ne_m(ref.lat_deg, ref.lon_deg, position[0], position[1])
        to_landmark_n = np.array([-north, -east, position[2] - ref.alt_m])
        R_nb = body_to_ned(self._vehicle.roll_rad, self._vehicle.pitch_rad, self._vehicle.yaw_rad)
        v_b = R_nb.T @ to_landmark_n
        yaw = math.atan2(v_b[1], v_b[0])
        pitch = -math.atan2(v_b[2], math.hypot(v_b[0], v_b[1]))
        return AngleCommand(yaw, pitch, 0.0)

    def _coasting_position(self, now_ns: int) -> tuple[float, float, float] | None:
        """The filter's prediction, for pointing only, while its 1-sigma is a few metres.

        Past the coasting limit nothing is sent to the FC, but the last fixes carried on with
        their velocity still say where the landmark is to within the field of view; a sweep
        from scratch would take far longer to find it.
        """
        f = self.filter
        if f.t_ns is None or self._last_estimate is None:
            return None
        predicted = f.predicted(max(now_ns, f.t_ns))
        if predicted is None:
            return None
        x, P = predicted
        if math.sqrt(float(P[0, 0] + P[1, 1])) > _POINTING_MAX_GNSS_HACC_M:
            return None
        lat, lon = offset_ne_to_geodetic(f.ref_lat_deg, f.ref_lon_deg, float(x[0]), float(x[1]))
        height = self.height.estimate(now_ns)
        alt = (
            height.height_above_landmark_m + self._landmarks[0].alt_m
            if height is not None
            else self._last_estimate.alt_m
        )
        return lat, lon, alt

    def _motion(self) -> Motion:
        est = self._last_estimate
        height = self.height.estimate(clock.monotonic_ns())
        R_nb = None
        if self._vehicle is not None:
            R_nb = body_to_ned(self._vehicle.roll_rad, self._vehicle.pitch_rad, self._vehicle.yaw_rad)
        return Motion(
            velocity_ned_m_s=est.vel_ned_m_s if est is not None else None,
            height_above_landmark_m=height.height_above_landmark_m if height is not None else None,
            R_nb=R_nb,
        )

    async def _servo_loop(self) -> None:
        period_s = 1.0 / self.config.servo.control_rate_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += period_s
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if next_t < loop.time() - period_s:
                next_t = loop.time()  # fell behind: skip ticks rather than burst
            now = clock.monotonic_ns()
            self._after_mode_change(self.modes.tick(now))
            joints = self._joints[-1] if self._joints else None
            if joints is None:
                continue
            if self.modes.mode is Mode.SEARCH:
                self.gimbal.send(self._pointing_command(now) or self.modes.search_command(now))
                continue
            output = self.servo.command(now, joints, self._motion())
            self.gimbal.send(output.command if output is not None else RateCommand(0.0, 0.0))

    # --- status ---------------------------------------------------------------------------------

    def status(self) -> dict[str, Any]:
        now = clock.monotonic_ns()
        gimbal = self.gimbal.health()
        fc = self.fc.health()
        camera = self.frames.health()
        times = list(self._frame_times)
        frame_rate = (
            (len(times) - 1) / ((times[-1] - times[0]) / _NS) if len(times) > 2 and times[-1] > times[0] else 0.0
        )
        fix = self._last_fix
        estimate = self._last_estimate
        accuracy = math.nan
        if estimate is not None:
            c = estimate.cov_ne_m2
            accuracy = math.sqrt(max(0.0, c[0] + c[3]))
        latencies = sorted(self._latencies_ns)
        errors = dict(self._errors)
        errors.update(
            {
                "gimbal_crc": gimbal.counters.crc_errors,
                "gimbal_bad_frames": gimbal.counters.bad_frames,
                "fc_bad_bytes": fc.rx_bad_bytes,
                "fc_signature_rejected": fc.rx_signature_rejected,
                "fc_stale_suppressed": fc.tx_suppressed_stale,
                "camera_errors": camera.errors,
                "vision": self.counters.vision_errors,
                "fixes_rejected": self.counters.fixes_rejected,
                "task_restarts": self.counters.task_restarts,
            }
        )
        return {
            "state": self.modes.mode.name,
            "gimbal_link": "up" if gimbal.up else "down",
            "fc_link": "up" if fc.state == "connected" else "down",
            "camera": "up" if camera.last_frame_age_s < self.config.camera.stall_timeout_s else "down",
            "engaged": fc.engaged,
            "fixes_sent": fc.outputs_sent,
            "last_fix_age_s": (now - fix.t_ns) / _NS if fix is not None else None,
            "horiz_accuracy_m": accuracy,
            "frame_rate_hz": frame_rate,
            "latency_ms": {
                "p50": latencies[len(latencies) // 2] / 1e6 if latencies else None,
                "p99": latencies[int(len(latencies) * 0.99)] / 1e6 if latencies else None,
            },
            "autopilot": fc.autopilot,
            "handover": fc.handover,
            "counters": dataclasses.asdict(self.counters),
            "errors": errors,
        }

    def _write_status(self) -> dict[str, Any] | None:
        try:
            status = self.status()
            write_status_atomically(self._status_path, status)
        except OSError as exc:
            self._errors["status_write"] += 1
            _LOGGER.warning("cannot write the status file %s: %s", self._status_path, exc)
            return None
        return status

    async def _status_loop(self) -> None:
        previous: dict[str, Any] = {}
        while True:
            status = self._write_status()
            if status is not None:
                changed = {
                    k: status[k]
                    for k in ("state", "gimbal_link", "fc_link", "camera", "engaged")
                    if previous.get(k) != status[k]
                }
                if changed:
                    self._event("status", **changed)
                    _LOGGER.info("status: %s", ", ".join(f"{k}={v}" for k, v in changed.items()))
                previous = status
                self._notifier.status(
                    f"{status['state']} gimbal:{status['gimbal_link']} fc:{status['fc_link']} camera:{status['camera']}"
                    f"{' ENGAGED' if status['engaged'] else ''}"
                )
            self._notifier.watchdog()
            key = self._status_key()
            loop = asyncio.get_running_loop()
            deadline = loop.time() + self.config.daemon.status_interval_s
            while (remaining := deadline - loop.time()) > 0.0:
                await asyncio.sleep(min(_STATUS_CHANGE_POLL_S, remaining))
                if self._status_key() != key:
                    break

    def _status_key(self) -> tuple[Any, ...]:
        """The status fields an operator acts on, cheaply: a change is written at once."""
        camera_up = self.frames.health().last_frame_age_s < self.config.camera.stall_timeout_s
        return (self.modes.mode, self.gimbal.health().up, self.fc.state, camera_up, self.fc.engaged)

    # --- observers ------------------------------------------------------------------------------

    def _notify(self, kind: str, payload: Any) -> None:
        for observer in self._observers:
            try:
                observer(kind, payload)
            except Exception:
                _LOGGER.exception("observer failed on %s", kind)

    def _event(self, kind: str, **fields: Any) -> None:
        if self._recorder is not None:
            self._recorder.event(kind, **fields)
        self._notify(kind, fields)


def _make_tracker(config: PbvsConfig) -> Any:
    from pbvs_companion.vision import tracker_from_config

    ids = [lm.marker_id for lm in config.site.landmarks if lm.marker_id is not None]
    return tracker_from_config(config.vision, config.camera.width_px, config.camera.height_px, ids or None)


def _signing_key(config: PbvsConfig) -> bytes | None:
    if config.fc.signing_key_file is None:
        return None
    from pbvs_companion.fc.codec import load_signing_key

    return load_signing_key(config.fc.signing_key_file)


__all__ = ["Daemon", "DaemonCounters", "intrinsics_from_config", "site_declination_rad"]


def _map_px(H: np.ndarray, pixel: tuple[float, float]) -> tuple[float, float]:
    q = H @ np.array([pixel[0], pixel[1], 1.0])
    return float(q[0] / q[2]), float(q[1] / q[2])
