"""A virtual-time asyncio event loop: real I/O, simulated time that skips idle waits.

Time is a work clock plus an offset; when the loop has nothing to do but wait for a timer, the
offset jumps to it, and while it has work time runs at the rate this process computes, so compute
latency stays honest. The work clock is the wall clock except while the host takes the CPU from
this process (its CPU time then runs slower than the wall): on a busy host the daemon is not
slower in simulated time than on an idle one. ``realtime=True`` is the wall clock and never
skips (docs/simulator.md, "Orchestration", Time).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import selectors
import time
from collections.abc import Callable, Iterator
from typing import Any

from pbvs_companion import clock

DEFAULT_GRACE_S = 0.003


class _SkippingSelector(selectors.DefaultSelector):
    """The default selector, except that an idle timed wait becomes a jump of the virtual clock."""

    def __init__(self, loop_clock: VirtualClock) -> None:
        super().__init__()
        self._clock = loop_clock

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        if self._clock.realtime or timeout == 0:
            return super().select(timeout)
        events = super().select(0)
        if events:
            self._clock.pty_bytes_in_flight = False
            return events
        deadlines = self._clock.deadlines_ns
        if self._clock.executor_jobs > 0 or (timeout is None and not deadlines):
            # Someone is computing for us, or nothing is scheduled: wait for real; with the
            # clock held once the world is late with a result due (a render starved of CPU).
            if deadlines and min(deadlines) <= self._clock.monotonic_ns():
                return self._held_select(timeout)
            return self._real_select(timeout)
        wait_s = math.inf if timeout is None else timeout
        if self._clock.pty_bytes_in_flight:
            # Bytes written to a pty reach its other end on a kernel worker: give them a moment
            # before jumping, until something arrives (an idle loop with nothing written since
            # jumps at once).
            start_ns = self._clock.monotonic_ns()
            events = super().select(min(wait_s, self._clock.grace_s))
            if events:
                self._clock.pty_bytes_in_flight = False
                return events
            wait_s = max(0.0, wait_s - (self._clock.monotonic_ns() - start_ns) * 1e-9)
        if deadlines:
            room_s = max(0.0, (min(deadlines) - self._clock.monotonic_ns()) * 1e-9)
            if room_s < wait_s:
                # Up to the instant a pending job's result is due, then wait for it with the
                # clock held (its completion is readable here and ends the wait): the world
                # running late is the simulator's cost, not the daemon's.
                self._clock.advance_s(room_s)
                return self._held_select(None if wait_s == math.inf else wait_s - room_s)
        self._clock.advance_s(wait_s)
        return []

    def _real_select(self, timeout: float | None) -> list[tuple[selectors.SelectorKey, int]]:
        """A real wait: at the work clock's rate while only this process's threads work for the
        loop (a thread starved by the host must not age the run), else (another process's job,
        or nothing scheduled) at the wall's. A thread job that blocks rather than computes (none
        does in the simulator: the detector computes) costs no simulated time."""
        wall0_ns, work0_ns = time.monotonic_ns(), self._clock.work_ns()
        events = super().select(timeout)
        jobs, thread_jobs = self._clock.executor_jobs, self._clock.thread_jobs
        if jobs > thread_jobs or (jobs == 0 and timeout is None):
            wall_ns, work_ns = time.monotonic_ns() - wall0_ns, self._clock.work_ns() - work0_ns
            self._clock.advance_s((wall_ns - work_ns) * 1e-9)
        return events

    def _held_select(self, timeout: float | None) -> list[tuple[selectors.SelectorKey, int]]:
        start_ns = self._clock.work_ns()
        events = super().select(timeout)
        self._clock.hold_ns(self._clock.work_ns() - start_ns)
        return events


class VirtualClock:
    """The work clock (:meth:`work_ns`) plus an offset that grows whenever the loop would idle.

    :meth:`frozen` stops it while the *simulated world* computes (rendering a frame, generating
    sensor samples): the world's cost is the simulator's, not the daemon's, and must not show up
    as latency or dropped frames. The daemon's own work is never frozen.
    """

    def __init__(self, *, realtime: bool = False, grace_s: float = DEFAULT_GRACE_S) -> None:
        self.realtime = realtime
        self._wall_ns = time.monotonic_ns()
        self._cpu_ns = time.process_time_ns()
        self._work_ns = self._wall_ns
        self.grace_s = grace_s
        self.offset_ns = 0
        self.executor_jobs = 0
        # Of those, the jobs on this process's threads (their CPU time is the work clock's); the
        # others (another process, no due time) are waited for at the wall's rate.
        self.thread_jobs = 0
        # Instants by which jobs done elsewhere (the render process) must be finished.
        self.deadlines_ns: list[int] = []
        self.pty_bytes_in_flight = False
        self._frozen_at: int | None = None
        self._freeze_depth = 0

    def work_ns(self) -> int:
        """The wall clock's time, less what the host ran other processes on this one's CPU.

        Over each interval between two readings it moves by the lesser of the wall's and this
        process's CPU time (all its threads: the daemon's vision pool counts), so threads in
        parallel never run it faster than the wall. Real time: the wall clock itself."""
        wall_ns = time.monotonic_ns()
        if self.realtime:
            return wall_ns
        cpu_ns = time.process_time_ns()
        self._work_ns += max(0, min(wall_ns - self._wall_ns, cpu_ns - self._cpu_ns))
        self._wall_ns, self._cpu_ns = wall_ns, cpu_ns
        return self._work_ns

    def monotonic_ns(self) -> int:
        frozen_at = self._frozen_at
        if frozen_at is not None:
            return frozen_at
        return self.work_ns() + self.offset_ns

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        """Hold simulated time still for the duration of the block (no-op in real time)."""
        if self.realtime:
            yield
            return
        if self._freeze_depth == 0:
            start_work = self.work_ns()
            self._frozen_at = start_work + self.offset_ns
        self._freeze_depth += 1
        try:
            yield
        finally:
            self._freeze_depth -= 1
            if self._freeze_depth == 0:
                self.offset_ns -= self.work_ns() - start_work
                self._frozen_at = None

    def hold_ns(self, spent_work_ns: int) -> None:
        """Take back ``spent_work_ns`` of :meth:`work_ns` that passed while the world was being waited for."""
        self.offset_ns -= spent_work_ns

    def advance_s(self, seconds: float) -> None:
        if seconds > 0.0:
            self.offset_ns += int(seconds * 1e9)


class VirtualTimeEventLoop(asyncio.SelectorEventLoop):
    """An event loop on a :class:`VirtualClock`; also installs that clock as pbvs_companion.clock."""

    def __init__(self, virtual_clock: VirtualClock | None = None) -> None:
        self.virtual_clock = virtual_clock or VirtualClock()
        super().__init__(selector=_SkippingSelector(self.virtual_clock))
        clock.install(self.virtual_clock.monotonic_ns, self._note_pty_write)

    def time(self) -> float:
        return self.virtual_clock.monotonic_ns() * 1e-9

    def _note_pty_write(self) -> None:
        self.virtual_clock.pty_bytes_in_flight = True

    def run_in_executor(self, executor: Any, func: Callable[..., Any], *args: Any) -> asyncio.Future[Any]:
        # An executor job is work being done for the loop: time must not skip past it.
        future = super().run_in_executor(executor, func, *args)
        vclock = self.virtual_clock
        vclock.executor_jobs += 1
        vclock.thread_jobs += 1

        def _done(_: asyncio.Future[Any]) -> None:
            vclock.executor_jobs -= 1
            vclock.thread_jobs -= 1

        future.add_done_callback(_done)
        return future

    def track_external_job(self, future: asyncio.Future[Any], needed_at_ns: int | None = None) -> None:
        """Work done for the loop elsewhere (the render process) until ``future`` is done.

        ``needed_at_ns`` None: no skipping meanwhile (like an executor job). Otherwise idle time
        may be skipped up to ``needed_at_ns`` and not past it: the world computing ahead of
        when its result is due costs the daemon nothing, as a camera's sensor costs it nothing.
        """
        vclock = self.virtual_clock
        if needed_at_ns is None:
            vclock.executor_jobs += 1

            def _done(_: asyncio.Future[Any]) -> None:
                vclock.executor_jobs -= 1

        else:
            deadline = needed_at_ns
            vclock.deadlines_ns.append(deadline)

            def _done(_: asyncio.Future[Any]) -> None:
                vclock.deadlines_ns.remove(deadline)

        future.add_done_callback(_done)

    def close(self) -> None:
        super().close()
        clock.uninstall()


def run(main: Any, *, realtime: bool = False, grace_s: float = DEFAULT_GRACE_S) -> Any:
    """``asyncio.run`` on a virtual-time loop."""
    vclock = VirtualClock(realtime=realtime, grace_s=grace_s)
    with asyncio.Runner(loop_factory=lambda: VirtualTimeEventLoop(vclock)) as runner:
        return runner.run(main)
