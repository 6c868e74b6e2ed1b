"""GPS week/ms from the flight controller's clock, mapped monotonically onto host time (pure)."""

from __future__ import annotations

from collections import deque

GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00Z
GPS_LEAP_SECONDS = 18  # GPS - UTC since 2017-01-01
WEEK_MS = 604_800_000
# A jump in the FC's wall clock larger than this (e.g. GPS time acquired) restarts the mapping,
# once JUMP_CONFIRM_SAMPLES consecutive SYSTEM_TIMEs agree on the new offset to JUMP_AGREE_NS.
CLOCK_STEP_NS = 1_000_000_000
JUMP_CONFIRM_SAMPLES = 3
JUMP_AGREE_NS = 100_000_000
OFFSET_WINDOW = 16
# UTC an FC can have: from the MAVLink signing epoch (2015-01-01) to 2100-01-01, in µs.
PLAUSIBLE_UNIX_US = (1_420_070_400_000_000, 4_102_444_800_000_000)
UINT16_MAX = 0xFFFF


def unix_ns_to_gps_week_ms(unix_ns: int, leap_s: int = GPS_LEAP_SECONDS) -> tuple[int, int]:
    """``(week, ms_of_week)`` of a UTC instant (GPS time = UTC + leap seconds, epoch 1980-01-06)."""
    gps_ms = (unix_ns // 1_000_000) - GPS_EPOCH_UNIX_S * 1000 + leap_s * 1000
    if gps_ms < 0:
        raise ValueError("instant before the GPS epoch")
    return gps_ms // WEEK_MS, gps_ms % WEEK_MS


class FcClock:
    """Maps host monotonic ns to the FC's UTC (from SYSTEM_TIME.time_unix_usec).

    Each SYSTEM_TIME gives ``offset >= unix - t_arrival`` (transport latency only delays arrival),
    so the best offset over a short window is the largest candidate. A candidate more than
    ``CLOCK_STEP_NS`` from the offset is a jump: it is believed only once ``JUMP_CONFIRM_SAMPLES``
    in a row agree on it (an FC that acquired GPS time); until then it is a glitch and ignored.
    Mapped times never go backwards for increasing host times: after a confirmed jump back the
    time is unknown (None) until the new mapping passes the newest time handed out.
    """

    def __init__(self) -> None:
        self._candidates: deque[int] = deque(maxlen=OFFSET_WINDOW)
        self._jump: list[int] = []
        self._offset_ns: int | None = None
        self._last_in_ns: int | None = None
        self._last_out_ns: int | None = None
        self.glitches = 0
        self.jumps = 0

    @property
    def valid(self) -> bool:
        return self._offset_ns is not None

    def observe(self, time_unix_usec: int, t_ns: int) -> None:
        """Feed one SYSTEM_TIME (time_unix_usec, 0 = FC has no UTC) received at host ``t_ns``."""
        if not PLAUSIBLE_UNIX_US[0] <= time_unix_usec <= PLAUSIBLE_UNIX_US[1]:
            return  # no UTC yet (0), or a clock no FC can have (before 2015, after 2100)
        candidate = time_unix_usec * 1000 - t_ns
        if self._offset_ns is not None and abs(candidate - self._offset_ns) > CLOCK_STEP_NS:
            if self._jump and abs(candidate - self._jump[0]) > JUMP_AGREE_NS:
                self._jump.clear()
            self._jump.append(candidate)
            if len(self._jump) < JUMP_CONFIRM_SAMPLES:
                self.glitches += 1
                return
            self.jumps += 1
            self._candidates.clear()
            self._candidates.extend(self._jump)
            self._jump.clear()
            self._offset_ns = max(self._candidates)
            return
        self._jump.clear()
        self._candidates.append(candidate)
        self._offset_ns = max(self._candidates)

    def to_unix_ns(self, t_ns: int) -> int | None:
        """UTC ns at host time ``t_ns``; None before the first SYSTEM_TIME with UTC, and after a
        jump back while the new mapping is behind a time already handed out."""
        if self._offset_ns is None:
            return None
        out = t_ns + self._offset_ns
        last_in, last_out = self._last_in_ns, self._last_out_ns
        if last_in is not None and last_out is not None and t_ns >= last_in and out < last_out:
            if last_out - out > CLOCK_STEP_NS:
                return None  # holding would stop the clock for as long as the jump: unknown instead
            out = last_out
        if last_in is None or t_ns >= last_in:
            self._last_in_ns, self._last_out_ns = t_ns, out
        return out

    def gps_week_ms(self, t_ns: int) -> tuple[int, int]:
        """``(week, ms)`` at host time ``t_ns``; ``(0, 0)`` when the FC's UTC is unknown."""
        unix_ns = self.to_unix_ns(t_ns)
        if unix_ns is None or unix_ns < GPS_EPOCH_UNIX_S * 1_000_000_000:
            return 0, 0
        week, ms = unix_ns_to_gps_week_ms(unix_ns)
        return (week, ms) if week <= UINT16_MAX else (0, 0)
