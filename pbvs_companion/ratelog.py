"""Journal logging that a peer's flood cannot flood: summaries of counted reasons, and each distinct
exception's traceback once.

The journal is for the operator: one line per second that says what was dropped and how often,
and one traceback per cause, tell more than thousands of identical lines (and cost no CPU the
IMU path needs).
"""

from __future__ import annotations

import logging
import traceback
from collections import Counter


class ReasonLog:
    """At most one warning per ``period_s`` summarising the reasons counted since the last one."""

    def __init__(self, logger: logging.Logger, what: str, period_s: float = 1.0) -> None:
        self._logger = logger
        self._what = what
        self._period_ns = int(period_s * 1e9)
        self._pending: Counter[str] = Counter()
        self._last_ns: int | None = None
        self.total = 0

    def add(self, reason: str, now_ns: int) -> None:
        self._pending[reason] += 1
        self.total += 1
        self.flush(now_ns)

    def flush(self, now_ns: int) -> None:
        if not self._pending or (self._last_ns is not None and now_ns - self._last_ns < self._period_ns):
            return
        detail = ", ".join(f"{reason}={n}" for reason, n in sorted(self._pending.items()))
        self._logger.warning(
            "%s: %d dropped (%s); %d in total", self._what, sum(self._pending.values()), detail, self.total
        )
        self._pending.clear()
        self._last_ns = now_ns


def _signature(context: str, exc: BaseException) -> tuple[str, ...]:
    frames = traceback.extract_tb(exc.__traceback__)
    where = f"{frames[-1].filename}:{frames[-1].lineno}" if frames else ""
    return (context, type(exc).__name__, str(exc), where)


class ExceptionLog:
    """Each distinct exception (context, type, message, raising line) is logged once with its
    traceback; repeats are counted and summarised at most once per ``period_s``."""

    def __init__(self, logger: logging.Logger, period_s: float = 10.0) -> None:
        self._logger = logger
        self._period_ns = int(period_s * 1e9)
        self._seen: set[tuple[str, ...]] = set()
        self._repeats: Counter[str] = Counter()
        self._last_summary_ns: int | None = None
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
        if self._last_summary_ns is None or now_ns - self._last_summary_ns >= self._period_ns:
            detail = "; ".join(f"{what} x{n}" for what, n in sorted(self._repeats.items()))
            self._logger.error("repeated failures (traceback logged once each): %s", detail)
            self._repeats.clear()
            self._last_summary_ns = now_ns
