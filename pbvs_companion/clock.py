"""The one host monotonic clock every sample is stamped with.

On an aircraft this is ``time.monotonic_ns()``. Inside the simulator the virtual-time event loop
(:mod:`pbvs_companion.sim.clock`) installs its own clock here, so that the daemon, the gimbal
emulator and the autopilot test peer, all running in one process, see the same simulated time
as asyncio's timers. Code never reads ``time.monotonic*`` or the wall clock for a sample time;
it calls :func:`monotonic_ns`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

_source: Callable[[], int] = time.monotonic_ns


def monotonic_ns() -> int:
    """Nanoseconds on the host monotonic clock (or the simulator's clock while one is installed)."""
    return _source()


def monotonic_s() -> float:
    """:func:`monotonic_ns` in seconds."""
    return _source() * 1e-9


def install(source: Callable[[], int]) -> None:
    """Make ``source`` the process's monotonic clock (the simulator does this, nothing else)."""
    global _source  # noqa: PLW0603 - one clock per process is the point
    _source = source


def uninstall() -> None:
    """Go back to ``time.monotonic_ns``."""
    install(time.monotonic_ns)
