"""The running integral of the specific force in NED, for the span-aligned accelerometer reference.

See docs/estimation.md ("Span-aligned reference").
"""

from __future__ import annotations

import bisect
from collections import deque

import numpy as np
from numpy.typing import NDArray


class SpecificForceIntegral:
    """The running integral of the specific force rotated into NED, ``C(t) = sum R_nc f dt``.

    Its difference over ``[t0, t1]`` divided by the span is the mean specific force over exactly
    that span, which is what a velocity difference over the same span is compared with.
    """

    def __init__(self, span_s: float) -> None:
        self.span_ns = round(span_s * 1e9)
        self._t: deque[int] = deque()
        self._c: deque[NDArray[np.float64]] = deque()

    def clear(self) -> None:
        self._t.clear()
        self._c.clear()

    def push(self, t_ns: int, f_n_m_s2: NDArray[np.float64], dt_s: float) -> None:
        if self._t and t_ns <= self._t[-1]:
            return
        total = f_n_m_s2 * dt_s if not self._c else self._c[-1] + f_n_m_s2 * dt_s
        self._t.append(t_ns)
        self._c.append(total)
        while len(self._t) > 2 and t_ns - self._t[1] >= self.span_ns:
            self._t.popleft()
            self._c.popleft()

    def _at(self, t_ns: int) -> NDArray[np.float64] | None:
        t = self._t
        if not t or t_ns < t[0] or t_ns > t[-1]:
            return None
        i = bisect.bisect_left(t, t_ns)
        if t[i] == t_ns:
            return self._c[i]
        f = (t_ns - t[i - 1]) / (t[i] - t[i - 1])
        return self._c[i - 1] + f * (self._c[i] - self._c[i - 1])

    def mean(self, t0_ns: int, t1_ns: int) -> NDArray[np.float64] | None:
        """The mean over ``[t0, t1]``; None unless the integral covers all of it."""
        if t1_ns <= t0_ns:
            return None
        c0, c1 = self._at(t0_ns), self._at(t1_ns)
        if c0 is None or c1 is None:
            return None
        return (c1 - c0) / ((t1_ns - t0_ns) * 1e-9)
