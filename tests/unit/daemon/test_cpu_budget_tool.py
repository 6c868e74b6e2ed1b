"""tools/cpu_budget.py's config writing and per-frame figures, and the stage profile it reads
(daemon/stages.py); the tool itself is a benchmark (docs/performance.md), run by hand."""

from __future__ import annotations

import asyncio
import importlib.util
import json
import sys
import time
import tomllib
from pathlib import Path

import pytest

from pbvs_companion.daemon import stages

_ROOT = Path(__file__).resolve().parents[3]
_spec = importlib.util.spec_from_file_location("cpu_budget", _ROOT / "tools" / "cpu_budget.py")
assert _spec is not None
assert _spec.loader is not None
cpu_budget = importlib.util.module_from_spec(_spec)
sys.modules.setdefault("cpu_budget", cpu_budget)
_spec.loader.exec_module(cpu_budget)


def test_the_shipped_config_is_written_back_whole_with_the_overrides(tmp_path):
    shipped = tomllib.loads((_ROOT / "config" / "pbvs.toml").read_text())
    out = cpu_budget.write_config(
        _ROOT / "config" / "pbvs.toml",
        tmp_path / "pbvs.toml",
        {"camera.source": "/tmp/clip.mp4"},
        [cpu_budget.parse_set("camera.process_every_n=2")],
    )
    written = tomllib.loads(out.read_text())
    assert written["camera"]["source"] == "/tmp/clip.mp4"
    assert written["camera"]["process_every_n"] == 2
    shipped["camera"].update(source="/tmp/clip.mp4", process_every_n=2)
    assert written == shipped


def test_each_frame_is_its_own_stages_plus_its_share_of_the_rest():
    ms = 1_000_000
    t0, t1 = 1_000 * ms, 2_000 * ms
    frames = []
    for seq, detect_ms in ((1, 4), (2, 6)):
        for stage, cpu_ms in (("decode", 2), ("colour", 1), ("predict", 1), ("detect", detect_ms), ("estimation", 2)):
            frames.append((stage, seq, t0 + seq * 100 * ms, cpu_ms * ms))
    frames.append(("skipped", -1, t0 + 300 * ms, 2 * ms))
    frames.append(("detect", 9, t0 - ms, 50 * ms))  # before the window: not counted
    profile = {
        "threads": {"11": "MainThread", "12": "vision_0"},
        "frames": frames,
        "modes": [(1, t0 + 110 * ms, "TRACK"), (2, t0 + 210 * ms, "TRACK")],
        "imu": [(t0 + 50 * ms, 3 * ms, ms), (t0 + 60 * ms, 1 * ms, ms)],
        "periodic": [("status", t0 + 500 * ms, ms)],
    }
    tick_ms = 1000 / cpu_budget.CLK_TCK
    # The whole process: 60 ms of CPU in the window (MainThread 40, vision 10, FFmpeg 10).
    ticks0 = {11: ("python", 0), 12: ("python", 0), 13: ("av:h264:df0", 0)}
    ticks1 = {
        11: ("python", round(40 / tick_ms)),
        12: ("python", round(10 / tick_ms)),
        13: ("av:h264:df0", round(10 / tick_ms)),
    }
    raw = {
        "window_ns": (t0, t1),
        "ticks": (ticks0, ticks1),
        "runqueue": ({11: 100 * ms, 12: 0}, {11: 350 * ms, 12: 10 * ms}),
        "profile": profile,
        "status": {},
        "load": ((1.0,) * 3,) * 2,
    }
    row = cpu_budget.summarise(raw, "TRACK")
    assert row["frames"] == 2
    # The 1 s window: the loop thread waited 250 ms for a CPU, the vision thread 10 ms.
    assert row["threads_runqueue_wait_ms_per_s"] == {"MainThread": 250.0, "vision": 10.0}
    assert row["skipped"] == 1
    assert row["stages_ms"]["detect"]["p50"] == pytest.approx(5.0)
    # 60 - 10 (decoder) - 24 (stage samples) - 2 (IMU) = 24 ms of the rest over 2 frames, + IMU 1 ms a frame.
    share = row["imu_and_rest_ms_per_frame"]
    assert share == pytest.approx(13.0, abs=0.2)
    assert row["frame_excl_decode_ms"]["mean"] == pytest.approx(9.0 + share, abs=0.01)
    # Decode: its own 2 ms, the decoder's threads and the skipped grab over the frames: (10 + 2) / 2.
    assert row["decode_ms_per_frame"] == pytest.approx(8.0, abs=0.2)
    assert row["imu"]["latency_ms"]["p99"] == pytest.approx(3.0, abs=0.03)
    assert set(row["threads_ms_per_frame"]) == {"MainThread", "vision", "av:h264:df"}
    assert row["process_ms_per_frame"] == pytest.approx(30.0, abs=0.2)
    # At the camera's 30 fps the 13 ms a frame of per-second work (2 frames in 1 s) is 26/30 ms a frame.
    at_30 = row["at_nominal_fps"]["frame_excl_decode_ms"]["mean"]
    assert at_30 == pytest.approx(9.0 + 26.0 / 30.0, abs=0.02)


def test_the_stage_profile_records_a_stage_and_dumps_it(tmp_path, monkeypatch):
    profile = stages.StageProfile(tmp_path / "profile.json")
    monkeypatch.setattr(stages, "PROFILE", profile)

    def busy(n):
        deadline = time.thread_time_ns() + 2_000_000
        while time.thread_time_ns() < deadline:
            pass
        return n + 1

    assert stages.timed_in_thread("detect", 7, busy)(1) == 2
    profile.dump()
    document = json.loads((tmp_path / "profile.json").read_text())
    [(stage, seq, _, cpu_ns)] = document["frames"]
    assert (stage, seq) == ("detect", 7)
    assert cpu_ns >= 2_000_000


def test_profiling_off_the_hook_is_the_function_itself(monkeypatch):
    monkeypatch.setattr(stages, "PROFILE", None)
    assert stages.timed_in_thread("detect", 1, len) is len
    assert stages.thread_cpu_ns() == 0


def test_the_loop_callbacks_are_cut_to_the_whole_seconds_of_the_window():
    s = 1_000_000_000
    callbacks = {
        "9 task servo: Daemon._supervise": [100, 9 * 10**6],  # before the window
        "10 task servo: Daemon._supervise": [100, 4 * 10**6],
        "11 task servo: Daemon._supervise": [100, 6 * 10**6],
        "11 SerialTransport._read_ready": [60, 2 * 10**6],
        "12 SerialTransport._read_ready": [60, 50 * 10**6],  # the window ends inside second 12
    }
    out = cpu_budget.loop_callbacks(callbacks, 10 * s, 12 * s + s // 2)
    assert out["seconds"] == 2
    assert out["cpu_ms"] == pytest.approx(6.0)
    assert list(out["top"]) == ["task servo: Daemon._supervise", "SerialTransport._read_ready"]
    assert out["top"]["task servo: Daemon._supervise"] == {"calls": 100.0, "cpu_ms": 5.0}


async def test_the_event_loop_profile_names_tasks_and_callbacks(tmp_path):
    profile = stages.StageProfile(tmp_path / "p.json")
    stages.profile_event_loop(profile)
    try:

        async def worker() -> None:
            await asyncio.sleep(0)

        await asyncio.create_task(worker(), name="w")
        asyncio.get_running_loop().call_soon(sorted, [3, 1])
        await asyncio.sleep(0)
    finally:
        stages.profile_event_loop(None)
    names = {key.partition(" ")[2] for key in profile.callbacks}
    assert "task w: test_the_event_loop_profile_names_tasks_and_callbacks.<locals>.worker" in names
    assert "sorted" in names
    assert all(calls >= 1 and cpu_ns >= 0 for calls, cpu_ns in profile.callbacks.values())


def test_loop_stalls_in_the_window_worst_first():
    ms = 1_000_000
    stalls = [
        (500 * ms, 9 * ms, ms, "before"),
        (1_100 * ms, 6 * ms, 5 * ms, "task camera: Daemon._supervise"),
        (1_200 * ms, 40 * ms, 2 * ms, "SerialTransport._read_ready"),
        (2_500 * ms, 90 * ms, ms, "after"),
    ]
    out = cpu_budget.loop_stalls(stalls, 1_000 * ms, 2_000 * ms)
    assert out["n"] == 2
    assert out["wall_ms"] == pytest.approx(46.0)
    assert [s["name"] for s in out["worst"]] == ["SerialTransport._read_ready", "task camera: Daemon._supervise"]
    assert out["worst"][0] == {"wall_ms": 40.0, "cpu_ms": 2.0, "name": "SerialTransport._read_ready"}
