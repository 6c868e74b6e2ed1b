"""Map a peer's 32-bit microsecond clock (the gimbal MCU's, the FC's ``time_boot_ms``) onto the host clock.

Pure: the caller passes every arrival time in. ``host_ns = c + (1 + d) * mcu_ns`` is fitted to
the lower envelope of ``arrival - mcu``, so a late frame never moves it and a sample is never
mapped later than it arrived (docs/gimbal-protocol.md, section 8).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

# A peer's microsecond counter wraps at 2^32 (the STM32's, and time_boot_ms * 1000 mod 2^32).
MCU_CLOCK_WRAP_US = 1 << 32
_HALF_WRAP_US = MCU_CLOCK_WRAP_US // 2
# A bin whose fastest frame still arrived this much later than the fit predicts held only late
# frames (a stalled stream delivered in one burst): it says nothing of the clocks. Even at the
# largest drift the fit allows the true envelope moves 0.25 ms per bin.
_LATE_BIN_NS = 10_000_000
# The fit: the fastest frame of each 0.25 s bin of MCU time, the last 24 bins (6 s), a drift
# within +-1000 ppm fitted from 4 bins on; an MCU clock 5 s off the host's elapsed time restarted.
_BIN_US = 250_000
_WINDOW_BINS = 24
_MAX_DRIFT = 1000.0 * 1e-6
_MAX_GAP_US = 5_000_000
_MIN_BINS_FOR_DRIFT = 4


class ClockUnwrapper:
    """Unwrap a 32-bit µs counter into a monotonic 64-bit one (tolerates small reordering)."""

    __slots__ = ("_last_raw", "_last_us")

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._last_us = 0

    def reset(self) -> None:
        self._last_raw = None
        self._last_us = 0

    def unwrap(self, raw_us: int) -> int:
        """The unwrapped time of ``raw_us``; a step back (older sample) unwraps below the last."""
        raw_us %= MCU_CLOCK_WRAP_US
        if self._last_raw is None:
            self._last_raw = raw_us
            self._last_us = raw_us
            return raw_us
        delta = (raw_us - self._last_raw + _HALF_WRAP_US) % MCU_CLOCK_WRAP_US - _HALF_WRAP_US
        value = self._last_us + delta
        if delta > 0:
            self._last_raw = raw_us
            self._last_us = value
        return value


@dataclass(frozen=True, slots=True)
class ClockEstimate:
    """Current mapping; ``offset_ns`` is host_ns at ``mcu_ref_us``."""

    synced: bool
    mcu_ref_us: int
    offset_ns: float
    drift_ppm: float
    bins: int
    resets: int


class ClockSync:
    """Offset-and-drift estimator from (MCU µs, host arrival ns) pairs, robust to arrival jitter."""

    def __init__(self) -> None:
        self._unwrap = ClockUnwrapper()
        self._resets = 0
        self.late_bins = 0  # bins left out of the fit because all their frames came late
        self._clear()

    def _clear(self) -> None:
        self._unwrap.reset()
        # Each bin: (mcu_us, host_ns - mcu_us*1000) at its minimum-latency point.
        self._bins: deque[tuple[int, int]] = deque(maxlen=_WINDOW_BINS)
        self._cur_bin: int | None = None
        self._cur_min: tuple[int, int] | None = None
        self._late_run = 0  # bins in a row left out as late
        self._last_mcu_us: int | None = None
        self._last_host_ns: int | None = None
        self._ref_us = 0
        self._c_ns = 0.0  # fitted residual (host_ns - mcu_ns) at _ref_us
        self._d = 0.0
        self._have_fit = False

    def reset(self) -> None:
        """Forget everything (the MCU restarted or the link reconnected)."""
        self._resets += 1
        self._clear()

    @property
    def estimate(self) -> ClockEstimate:
        return ClockEstimate(
            synced=self._have_fit or self._cur_min is not None,
            mcu_ref_us=self._ref_us,
            offset_ns=self._c_ns + self._ref_us * 1000.0,
            drift_ppm=self._d * 1e6,
            bins=len(self._bins),
            resets=self._resets,
        )

    def observe(self, mcu_raw_us: int, arrival_ns: int) -> int:
        """Record one frame's MCU stamp and host arrival; return its host sample time (ns)."""
        mcu_us = self._unwrap.unwrap(mcu_raw_us)
        if self._last_mcu_us is not None and self._last_host_ns is not None:
            host_gap_us = (arrival_ns - self._last_host_ns) // 1000
            mcu_gap_us = mcu_us - self._last_mcu_us
            # An MCU clock that leaps far from the host's elapsed time (or far backwards) restarted.
            if mcu_gap_us < -_MAX_GAP_US or abs(mcu_gap_us - host_gap_us) > _MAX_GAP_US:
                self.reset()
                mcu_us = self._unwrap.unwrap(mcu_raw_us)
        self._last_mcu_us = mcu_us if self._last_mcu_us is None else max(mcu_us, self._last_mcu_us)
        self._last_host_ns = arrival_ns
        resid = arrival_ns - mcu_us * 1000
        b = mcu_us // _BIN_US
        if self._cur_bin is None or b > self._cur_bin:
            if self._cur_min is not None:
                self._close_bin(self._cur_min)
            self._cur_bin = b
            self._cur_min = (mcu_us, resid)
        elif self._cur_min is None or resid < self._cur_min[1]:
            self._cur_min = (mcu_us, resid)
        return min(self._map(mcu_us), arrival_ns)

    def to_host_ns(self, mcu_raw_us: int) -> int | None:
        """Host time of an MCU stamp without observing it; None before the first observation."""
        if self._cur_min is None:
            return None
        return self._map(self._unwrap.unwrap(mcu_raw_us))

    def _map(self, mcu_us: int) -> int:
        if not self._have_fit:
            # First bin only: the running minimum is the best offset there is.
            assert self._cur_min is not None
            return mcu_us * 1000 + self._cur_min[1]
        dx = mcu_us - self._ref_us
        predicted = self._c_ns + self._d * dx * 1000.0
        # The current bin's minimum may already sit below the line (offset walked down).
        if self._cur_min is not None:
            cur_x, cur_r = self._cur_min
            line_at_cur = self._c_ns + self._d * (cur_x - self._ref_us) * 1000.0
            if cur_r < line_at_cur:
                predicted += cur_r - line_at_cur
        return mcu_us * 1000 + round(predicted)

    def _close_bin(self, point: tuple[int, int]) -> None:
        """Fit a finished bin's fastest frame, unless every frame of it came late.

        A 1 s freeze delivered as one burst put four such bins in the fit: the drift swung to
        the 1000 ppm limit and the mapping was 5.7 ms off for the next 6 s. Late bins are left
        out for at most a window; a latency that stays up that long is the link's new normal.
        """
        if self._have_fit and self._late_run < _WINDOW_BINS:
            x, r = point
            if r - (self._c_ns + self._d * (x - self._ref_us) * 1000.0) > _LATE_BIN_NS:
                self._late_run += 1
                self.late_bins += 1
                return
        self._late_run = 0
        self._bins.append(point)
        self._refit()

    def _refit(self) -> None:
        pts = self._bins
        n = len(pts)
        ref = pts[-1][0]
        if n < _MIN_BINS_FOR_DRIFT:
            self._ref_us = ref
            self._c_ns = float(min(r for _, r in pts))
            self._d = 0.0
            self._have_fit = True
            return
        xs = [(x - ref) * 1000.0 for x, _ in pts]
        ys = [float(r) for _, r in pts]
        mx = sum(xs) / n
        my = sum(ys) / n
        sxx = sum((x - mx) ** 2 for x in xs)
        d = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx if sxx > 0 else 0.0
        d = max(-_MAX_DRIFT, min(_MAX_DRIFT, d))
        # A line through bin minima can still sit above a few of them; lower it onto the envelope.
        c = my - d * mx
        c += min(y - (c + d * x) for x, y in zip(xs, ys, strict=True))
        self._ref_us = ref
        self._c_ns = c
        self._d = d
        self._have_fit = True
