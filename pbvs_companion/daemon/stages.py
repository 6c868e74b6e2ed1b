"""Per-stage CPU samples for ``tools/cpu_budget.py`` (docs/performance.md).

Off unless ``$PBVS_STAGE_PROFILE`` names a file when the daemon's process starts: then every
hook below appends one sample (the stage's thread CPU time, ``time.thread_time_ns``) and the
samples are written to that file as JSON at exit. Off, each hook is one ``PROFILE is None`` test.
"""

from __future__ import annotations

import asyncio
import atexit
import json
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

ENV = "PBVS_STAGE_PROFILE"
LOOP_STALL_NS = 5_000_000  # the IMU handling latency's target (docs/performance.md)
_T = TypeVar("_T")

# The stages of one frame, in the order a frame passes them (docs/performance.md).
FRAME_STAGES = ("decode", "colour", "predict", "detect", "estimation", "skipped")


class StageProfile:
    """Samples kept in lists (an append is atomic under the GIL, so every thread may add)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        # (stage, frame seq or -1, monotonic ns at the end, thread CPU ns)
        self.frames: list[tuple[str, int, int, int]] = []
        # (monotonic ns at the end of its handling, handled - sample.t_ns, thread CPU ns)
        self.imu: list[tuple[int, int, int]] = []
        # (what, monotonic ns, thread CPU ns): the status file, the recorder's flushes
        self.periodic: list[tuple[str, int, int]] = []
        # (frame seq, monotonic ns, mode name) of each frame the daemon processed
        self.modes: list[tuple[int, int, str]] = []
        # The event loop's callbacks by name: {"second name": [calls, thread CPU ns]}, one key per
        # monotonic second so that a window can be cut from them (profile_event_loop).
        self.callbacks: dict[str, list[int]] = {}
        # (monotonic ns at its end, wall ns, thread CPU ns, name) of each callback that held the
        # event loop for LOOP_STALL_NS or longer: what the IMU samples behind it waited for.
        self.loop_stalls: list[tuple[int, int, int, str]] = []
        self._threads: dict[int, str] = {}

    def frame(self, stage: str, seq: int, cpu_ns: int) -> None:
        self.frames.append((stage, seq, time.monotonic_ns(), cpu_ns))

    def note_thread(self) -> None:
        thread = threading.current_thread()
        if thread.native_id is not None:
            self._threads[thread.native_id] = thread.name

    def dump(self) -> None:
        for thread in threading.enumerate():
            if thread.native_id is not None:
                self._threads.setdefault(thread.native_id, thread.name)
        document: dict[str, Any] = {
            "pid": os.getpid(),
            "threads": {str(k): v for k, v in self._threads.items()},
            "frames": self.frames,
            "imu": self.imu,
            "periodic": self.periodic,
            "modes": self.modes,
            "callbacks": self.callbacks,
            "loop_stalls": self.loop_stalls,
        }
        tmp = self.path.with_name(self.path.name + ".tmp")
        tmp.write_text(json.dumps(document), encoding="utf-8")
        os.replace(tmp, self.path)


def callback_name(callback: Any) -> str:
    """What an event-loop callback is: a task's coroutine, or the method's class and name."""
    task = getattr(callback, "__self__", None)
    if isinstance(task, asyncio.Task):
        return f"task {task.get_name()}: {task.get_coro().__qualname__}"
    return getattr(callback, "__qualname__", None) or type(callback).__name__


_HANDLE_RUN = asyncio.events.Handle._run


def profile_event_loop(profile: StageProfile | None) -> None:
    """Every ``asyncio`` callback of this process timed in its thread's CPU, by name and second
    (None: untimed again)."""
    run = _HANDLE_RUN
    if profile is None:
        asyncio.events.Handle._run = run  # type: ignore[method-assign]
        return
    tally = profile.callbacks

    def timed_run(handle: asyncio.Handle) -> None:
        name = callback_name(handle._callback)
        wall0 = time.monotonic_ns()
        t0 = time.thread_time_ns()
        try:
            run(handle)
        finally:
            cpu_ns = time.thread_time_ns() - t0
            now = time.monotonic_ns()
            if now - wall0 >= LOOP_STALL_NS:
                profile.loop_stalls.append((now, now - wall0, cpu_ns, name))
            key = f"{now // 1_000_000_000} {name}"
            entry = tally.get(key)
            if entry is None:
                tally[key] = [1, cpu_ns]
            else:
                entry[0] += 1
                entry[1] += cpu_ns

    asyncio.events.Handle._run = timed_run  # type: ignore[method-assign]


def _from_env() -> StageProfile | None:
    target = os.environ.get(ENV)
    if not target:
        return None
    profile = StageProfile(Path(target))
    profile.note_thread()
    profile_event_loop(profile)
    atexit.register(profile.dump)
    return profile


PROFILE: StageProfile | None = _from_env()


def timed_in_thread(stage: str, seq: int, body: Callable[..., _T]) -> Callable[..., _T]:
    """``body`` itself, or (profiling) ``body`` recording its thread CPU as ``stage`` of frame ``seq``."""
    profile = PROFILE
    if profile is None:
        return body

    def run(*args: Any) -> _T:
        t0 = time.thread_time_ns()
        try:
            return body(*args)
        finally:
            profile.frame(stage, seq, time.thread_time_ns() - t0)
            profile.note_thread()

    return run


def thread_cpu_ns() -> int:
    """This thread's CPU time while profiling, else 0 (no system call)."""
    return time.thread_time_ns() if PROFILE is not None else 0
