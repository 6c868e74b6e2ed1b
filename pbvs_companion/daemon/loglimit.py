"""At most one log line per period for a fault that repeats on every sample."""

from __future__ import annotations

from pbvs_companion import clock

_NS = 1_000_000_000


class LogLimiter:
    """``ready()`` is True once per ``period_s`` (the first call included); it counts the rest."""

    def __init__(self, period_s: float = 60.0) -> None:
        self._period_ns = round(period_s * _NS)
        self._last_ns: int | None = None
        self.suppressed = 0

    def ready(self, now_ns: int | None = None) -> bool:
        now_ns = clock.monotonic_ns() if now_ns is None else now_ns
        if self._last_ns is not None and now_ns - self._last_ns < self._period_ns:
            self.suppressed += 1
            return False
        self._last_ns = now_ns
        return True

    def take_suppressed(self) -> int:
        """How many were held back since the last line, and start counting again."""
        n, self.suppressed = self.suppressed, 0
        return n
