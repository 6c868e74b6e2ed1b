"""GPS week/ms from the flight controller's clock, mapped monotonically onto host time (pure)."""

from __future__ import annotations

from collections import deque

GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00Z
GPS_LEAP_SECONDS = 18  # GPS - UTC since 2017-01-01
WEEK_MS = 604_800_000
# A jump in the FC's wall clock larger than this (e.g. GPS time acquired) restarts the mapping.
CLOCK_STEP_NS = 1_000_000_000
OFFSET_WINDOW = 16


def unix_ns_to_gps_week_ms(unix_ns: int, leap_s: int = GPS_LEAP_SECONDS) -> tuple[int, int]:
    """``(week, ms_of_week)`` of a UTC instant (GPS time = UTC + leap seconds, epoch 1980-01-06)."""
    gps_ms = (unix_ns // 1_000_000) - GPS_EPOCH_UNIX_S * 1000 + leap_s * 1000
    if gps_ms < 0:
        raise ValueError("instant before the GPS epoch")
    return gps_ms // WEEK_MS, gps_ms % WEEK_MS


class FcClock:
    """Maps host monotonic ns to the FC's UTC (from SYSTEM_TIME.time_unix_usec).

    Each SYSTEM_TIME gives ``offset >= unix - t_arrival`` (transport latency only delays arrival),
    so the best offset over a short window is the largest candidate. Mapped times never go
    backwards for increasing host times.
    """

    def __init__(self) -> None:
        self._candidates: deque[int] = deque(maxlen=OFFSET_WINDOW)
        self._offset_ns: int | None = None
        self._last_in_ns: int | None = None
        self._last_out_ns: int | None = None

    @property
    def valid(self) -> bool:
        return self._offset_ns is not None

    def observe(self, time_unix_usec: int, t_ns: int) -> None:
        """Feed one SYSTEM_TIME (time_unix_usec, 0 = FC has no UTC) received at host ``t_ns``."""
        if time_unix_usec <= 0:
            return
        candidate = time_unix_usec * 1000 - t_ns
        if self._offset_ns is not None and abs(candidate - self._offset_ns) > CLOCK_STEP_NS:
            self._candidates.clear()
            self._last_in_ns = self._last_out_ns = None
        self._candidates.append(candidate)
        self._offset_ns = max(self._candidates)

    def to_unix_ns(self, t_ns: int) -> int | None:
        """UTC ns at host time ``t_ns``, or None before the first SYSTEM_TIME with UTC."""
        if self._offset_ns is None:
            return None
        out = t_ns + self._offset_ns
        if self._last_in_ns is not None and self._last_out_ns is not None and t_ns >= self._last_in_ns:
            out = max(out, self._last_out_ns)
        if self._last_in_ns is None or t_ns >= self._last_in_ns:
            self._last_in_ns, self._last_out_ns = t_ns, out
        return out

    def gps_week_ms(self, t_ns: int) -> tuple[int, int]:
        """``(week, ms)`` at host time ``t_ns``; ``(0, 0)`` when the FC's UTC is unknown."""
        unix_ns = self.to_unix_ns(t_ns)
        if unix_ns is None or unix_ns < GPS_EPOCH_UNIX_S * 1_000_000_000:
            return 0, 0
        return unix_ns_to_gps_week_ms(unix_ns)
