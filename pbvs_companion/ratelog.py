"""Journal logging that a flood cannot flood: a line at most once per period, summaries of counted
reasons, and each distinct exception's traceback once (docs/faults.md)."""

from __future__ import annotations

import logging
import traceback
from collections import Counter

from pbvs_companion import clock


class LogLimiter:
    """``ready()`` is True for the first ``burst`` calls of each ``period_s`` window (the window
    opens at the first call after the last one closed); it counts the rest in ``suppressed``."""

    def __init__(self, period_s: float = 60.0, *, burst: int = 1) -> None:
        self._period_ns = round(period_s * 1e9)
        self._burst = burst
        self._window_ns: int | None = None
        self._in_window = 0
        self.suppressed = 0

    def ready(self, now_ns: int | None = None) -> bool:
        now_ns = clock.monotonic_ns() if now_ns is None else now_ns
        if self._window_ns is None or now_ns - self._window_ns >= self._period_ns:
            self._window_ns = now_ns
            self._in_window = 0
        if self._in_window >= self._burst:
            self.suppressed += 1
            return False
        self._in_window += 1
        return True

    def take_suppressed(self) -> int:
        """How many were held back since the last line, and start counting again."""
        n, self.suppressed = self.suppressed, 0
        return n


class ReasonLog:
    """At most one warning per ``period_s`` summarising the reasons counted since the last one."""

    def __init__(self, logger: logging.Logger, what: str, period_s: float = 1.0) -> None:
        self._logger = logger
        self._what = what
        self._limit = LogLimiter(period_s)
        self._pending: Counter[str] = Counter()
        self.total = 0

    def add(self, reason: str, now_ns: int) -> None:
        self._pending[reason] += 1
        self.total += 1
        self.flush(now_ns)

    def flush(self, now_ns: int) -> None:
        if not self._pending or not self._limit.ready(now_ns):
            return
        detail = ", ".join(f"{reason}={n}" for reason, n in sorted(self._pending.items()))
        self._logger.warning(
            "%s: %d dropped (%s); %d in total", self._what, sum(self._pending.values()), detail, self.total
        )
        self._pending.clear()


def _signature(context: str, exc: BaseException) -> tuple[str, ...]:
    frames = traceback.extract_tb(exc.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""
    return (context, type(exc).__name__, str(exc), where)


class ExceptionLog:
    """Each distinct exception (context, type, message, raising line) is logged once with its
    traceback; repeats are counted and summarised at most once per ``period_s``."""

    def __init__(self, logger: logging.Logger, period_s: float = 10.0) -> None:
        self._logger = logger
        self._summary_limit = LogLimiter(period_s)
        self._seen: set[tuple[str, ...]] = set()
        self._repeats: Counter[str] = Counter()
        self.total = 0

    def exception(self, context: str, exc: BaseException, now_ns: int) -> None:
        """Log ``exc`` raised in ``context`` (e.g. ``task servo``); call from an ``except`` block."""
        self.total += 1
        signature = _signature(context, exc)
        if signature not in self._seen and len(self._seen) < 1024:
            self._seen.add(signature)
            self._logger.error("%s failed: %s: %s", context, type(exc).__name__, exc, exc_info=exc)
            return
        self._repeats[f"{context}: {type(exc).__name__}: {exc}"] += 1
        if self._summary_limit.ready(now_ns):
            detail = "; ".join(f"{what} x{n}" for what, n in sorted(self._repeats.items()))
            self._logger.error("repeated failures (traceback logged once each): %s", detail)
            self._repeats.clear()
