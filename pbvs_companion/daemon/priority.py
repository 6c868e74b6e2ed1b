"""The worker threads' CPU priority under the event loop's (docs/performance.md).

The event loop handles the gimbal's 200 Hz IMU samples; the camera thread (with FFmpeg's decoder
threads, which inherit its niceness when it opens the stream) and the vision thread (with
OpenCV's pool, started by its first parallel call) do a frame's bulk work. On a two-core board
all of them are runnable at once for a few milliseconds of every frame, and an IMU sample then
waits for a core behind a decoder or the detector. Linux keeps a niceness per thread
(``setpriority(PRIO_PROCESS, tid)``): raised on the workers, the scheduler gives the loop its core
first, at no CPU cost; with cores to spare it changes nothing.
"""

from __future__ import annotations

import logging
import os
import threading

_LOGGER = logging.getLogger(__name__)
# The increment, set by the daemon before its worker threads start (set_worker_nice).
_WORKER_NICE = [0]


def set_worker_nice(increment: int) -> None:
    """How much nicer than the event loop the worker threads started from now on make themselves."""
    _WORKER_NICE[0] = increment


def lower_this_thread() -> int:
    """Raise the calling thread's niceness by the daemon's increment; returns the niceness it has.

    A thread starts with the niceness of the thread that started it (the event loop's); where the
    system cannot set it (not Linux, or a sandbox) the thread stays as it is.
    """
    tid = threading.get_native_id()
    increment = _WORKER_NICE[0]
    try:
        nice = os.getpriority(os.PRIO_PROCESS, tid)
        if increment > 0:
            os.setpriority(os.PRIO_PROCESS, tid, min(19, nice + increment))
            nice = os.getpriority(os.PRIO_PROCESS, tid)
    except (AttributeError, OSError) as exc:
        # The shipped systemd unit denies @resources (setpriority): asked for, say why it did nothing.
        _LOGGER.log(logging.WARNING if increment > 0 else logging.DEBUG, "worker thread priority unchanged: %s", exc)
        return 0
    return nice
