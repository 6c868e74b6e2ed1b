"""Jump-free handover between GNSS and PBVS: a time-linear N/E offset blend (pure).

The states and transitions it serves are fc/gnss_state.py; why and how, docs/flight-controller.md
("Handover without a jump").
"""

from __future__ import annotations

from dataclasses import dataclass

from pbvs_companion.clock import NS_PER_S


@dataclass(frozen=True, slots=True)
class BlendOffset:
    """N/E offset (m) to add to the PBVS fix, and its rate (m/s) to add to the velocity."""

    north_m: float
    east_m: float
    v_north_m_s: float
    v_east_m_s: float


ZERO_OFFSET = BlendOffset(0.0, 0.0, 0.0, 0.0)


class HandoverBlend:
    """Linear interpolation of an N/E offset from ``start`` to ``end`` over ``blend_s``."""

    def __init__(self, blend_s: float) -> None:
        self.blend_ns = round(blend_s * NS_PER_S)
        self._t0_ns: int | None = None
        self._start = (0.0, 0.0)
        self._end = (0.0, 0.0)

    def begin(self, t_ns: int, start_ne_m: tuple[float, float], end_ne_m: tuple[float, float]) -> None:
        self._t0_ns = t_ns
        self._start = start_ne_m
        self._end = end_ne_m

    def retarget(self, end_ne_m: tuple[float, float]) -> None:
        """Move the end value of the running blend (its start and timing stay)."""
        self._end = end_ne_m

    def clear(self) -> None:
        self._t0_ns = None
        self._start = self._end = (0.0, 0.0)

    def done(self, t_ns: int) -> bool:
        """True once the blend has reached its end value (or none was started)."""
        return self._t0_ns is None or t_ns - self._t0_ns >= self.blend_ns

    def offset(self, t_ns: int) -> BlendOffset:
        """Offset at host time ``t_ns`` (held at the start before ``t0``, at the end after)."""
        if self._t0_ns is None:
            return ZERO_OFFSET
        if self.blend_ns <= 0 or t_ns - self._t0_ns >= self.blend_ns:
            return BlendOffset(self._end[0], self._end[1], 0.0, 0.0)
        frac = max(0.0, (t_ns - self._t0_ns) / self.blend_ns)
        dn = self._end[0] - self._start[0]
        de = self._end[1] - self._start[1]
        rate = NS_PER_S / self.blend_ns
        moving = t_ns >= self._t0_ns
        return BlendOffset(
            self._start[0] + frac * dn,
            self._start[1] + frac * de,
            dn * rate if moving else 0.0,
            de * rate if moving else 0.0,
        )
