"""A virtual-time asyncio event loop: real I/O, simulated time that skips idle waits.

Time is the wall clock plus an offset; when the loop has nothing to do but wait for a timer, the
offset jumps to it, and while it has work time runs at the wall rate, so compute latency stays
honest. ``realtime=True`` never skips (docs/simulator.md, "Orchestration", Time).
"""

from __future__ import annotations

import asyncio
import contextlib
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
        if self._clock.executor_jobs > 0 or timeout is None:
            # Someone is computing for us, or nothing is scheduled: wait for real.
            return super().select(timeout)
        if self._clock.pty_bytes_in_flight:
            # Bytes written to a pty reach its other end on a kernel worker: give them a moment
            # before jumping, until something arrives (an idle loop with nothing written since
            # jumps at once).
            grace = min(timeout, self._clock.grace_s)
            events = super().select(grace)
            if events:
                self._clock.pty_bytes_in_flight = False
                return events
        else:
            grace = 0.0
        skip_s = timeout - grace
        if self._clock.deadlines_ns:
            room_s = max(0.0, (min(self._clock.deadlines_ns) - self._clock.monotonic_ns()) * 1e-9)
            if room_s < skip_s:
                # Up to the instant a pending job's result is due, then wait for it with the
                # clock held (its completion is readable here and ends the wait): the world
                # running late is the simulator's cost, not the daemon's.
                self._clock.advance_s(room_s)
                start_real = time.monotonic_ns()
                events = super().select(skip_s - room_s)
                self._clock.hold_ns(time.monotonic_ns() - start_real)
                return events
        self._clock.advance_s(skip_s)
        return []


class VirtualClock:
    """Wall-clock monotonic time plus an offset that grows whenever the loop would idle.

    :meth:`frozen` stops it while the *simulated world* computes (rendering a frame, generating
    sensor samples): the world's cost is the simulator's, not the daemon's, and must not show up
    as latency or dropped frames. The daemon's own work is never frozen.
    """

    def __init__(self, *, realtime: bool = False, grace_s: float = DEFAULT_GRACE_S) -> None:
        self.realtime = realtime
        self.grace_s = grace_s
        self.offset_ns = 0
        self.executor_jobs = 0
        # Instants by which jobs done elsewhere (the render process) must be finished.
        self.deadlines_ns: list[int] = []
        self.pty_bytes_in_flight = False
        self._frozen_at: int | None = None
        self._freeze_depth = 0

    def monotonic_ns(self) -> int:
        frozen_at = self._frozen_at
        if frozen_at is not None:
            return frozen_at
        return time.monotonic_ns() + self.offset_ns

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        """Hold simulated time still for the duration of the block (no-op in real time)."""
        if self.realtime:
            yield
            return
        if self._freeze_depth == 0:
            start_real = time.monotonic_ns()
            self._frozen_at = start_real + self.offset_ns
        self._freeze_depth += 1
        try:
            yield
        finally:
            self._freeze_depth -= 1
            if self._freeze_depth == 0:
                spent = time.monotonic_ns() - start_real
                self.offset_ns -= spent
                self._frozen_at = None

    def hold_ns(self, spent_real_ns: int) -> None:
        """Take back ``spent_real_ns`` of wall time that passed while the world was being waited for."""
        self.offset_ns -= spent_real_ns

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
        self.track_external_job(future)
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
