"""The running integral of the specific force in NED, for the span-aligned accelerometer reference.

See docs/estimation.md ("Span-aligned reference").
"""

from __future__ import annotations

import bisect
from collections import deque
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.vec3 import Vec3T


class SpecificForceIntegral:
    """The running integral of the specific force rotated into NED, ``C(t) = sum R_nc f dt``.

    Its difference over ``[t0, t1]`` divided by the span is the mean specific force over exactly
    that span, which is what a velocity difference over the same span is compared with.
    """

    def __init__(self, span_s: float) -> None:
        self.span_ns = round(span_s * 1e9)
        self._t: deque[int] = deque()
        self._c: deque[Vec3T] = deque()
        # The newest span's mean: the entries it is read from never change once pushed, so it
        # holds while its start is still in the integral (asked for at every IMU sample).
        self._mean_cache: tuple[int, int, NDArray[np.float64]] | None = None

    def clear(self) -> None:
        self._t.clear()
        self._c.clear()
        self._mean_cache = None

    def push(self, t_ns: int, f_n_m_s2: Sequence[float], dt_s: float) -> None:
        if self._t and t_ns <= self._t[-1]:
            return
        x, y, z = f_n_m_s2
        if self._c:
            c = self._c[-1]
            total = (c[0] + x * dt_s, c[1] + y * dt_s, c[2] + z * dt_s)
        else:
            total = (x * dt_s, y * dt_s, z * dt_s)
        self._t.append(t_ns)
        self._c.append(total)
        while len(self._t) > 2 and t_ns - self._t[1] >= self.span_ns:
            self._t.popleft()
            self._c.popleft()

    def _at(self, t_ns: int) -> Vec3T | None:
        t = self._t
        if not t or t_ns < t[0] or t_ns > t[-1]:
            return None
        i = bisect.bisect_left(t, t_ns)
        if t[i] == t_ns:
            return self._c[i]
        f = (t_ns - t[i - 1]) / (t[i] - t[i - 1])
        a, b = self._c[i - 1], self._c[i]
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))

    def mean(self, t0_ns: int, t1_ns: int) -> NDArray[np.float64] | None:
        """The mean over ``[t0, t1]``; None unless the integral covers all of it."""
        if t1_ns <= t0_ns:
            return None
        cached = self._mean_cache
        if cached is not None and cached[0] == t0_ns and cached[1] == t1_ns and self._t and t0_ns >= self._t[0]:
            return cached[2]
        c0, c1 = self._at(t0_ns), self._at(t1_ns)
        if c0 is None or c1 is None:
            return None
        span_s = (t1_ns - t0_ns) * 1e-9
        mean = np.array([(c1[0] - c0[0]) / span_s, (c1[1] - c0[1]) / span_s, (c1[2] - c0[2]) / span_s])
        self._mean_cache = (t0_ns, t1_ns, mean)
        return mean
