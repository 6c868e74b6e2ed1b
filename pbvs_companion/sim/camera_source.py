"""The simulator's camera: a :class:`~pbvs_companion.daemon.frames.FrameSource` that renders frames.

Each exposure is rendered from the camera's true pose in the render worker
(:mod:`pbvs_companion.sim.render_process`), stamped like a driver-timestamped camera and handed
over after the exposure-to-arrival latency (docs/simulator.md, "Orchestration").
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from pbvs_companion import clock
from pbvs_companion.daemon.frames import Frame, FrameQueue, FrameSourceHealth
from pbvs_companion.daemon.sources.base import average_down
from pbvs_companion.reconnect import LinkState
from pbvs_companion.sim.render import RowBands, Scene, project_ned
from pbvs_companion.sim.render_process import RenderProcess
from pbvs_companion.vision.camera import PinholeCamera

# Longer smears than this only happen when the landmark's projection runs off to infinity.
_MAX_BLUR_PX = 400.0
# A frame handed over later than this after its arrival time counts in ``late_renders``.
_LATE_RENDER_NS = 1_000_000
# A worker with every slot out for this long has stopped answering: the run ends.
_RENDERER_SILENT_NS = 10_000_000_000
# A rolling shutter is rendered in bands of this many rows, each from its own pose: 36 bands on a
# 1080-row sensor, 0.56 ms apart at a 20 ms readout (about 2 px of jump between bands at the
# gimbal's worst jitter rates, under the 5 ms exposure's smear), at about 1.5 whole-frame renders.
ROLLING_SHUTTER_BAND_ROWS = 30

PoseFn = Callable[[int], tuple[NDArray[np.float64], NDArray[np.float64]]]
"""``t_ns -> (R_nc (3, 3), camera_pos_ned_m (3,))``: the camera's true pose at a host time."""


@dataclass(frozen=True, slots=True)
class SimCameraTruth:
    """What was rendered: for the report's vision statistics. ``center_px``: landmark 0's;
    ``visible``: any landmark whole in the image; ``blur_px``: the frame's smear."""

    seq: int
    t_exposure_ns: int
    t_arrival_ns: int
    center_px: tuple[float, float] | None
    visible: bool
    blur_px: float = 0.0


def smeared_point_ned(
    camera: PinholeCamera, pose: tuple[NDArray[np.float64], NDArray[np.float64]], landmarks_ned: NDArray[np.float64]
) -> NDArray[np.float64]:
    """The NED point whose image motion smears a frame taken from ``pose`` (R_nc, position): of
    ``landmarks_ned`` (shape (n, 3)) the one in the image nearest its centre, else the origin.

    Along a map, landmark 0 (the origin) is long out of view, and its projection runs off at a
    grazing angle as the camera turns: frames were smeared by hundreds of pixels, or not at all
    while it was behind, whatever the landmark in view did.
    """
    if len(landmarks_ned):
        uv, front = project_ned(camera, pose[0], pose[1], landmarks_ned)
        inside = (
            front & (uv[:, 0] >= 0) & (uv[:, 0] < camera.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height_px)
        )
        if inside.any():
            off = np.hypot(uv[:, 0] - camera.cx_px, uv[:, 1] - camera.cy_px)
            return np.asarray(landmarks_ned[int(np.argmin(np.where(inside, off, np.inf)))], dtype=np.float64)
    return np.zeros(3)


class SimCamera:
    """Renders ``scene`` from ``pose_at`` at ``frame_rate_hz``; a FrameSource for the daemon."""

    def __init__(
        self,
        scene: Scene,
        camera: PinholeCamera,
        pose_at: PoseFn,
        rng: np.random.Generator,
        *,
        frame_rate_hz: float,
        exposure_s: float,
        latency_mean_s: float,
        latency_jitter_s: float,
        noise_sigma: float,
        stamp_jitter_s: float = 0.0002,
        stamp_error_s: float = 0.0,
        queue_length: int = 2,
        truth_log: collections.deque[SimCameraTruth] | None = None,
        work_guard: Callable[[], contextlib.AbstractContextManager[None]] = contextlib.nullcontext,
        renderer: RenderProcess | None = None,
        rolling_shutter_s: float = 0.0,
        every_n: int = 1,
        working_size: tuple[int, int] | None = None,
    ) -> None:
        """``renderer``: a worker already started for ``scene`` and ``camera`` (the simulator starts
        it before its devices, see :meth:`start`); this camera closes it when it stops.
        ``stamp_error_s``: each frame's time is this much early, as a daemon whose configured
        latency is too long by as much would stamp it (the scenario's ``latency_error_ms``).
        ``rolling_shutter_s``: the readout, first row to last; the middle row is exposed at the stamp.
        ``every_n``, ``working_size``: the daemon's camera.process_every_n and camera.width_px x
        height_px, applied as a camera source applies them (docs/performance.md, the degrade
        ladder): only every n-th exposure is rendered, and a frame a whole multiple of the working
        size is averaged down to it (its truth in the working size's pixels)."""
        # Rendering is the world's cost, not the daemon's: the simulator freezes its clock for it.
        self._work_guard = work_guard
        self.scene = scene
        self.camera = camera
        # Flat landmarks on the ground plane (NED, metres from landmark 0): what smears a frame.
        ned = [(lm.north_m, lm.east_m, 0.0) for lm in scene.landmarks]
        self._landmarks_ned = np.array(ned, dtype=np.float64).reshape(-1, 3)
        self._pose_at = pose_at
        self._row_pose_at = pose_at  # the rolling shutter's: not the mid-exposure pose a tool may log
        self._rng = rng
        self._period_ns = round(1e9 / frame_rate_hz)
        self._exposure_ns = round(exposure_s * 1e9)
        self._readout_ns = round(rolling_shutter_s * 1e9)
        self._latency_mean_ns = round(latency_mean_s * 1e9)
        self._latency_jitter_ns = round(latency_jitter_s * 1e9)
        self._noise_sigma = noise_sigma
        self._stamp_jitter_ns = round(stamp_jitter_s * 1e9)
        self._stamp_error_ns = round(stamp_error_s * 1e9)
        self._queue_length = queue_length
        self._every_n = every_n
        self._working_size = working_size
        self.skipped = 0  # exposures never rendered (every_n)
        self._queue: FrameQueue | None = None
        self._task: asyncio.Task[None] | None = None
        self._renderer = renderer
        self._busy_since_ns: int | None = None
        self._deliveries: set[asyncio.Task[None]] = set()
        self._frames = 0
        self._last_frame_ns: int | None = None
        self._last_arrival_ns = 0
        self.truth_log = truth_log if truth_log is not None else collections.deque(maxlen=100_000)
        self.paused = False  # a stalled camera, for fault tests
        self.failing = False  # a camera whose reads fail (counted in health().errors), for fault tests
        self.errors = 0
        self.missed = 0
        self.late_renders = 0
        self.render_error: BaseException | None = None

    def set_daemon_camera(self, every_n: int, working_size: tuple[int, int]) -> None:
        """The daemon's camera.process_every_n and width_px x height_px (see ``__init__``); before :meth:`start`."""
        self._every_n = every_n
        self._working_size = None if working_size == (self.camera.width_px, self.camera.height_px) else working_size

    async def start(self) -> None:
        if self._task is not None:
            raise RuntimeError("sim-camera already started")
        self._queue = FrameQueue(self._queue_length)
        if self._renderer is None:
            # Starting the worker (imports, caches: a second, several on a loaded host) blocks the
            # loop; with the clock held that is free in virtual time, but in real time it stalls
            # every device on this loop, which is why the simulator starts it before them.
            self._renderer = RenderProcess(self.scene, self.camera)
            with self._work_guard():
                self._renderer.start()
        self._task = asyncio.create_task(self._run(), name="sim-camera")

    async def stop(self) -> None:
        tasks = [t for t in (self._task, *self._deliveries) if t is not None]
        self._task = None
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._deliveries.clear()
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    async def next_frame(self) -> Frame:
        assert self._queue is not None, "start() first"
        return await self._queue.get()

    def health(self) -> FrameSourceHealth:
        age = math.inf if self._last_frame_ns is None else (clock.monotonic_ns() - self._last_frame_ns) * 1e-9
        return FrameSourceHealth(
            state=LinkState.UP if self._task is not None else LinkState.STOPPED,
            connects=1 if self._task is not None else 0,
            disconnects=0,
            last_error=None,
            frames=self._frames,
            dropped=self._queue.dropped if self._queue is not None else 0,
            errors=self.errors,
            reopens=0,
            last_frame_age_s=age,
            width_px=self._working_size[0] if self._working_size is not None else self.camera.width_px,
            height_px=self._working_size[1] if self._working_size is not None else self.camera.height_px,
            timestamp_kind="driver",  # stamped like a V4L2 buffer: the exposure's middle plus jitter
        )

    def _landmark_px(
        self, pose: tuple[NDArray[np.float64], NDArray[np.float64]], point_ned: NDArray[np.float64]
    ) -> NDArray[np.float64] | None:
        uv, ok = project_ned(self.camera, pose[0], pose[1], point_ned[None, :])
        return uv[0] if bool(np.all(ok)) else None

    def _row_bands(self, t_middle_ns: int) -> RowBands:
        """Each band's pose at its middle row's instant (the readout centred on ``t_middle_ns``)."""
        h = self.camera.height_px
        bands = []
        for first in range(0, h, ROLLING_SHUTTER_BAND_ROWS):
            row = 0.5 * (first + min(first + ROLLING_SHUTTER_BAND_ROWS, h) - 1)
            t_ns = t_middle_ns + round(self._readout_ns * (row / max(h - 1, 1) - 0.5))
            R_nc, position = self._row_pose_at(t_ns)
            bands.append((first, np.asarray(R_nc), np.asarray(position)))
        return tuple(bands)

    async def _sleep_until(self, t_ns: int) -> None:
        await asyncio.sleep(max(0.0, (t_ns - clock.monotonic_ns()) * 1e-9))

    async def _run(self) -> None:
        seq = 0
        exposures = 0
        half_ns = self._exposure_ns // 2
        next_exposure_ns = clock.monotonic_ns() + self._period_ns
        while True:
            now_ns = clock.monotonic_ns()
            if next_exposure_ns - half_ns < now_ns:
                # The host was busy past an exposure: a camera does not wait for its reader, so
                # the exposures in between happened and were lost in the driver.
                missed = (now_ns - next_exposure_ns + half_ns) // self._period_ns + 1
                self.missed += int(missed)
                next_exposure_ns += int(missed) * self._period_ns
            t_exposure_ns = next_exposure_ns
            next_exposure_ns += self._period_ns
            exposures += 1
            if exposures % self._every_n:
                self.skipped += 1  # the daemon takes every n-th frame: the others are never rendered
                continue
            # The pose is sampled as it happens: at the start, middle and end of the exposure. The
            # middle is what is rendered; start to end gives the motion blur. Each is taken at its
            # own instant, not at the (possibly later) wake-up: the jitter is fast enough that a
            # few ms late would change the smear.
            await self._sleep_until(t_exposure_ns - half_ns)
            with self._work_guard():
                start_px = smeared = None
                if half_ns:
                    start_pose = self._pose_at(t_exposure_ns - half_ns)
                    smeared = smeared_point_ned(self.camera, start_pose, self._landmarks_ned)
                    start_px = self._landmark_px(start_pose, smeared)
            await self._sleep_until(t_exposure_ns)
            with self._work_guard():
                pose = self._pose_at(t_exposure_ns)
            await self._sleep_until(t_exposure_ns + max(half_ns, self._readout_ns // 2))
            if self.paused:
                continue
            if self.failing:
                self.errors += 1
                continue
            with self._work_guard():
                end_px = None
                if smeared is not None:
                    end_px = self._landmark_px(self._pose_at(t_exposure_ns + half_ns), smeared)
                blur = (0.0, 0.0)
                if start_px is not None and end_px is not None:
                    blur = (float(end_px[0] - start_px[0]), float(end_px[1] - start_px[1]))
                    length = math.hypot(*blur)
                    if length > _MAX_BLUR_PX:
                        # The landmark crossed the edge of the view (its projection runs away):
                        # the smear of the frame is bounded by the image itself.
                        blur = (blur[0] * _MAX_BLUR_PX / length, blur[1] * _MAX_BLUR_PX / length)
                noise_seed = int(self._rng.integers(2**63))
                row_bands = self._row_bands(t_exposure_ns) if self._readout_ns else None
            latency = self._latency_mean_ns + int(self._rng.normal() * self._latency_jitter_ns)
            # A camera delivers in order, and never before the exposure has ended.
            arrival_ns = max(t_exposure_ns + max(latency, half_ns), self._last_arrival_ns + 1_000_000)
            self._last_arrival_ns = arrival_ns
            stamp_ns = t_exposure_ns - self._stamp_error_ns + int(self._rng.normal() * self._stamp_jitter_ns)
            # Rendered in the background while the daemon works: the frame is needed only at its
            # arrival (60 ms after the exposure in paper-field; a render takes ~6-15 ms), so the
            # virtual clock may skip idle time up to then, and not past it while the render is out.
            assert self._renderer is not None
            if self._renderer.busy and self._renderer.error is None:
                # In real time (an external FC) a worker starved of CPU falls behind the camera;
                # a camera whose driver is behind loses exposures, it does not stop. Only a worker
                # silent for long is taken for dead (a dead one fails its renders at once).
                if self._busy_since_ns is None:
                    self._busy_since_ns = now_ns
                elif now_ns - self._busy_since_ns > _RENDERER_SILENT_NS:
                    self.render_error = RuntimeError(
                        f"the render worker has not answered for {_RENDERER_SILENT_NS / 1e9:.0f} s"
                    )
                    raise self.render_error
                self.missed += 1
                continue
            self._busy_since_ns = None
            render = self._renderer.render(
                pose[0],
                pose[1],
                noise_seed,
                blur_motion_px=blur,
                noise_sigma=self._noise_sigma,
                needed_at_ns=arrival_ns,
                row_bands=row_bands,
            )
            task = asyncio.create_task(
                self._deliver(seq, render, stamp_ns, t_exposure_ns, arrival_ns, math.hypot(*blur)),
                name=f"sim-frame-{seq}",
            )
            self._deliveries.add(task)
            task.add_done_callback(self._deliveries.discard)
            seq += 1

    async def _deliver(
        self, seq: int, render: asyncio.Future, stamp_ns: int, t_exposure_ns: int, arrival_ns: int, blur_px: float
    ) -> None:
        try:
            frame = await render
        except RuntimeError as exc:
            # The world is gone: the run cannot go on, and must not end as a quiet "no frames".
            self.render_error = exc
            raise
        if clock.monotonic_ns() > arrival_ns + _LATE_RENDER_NS:
            # The loop worked (at the wall rate) past the arrival while the render was still out.
            self.late_renders += 1
        await asyncio.sleep(max(0.0, (arrival_ns - clock.monotonic_ns()) * 1e-9))
        now = clock.monotonic_ns()
        gray, center_px = frame.gray, frame.center_px
        if self._working_size is not None and gray.shape[1] != self._working_size[0]:
            gray = average_down(gray, self._working_size)
            factor = frame.gray.shape[1] / gray.shape[1]
            if center_px is not None and factor != 1.0:
                # Pixel centres on whole coordinates: block j's centre is at j * f + (f - 1) / 2.
                center_px = tuple((c - (factor - 1.0) / 2.0) / factor for c in center_px)
        # In view: any landmark of the map whole in the image (the report's untracked frames by cause).
        visible = any(truth.visible for truth in frame.truths)
        self.truth_log.append(SimCameraTruth(seq, t_exposure_ns, now, center_px, visible, blur_px))
        self._frames += 1
        self._last_frame_ns = now
        assert self._queue is not None
        self._queue.put(Frame(seq, stamp_ns, now, gray))
