"""The operator's side of the daemon: GCS telemetry and commands (fc/telemetry.py, fc/commands.py)
and the web page (ui/server.py), fed from what the daemon already keeps (docs/operator.md).

Nothing here stands in the way of the IMU or FC tasks: the state is a few reads, the map keeps
bounded tracks, and the camera image is encoded in the web server's worker thread.
"""

from __future__ import annotations

import asyncio
import collections
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pbvs_companion import clock
from pbvs_companion.clock import NS_PER_S
from pbvs_companion.daemon.frames import Frame
from pbvs_companion.errors import ConfigError
from pbvs_companion.fc import encoders as enc
from pbvs_companion.fc.commands import Action, OperatorCommands
from pbvs_companion.fc.telemetry import Telemetry, companion_state
from pbvs_companion.files import FileError, read_text_bounded
from pbvs_companion.messages import Detection, GnssReport, PositionEstimate

if TYPE_CHECKING:
    from pbvs_companion.config import PbvsConfig
    from pbvs_companion.daemon.app import Daemon
    from pbvs_companion.ui.server import WebUi
    from pbvs_companion.ui.video import GcsVideo

log = logging.getLogger("pbvs_companion.operator")

TICK_S = 0.1
IMAGE_MAX_WIDTH_PX = 640
# The error ellipse's inset: a circle of this radius stands for this many metres.
ELLIPSE_INSET_PX = 36
ELLIPSE_SCALE_M = 5.0
_MIN_TOKEN_CHARS = 16


class RecentLog(logging.Handler):
    """The newest log lines of the project's loggers (the FC's STATUSTEXT among them), for the page."""

    def __init__(self, size: int) -> None:
        super().__init__(logging.INFO)
        self.lines: collections.deque[str] = collections.deque(maxlen=size)
        self.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s", "%H:%M:%S"))

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append(self.format(record)[:300])
        except Exception:  # a log line the formatter cannot take must not break logging
            self.handleError(record)


def load_token(path: Path) -> str:
    """The page's token from ``ui.token_file`` (owner-readable only, 16 characters at least)."""
    try:
        if path.stat().st_mode & 0o077:
            raise ConfigError([("ui.token_file", f"{path} is readable by group/others (chmod 600 it)")])
        token = read_text_bounded(path, 4096).strip()
    except OSError as exc:
        raise ConfigError([("ui.token_file", f"cannot read {path}: {exc.strerror or exc}")]) from None
    except FileError as exc:
        raise ConfigError([("ui.token_file", f"cannot read {path}: {exc.reason}")]) from None
    if len(token) < _MIN_TOKEN_CHARS or not token.isprintable():
        raise ConfigError([("ui.token_file", f"the token must be {_MIN_TOKEN_CHARS}+ printable characters")])
    return token


def ui_token(config: PbvsConfig) -> str | None:
    """The page's token where the page is served and a token file named (ConfigError if unusable)."""
    ui = config.ui
    return load_token(ui.token_file) if ui.listen and ui.token_file is not None else None


@dataclass(frozen=True, slots=True)
class Overlay:
    """What the annotated view tells besides the landmark: the mode, who positions the FC, the fix."""

    mode: str
    engaged: bool
    lock: bool
    horiz_accuracy_m: float
    cov_ne_m2: tuple[float, float, float, float] | None  # the PBVS fix's, north-east


def overlay_now(daemon: Daemon) -> Overlay:
    """The overlay from what the daemon keeps: a few reads, for the daemon's loop."""
    fc = daemon.fc
    companion = companion_state(fc, daemon.modes.mode.name, clock.monotonic_ns())
    est = fc.output.estimate
    return Overlay(companion.mode, fc.engaged, companion.lock, companion.horiz_accuracy_m, est and est.cov_ne_m2)


def annotate(
    gray: Any,
    detection: Detection | None,
    predicted_px: tuple[float, float] | None,
    overlay: Overlay | None,
    size_px: tuple[int, int],
) -> Any:
    """The frame scaled to ``size_px`` (width, height) in BGR, the detection (green box and cross),
    the predicted landmark (orange circle), the state line and the fix's 2-sigma error ellipse
    (top right, the circle is ELLIPSE_SCALE_M) drawn on it: the page's image and the GCS's stream."""
    import cv2
    import numpy as np

    width, height = size_px
    sx, sy = width / gray.shape[1], height / gray.shape[0]
    small = (
        gray
        if (width, height) == (gray.shape[1], gray.shape[0])
        else cv2.resize(gray, size_px, interpolation=cv2.INTER_AREA)
    )
    image = cv2.cvtColor(small, cv2.COLOR_GRAY2BGR)
    if detection is not None:
        corners = np.array(detection.corners_px, dtype=np.float64) * (sx, sy) if detection.corners_px else None
        if corners is not None and len(corners) >= 3:
            cv2.polylines(image, [corners.round().astype(np.int32)], True, (0, 220, 0), 2)
        u, v = detection.center_px
        cv2.drawMarker(image, (round(u * sx), round(v * sy)), (0, 220, 0), cv2.MARKER_CROSS, 16, 2)
    if predicted_px is not None:
        cv2.circle(image, (round(predicted_px[0] * sx), round(predicted_px[1] * sy)), 14, (0, 140, 255), 2)
    if overlay is not None:
        _draw_overlay(image, overlay)
    return image


def _draw_overlay(image: Any, overlay: Overlay) -> None:
    import cv2
    import numpy as np

    source = "PBVS" if overlay.engaged else "GNSS"
    accuracy = f"{overlay.horiz_accuracy_m:.1f} m" if math.isfinite(overlay.horiz_accuracy_m) else "-"
    text = f"{overlay.mode} {source} {'lock' if overlay.lock else 'no lock'} {accuracy}"
    cv2.rectangle(image, (0, 0), (min(image.shape[1], 8 + 9 * len(text)), 20), (0, 0, 0), -1)
    cv2.putText(image, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    radius = ELLIPSE_INSET_PX
    centre = (image.shape[1] - radius - 6, radius + 26)
    cv2.circle(image, centre, radius, (200, 200, 200), 1)
    cv2.putText(image, f"{ELLIPSE_SCALE_M:g} m", (centre[0] - radius, centre[1] + radius + 12),
                cv2.FONT_HERSHEY_SIMPLEX, 0.35, (200, 200, 200), 1, cv2.LINE_AA)  # fmt: skip
    if overlay.cov_ne_m2 is None or not all(math.isfinite(c) for c in overlay.cov_ne_m2):
        return
    cov = np.array(overlay.cov_ne_m2, dtype=np.float64).reshape(2, 2)
    values, vectors = np.linalg.eigh(0.5 * (cov + cov.T))
    axes = [min(2.0 * math.sqrt(max(v, 0.0)) / ELLIPSE_SCALE_M * radius, 4.0 * radius) for v in values]
    # North up, east right: the major axis (east, north) is at atan2(-north, east) in image degrees.
    north, east = vectors[:, 1]
    angle_deg = math.degrees(math.atan2(-north, east))
    axes_px = (max(1, round(axes[1])), max(1, round(axes[0])))
    cv2.ellipse(image, centre, axes_px, angle_deg, 0, 360, (0, 140, 255), 2)


def draw_image(
    gray: Any, detection: Detection | None, predicted_px: tuple[float, float] | None, overlay: Overlay | None = None
) -> bytes | None:
    """:func:`annotate` at most IMAGE_MAX_WIDTH_PX wide, as JPEG; for the worker thread (OpenCV
    releases the GIL)."""
    import cv2

    scale = min(1.0, IMAGE_MAX_WIDTH_PX / gray.shape[1])
    size = (round(gray.shape[1] * scale), round(gray.shape[0] * scale))
    ok, jpeg = cv2.imencode(
        ".jpg", annotate(gray, detection, predicted_px, overlay, size), [cv2.IMWRITE_JPEG_QUALITY, 70]
    )
    return jpeg.tobytes() if ok else None


class OperatorSide:
    """Built by the daemon; :meth:`run` is its task ``operator`` (telemetry ticks, the web server)."""

    def __init__(self, daemon: Daemon) -> None:
        self._daemon = daemon
        config = daemon.config
        fc = daemon.fc
        self.commands = OperatorCommands(fc, config.fc.operator.command_sysids)
        fc.command_handler = self.commands.on_command
        self.telemetry = Telemetry(
            fc, lambda: daemon.modes.mode.name, config.fc.operator.telemetry_rate_hz, lambda: self.commands.override
        )
        ui = config.ui
        self.record_dir: Path | None = config.daemon.record_dir
        self._pbvs_track: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=ui.track_points)
        self._gnss_track: collections.deque[tuple[float, float, float]] = collections.deque(maxlen=ui.track_points)
        self._frame: tuple[Frame, Detection | None, tuple[float, float] | None, Overlay] | None = None
        self._frame_taken_seq = -1
        self.recent = RecentLog(ui.log_lines)
        self.ui: WebUi | None = None
        self.video: GcsVideo | None = None
        self._token = ui_token(config)
        self._boot_ns = clock.monotonic_ns()

    # ----------------------------------------------------------------- inputs from the daemon
    def on_event(self, event: object) -> None:
        """The daemon's observer: the PBVS and GNSS tracks for the map (at most 5 points a second)."""
        if isinstance(event, PositionEstimate):
            self._add_point(self._pbvs_track, event.t_ns, event.lat_deg, event.lon_deg)
        elif isinstance(event, GnssReport) and event.fix_type >= enc.GPS_FIX_TYPE_3D:
            self._add_point(self._gnss_track, event.t_ns, event.lat_deg, event.lon_deg)

    @staticmethod
    def _add_point(track: collections.deque[tuple[float, float, float]], t_ns: int, lat: float, lon: float) -> None:
        t_s = t_ns / NS_PER_S
        if math.isfinite(lat) and math.isfinite(lon) and (not track or t_s - track[-1][0] >= 0.2):
            track.append((t_s, lat, lon))

    def on_frame(self, frame: Frame, detections: tuple[Detection, ...]) -> None:
        """The newest frame and its detection, kept (not copied) only while a page or the GCS's
        stream watches; the stream takes it from its newest-frame slot in its own thread."""
        watched = self.ui is not None and self.ui.clients
        if not watched and self.video is None:
            return
        predicted = None if detections else self._daemon._expected_landmark_px(frame.t_exposure_ns)
        self._frame = (frame, detections[0] if detections else None, predicted, overlay_now(self._daemon))
        if self.video is not None:
            self.video.offer(self._frame)

    # ----------------------------------------------------------------- what the GCS and page see
    def state(self) -> dict[str, Any]:
        daemon, fc = self._daemon, self._daemon.fc
        companion = companion_state(fc, daemon.modes.mode.name, clock.monotonic_ns())
        shadow = fc.shadow.summary()
        gnss = fc.gnss
        last_pbvs = self._pbvs_track[-1] if self._pbvs_track else None
        last_gnss = self._gnss_track[-1] if self._gnss_track else None
        return {
            "t_unix_s": clock.wall_ns() / NS_PER_S,
            "mode": companion.mode,
            "health": self.telemetry.health.name,
            "lock": companion.lock,
            "engaged": fc.engaged,
            "handover": fc.output.handover.state.value,
            "override": self.commands.override.name.lower(),
            "links": {
                "fc": fc.state.value,
                "gimbal": "up" if daemon.gimbal.health().up else "down",
                "camera": daemon.frames.health().state.value,
            },
            "horiz_accuracy_m": companion.horiz_accuracy_m,
            "fix_age_s": companion.fix_age_s,
            "fc_output_held": fc.output.held,
            "gnss": None if gnss is None else {"fix_type": gnss.fix_type, "hdop": gnss.hdop, "h_acc_m": gnss.h_acc_m},
            "shadow": {"count": shadow.count, "rms_m": shadow.rms_m, "p95_m": shadow.p95_m, "mean_m": shadow.mean_m},
            "pbvs_point": last_pbvs,
            "gnss_point": last_gnss,
            "commands": [
                {"action": c.action, "source": c.source, "accepted": c.accepted, "text": c.text}
                for c in list(self.commands.history)[-5:]
            ],
            "log": list(self.recent.lines),
        }

    def site(self) -> dict[str, Any]:
        config = self._daemon.config
        k = self._daemon.intrinsics
        return {
            "landmarks": [
                {"lat_deg": lm.lat_deg, "lon_deg": lm.lon_deg, "alt_m": lm.alt_m, "marker_id": lm.marker_id}
                for lm in config.site.all_landmarks
            ],
            "calibration": {
                "fx_px": k.fx_px,
                "fy_px": k.fy_px,
                "cx_px": k.cx_px,
                "cy_px": k.cy_px,
                "distortion": list(k.distortion),
                "image_px": [config.camera.width_px, config.camera.height_px],
            },
        }

    def track(self) -> dict[str, Any]:
        return {"pbvs": list(self._pbvs_track), "gnss": list(self._gnss_track)}

    def image_job(self) -> Callable[[], bytes | None] | None:
        taken = self._frame
        if taken is None or taken[0].seq == self._frame_taken_seq:
            return None
        self._frame_taken_seq = taken[0].seq
        frame, detection, predicted, overlay = taken
        return lambda: draw_image(frame.gray, detection, predicted, overlay)

    def execute(self, action: str, source: str) -> dict[str, Any]:
        """An action by name (the page's buttons): the very path of the MAVLink command."""
        try:
            chosen = Action[action.upper()]
        except KeyError:
            return {"accepted": False, "action": action[:40], "text": "unknown action", "refusal": "UNKNOWN_ACTION"}
        t0 = clock.monotonic_ns()
        outcome = self.commands.execute(chosen, source=source, t_ns=t0)
        return {
            "accepted": outcome.accepted,
            "action": outcome.action,
            "text": outcome.text,
            "refusal": outcome.refusal.name,
            "latency_ms": (clock.monotonic_ns() - t0) / 1e6,
        }

    # ----------------------------------------------------------------- the task
    async def run(self) -> None:
        """Telemetry every TICK_S, the web page while it runs; a page that cannot bind is logged, never fatal."""
        logging.getLogger("pbvs_companion").addHandler(self.recent)
        try:
            await self._start_ui()
            self._start_video()
            while True:
                self.telemetry.tick(clock.monotonic_ns(), self._boot_ns)
                await asyncio.sleep(TICK_S)
        finally:
            logging.getLogger("pbvs_companion").removeHandler(self.recent)
            if self.video is not None:
                video, self.video = self.video, None
                await asyncio.to_thread(video.stop)
            if self.ui is not None:
                ui, self.ui = self.ui, None
                await ui.stop()

    def _start_video(self) -> None:
        """The GCS's stream where ``ui.video.enabled`` and ffmpeg can encode it (else startup warned)."""
        config = self._daemon.config
        if not config.ui.video.enabled or self.video is not None:
            return
        from pbvs_companion.ui.video import GcsVideo, encoder_problem

        if encoder_problem() is not None:
            return  # said once at startup (daemon/startup.py's warnings)
        video = GcsVideo(config.ui.video, (config.camera.width_px, config.camera.height_px))
        video.start()
        self.video = video

    async def _start_ui(self) -> None:
        ui_config = self._daemon.config.ui
        if not ui_config.listen or self.ui is not None:
            return
        from pbvs_companion.ui.server import WebUi

        ui = WebUi(self, ui_config, token=self._token)
        try:
            await ui.start()
        except OSError as exc:
            log.error("operator page: cannot listen on %s: %s (the daemon runs without it)", ui_config.listen, exc)
            await ui.stop()
            return
        self.ui = ui
