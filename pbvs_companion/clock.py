"""The one host monotonic clock every sample is stamped with (docs/conventions.md, "Time").

On an aircraft it is ``time.monotonic_ns()``; the simulator's virtual-time loop
(:mod:`pbvs_companion.sim.clock`) installs its own here, so that everything in its process sees
one simulated time. Code never reads ``time.monotonic*`` for a sample time: it calls
:func:`monotonic_ns`.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

NS_PER_S = 1_000_000_000

_source: Callable[[], int] = time.monotonic_ns
_wall_source: Callable[[], int] = time.time_ns
_io_listener: Callable[[], None] | None = None


def monotonic_ns() -> int:
    """Nanoseconds on the host monotonic clock (or the simulator's clock while one is installed)."""
    return _source()


def wall_ns() -> int:
    """UTC nanoseconds since the Unix epoch: only for log stamps and the GPS week/WMM epoch."""
    return _wall_source()


def note_pty_write() -> None:
    """Bytes were just written to a pty (or serial port); a no-op on an aircraft.

    A pty hands written bytes to its other end on a kernel worker, a little later. The
    simulator's clock, which jumps over idle waits, must give them that moment before jumping.
    """
    if _io_listener is not None:
        _io_listener()


def install(source: Callable[[], int], io_listener: Callable[[], None] | None = None) -> None:
    """Make ``source`` the process's monotonic clock (the simulator does this, nothing else).

    The wall clock then advances with it, from the wall time at installation. ``io_listener`` is
    called by :func:`note_pty_write`.
    """
    global _source, _wall_source, _io_listener  # noqa: PLW0603 - one clock per process is the point
    wall_at_install_ns = time.time_ns() - source()
    _source = source
    _wall_source = lambda: wall_at_install_ns + source()  # noqa: E731
    _io_listener = io_listener


def uninstall() -> None:
    """Go back to the system clocks."""
    global _source, _wall_source, _io_listener  # noqa: PLW0603
    _source = time.monotonic_ns
    _wall_source = time.time_ns
    _io_listener = None


async def run_every(period_s: float, tick: Callable[[], None]) -> None:
    """Call ``tick`` every ``period_s`` on the event loop's clock, until cancelled.

    A loop that falls more than a period behind (a loaded machine) skips the missed ticks
    rather than bursting to catch up.
    """
    loop = asyncio.get_running_loop()
    next_t = loop.time()
    while True:
        next_t += period_s
        await asyncio.sleep(max(0.0, next_t - loop.time()))
        if next_t < loop.time() - period_s:
            next_t = loop.time()
        tick()
