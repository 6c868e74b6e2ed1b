"""The simulator's render worker: the same frames as the renderer in-process, failures loud."""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
from collections.abc import Iterator

import numpy as np
import pytest

from pbvs_companion.sim.render import ChessboardLandmark, Scene, render_frame
from pbvs_companion.sim.render_process import RenderProcess
from pbvs_companion.sim.runner import SimOptions, run_simulation
from pbvs_companion.sim.scenario import load_scenario, with_overrides
from pbvs_companion.vision.camera import PinholeCamera

CAMERA = PinholeCamera.from_fov(640, 360, math.radians(50.0))
SCENE = Scene(landmarks=(ChessboardLandmark(9, 7, 0.1, 0.0, 0.0, 0.3),), ground_seed=7)


def _looking_at_origin(camera_pos_ned_m: np.ndarray) -> np.ndarray:
    forward = -camera_pos_ned_m / np.linalg.norm(camera_pos_ned_m)
    right = np.cross([0.0, 0.0, 1.0], forward)
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(forward, right), forward])


POSES = [np.array(p) for p in ([-5.0, -5.0, -5.0], [6.0, -10.0, -4.0], [-8.0, 9.0, -6.0], [0.5, 0.2, -8.0])]


@contextlib.contextmanager
def _started() -> Iterator[RenderProcess]:
    renderer = RenderProcess(SCENE, CAMERA)
    renderer.start()
    try:
        yield renderer
    finally:
        renderer.close()


def _plain_render(renderer: RenderProcess) -> asyncio.Future:
    """The first pose, no smear, no noise."""
    return renderer.render(_looking_at_origin(POSES[0]), POSES[0], 1, blur_motion_px=(0.0, 0.0), noise_sigma=0.0)


def test_frames_and_truth_are_the_in_process_renderers():
    async def main():
        with _started() as renderer:
            futures = [
                renderer.render(_looking_at_origin(p), p, 1000 + k, blur_motion_px=(3.0 * k, -2.0), noise_sigma=3.0)
                for k, p in enumerate(POSES)  # all in flight at once: replies matched to requests
            ]
            return await asyncio.gather(*futures)

    frames = asyncio.run(main())
    for k, (p, frame) in enumerate(zip(POSES, frames, strict=True)):
        expected = render_frame(
            SCENE,
            CAMERA,
            _looking_at_origin(p),
            p,
            np.random.default_rng(1000 + k),
            blur_motion_px=(3.0 * k, -2.0),
            noise_sigma=3.0,
        )
        np.testing.assert_array_equal(frame.gray, expected.gray)
        assert frame.truths == expected.truths
        assert frame.visible


def test_the_worker_runs_below_the_daemons_priority():
    async def main():
        with _started() as renderer:
            assert renderer._process is not None
            return os.getpriority(os.PRIO_PROCESS, renderer._process.pid)

    assert asyncio.run(main()) == min(os.getpriority(os.PRIO_PROCESS, 0) + 10, 19)  # 19: the floor


def test_a_real_time_worker_keeps_the_callers_priority():
    # Nothing waits for it in real time: a starved renderer would lose the camera's frames.
    async def main():
        renderer = RenderProcess(SCENE, CAMERA, nice=0)
        renderer.start()
        try:
            assert renderer._process is not None
            return os.getpriority(os.PRIO_PROCESS, renderer._process.pid)
        finally:
            renderer.close()

    assert asyncio.run(main()) == os.getpriority(os.PRIO_PROCESS, 0)


def test_a_worker_behind_in_real_time_loses_exposures_and_the_camera_goes_on():
    # Stopped for 1.5 s of a 5-s real-time run: every slot fills, later exposures are lost (as a
    # camera's driver loses them), and once it runs again frames flow; the run does not fail.
    async def stall_the_renderer(*, camera, **_):
        pid = camera._renderer._process.pid
        os.kill(pid, signal.SIGSTOP)
        asyncio.get_running_loop().call_later(1.5, os.kill, pid, signal.SIGCONT)
        return False

    scenario = with_overrides(load_scenario("paper-field"), duration_s=5.0, seed=1)
    result = run_simulation(SimOptions(scenario=scenario, realtime=True, hooks={"started": stall_the_renderer}))
    lost = result.report["simulator"]["exposures_lost"]
    assert lost >= 20, result.report["simulator"]  # 1.5 s at 30 fps, less the 8 slots
    # Frames again after the stall, to the end of the run. Not 60 of them: a real-time render on
    # a host shared with other tests falls behind and loses exposures of its own.
    late = result.trace.frame_t_s > 3.0
    assert late.sum() >= 10, result.trace.frame_t_s
    assert result.trace.frame_t_s.max() > 4.5, result.trace.frame_t_s


def test_a_failed_render_fails_its_frame_only():
    async def main():
        with _started() as renderer:
            below_ground = np.array([0.0, 0.0, 1.0])
            bad = renderer.render(np.eye(3), below_ground, 1, blur_motion_px=(0.0, 0.0), noise_sigma=0.0)
            with pytest.raises(RuntimeError, match="above the ground plane"):
                await bad
            return await _plain_render(renderer)

    assert asyncio.run(main()).gray.shape == (CAMERA.height_px, CAMERA.width_px)


def test_a_dead_worker_fails_what_is_pending_and_what_comes_after():
    async def main():
        with _started() as renderer:
            assert renderer._process is not None
            os.kill(renderer._process.pid, signal.SIGKILL)
            with pytest.raises(RuntimeError, match="render worker died"):
                await asyncio.wait_for(_plain_render(renderer), 10.0)
            with pytest.raises(RuntimeError, match="render worker died"):
                await _plain_render(renderer)
        return renderer

    renderer = asyncio.run(main())
    assert renderer._process is None
    assert renderer.ring_path is not None
    assert not os.path.exists(renderer.ring_path)


def test_a_simulation_whose_renderer_dies_stops_with_the_reason():
    async def kill_the_renderer(*, camera, **_):
        os.kill(camera._renderer._process.pid, signal.SIGKILL)
        return False  # the run goes on, and must notice

    scenario = with_overrides(load_scenario("paper-field"), duration_s=6.0, seed=1)
    with pytest.raises(RuntimeError, match=r"renderer failed.*render worker died"):
        run_simulation(SimOptions(scenario=scenario, hooks={"started": kill_the_renderer}))


def test_the_worker_is_started_before_any_device(monkeypatch):
    # Its start blocks the loop for a second or more: in real time, devices already running on
    # the loop would stall (the gimbal's IMU stream, the FC link) and the attitude start late.
    from pbvs_companion.sim.fc_peer import AutopilotPeer
    from pbvs_companion.sim.gimbal_emulator import GimbalEmulator

    order: list[str] = []

    def spy(name, original):
        def wrapped(self, *args, **kwargs):
            order.append(name)
            return original(self, *args, **kwargs)

        return wrapped

    monkeypatch.setattr(RenderProcess, "start", spy("renderer", RenderProcess.start))
    monkeypatch.setattr(GimbalEmulator, "start", spy("gimbal", GimbalEmulator.start))
    monkeypatch.setattr(AutopilotPeer, "start", spy("fc", AutopilotPeer.start))
    scenario = with_overrides(load_scenario("paper-field"), duration_s=1.0, seed=1)
    run_simulation(SimOptions(scenario=scenario))
    assert order[0] == "renderer", order
    assert order.count("renderer") == 1, order  # the camera uses the started worker, not one of its own
    assert {"gimbal", "fc"} <= set(order), order
