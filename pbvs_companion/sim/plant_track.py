"""The emulated gimbals' plant in host time, with its recent past (the SIYI emulator and the
gimbal manager peer share the track; the STM32 emulator, which steps its own plant, the log).

A camera is read after it exposed (the frame's pose is asked for its exposure instant, which the
plant may already have passed: a stream or a command stepped it on). The plant's state at that
instant is interpolated from its log, never the later one: read late, the camera would see the
gimbal ahead of its stamp, by the 1-11 ms the loop runs late, which at the servo's hover rates
(0.1-0.3 rad/s) moves the landmark 1-7 px against the reported joints.
"""

from __future__ import annotations

import collections
from collections.abc import Sequence

from pbvs_companion.gimbal.dynamics import Angles3, GimbalDynamics, JointOffset

# Longest step the plant takes (the lag is integrated exactly; this keeps the log fine enough to
# interpolate); and how far back the log reaches (a frame is read well within this).
MAX_PLANT_STEP_NS = 5_000_000
_HISTORY_NS = 1_000_000_000


class PlantLog:
    """A plant's joint angles and rates over the last second of host time, to read back between
    its steps (linear between two entries; the oldest entry before them, the newest after)."""

    def __init__(self) -> None:
        self._log: collections.deque[tuple[int, Angles3, Angles3]] = collections.deque()

    def note(self, t_ns: int, angles: Sequence[float], rates: Sequence[float]) -> None:
        log = self._log
        log.append((t_ns, (angles[0], angles[1], angles[2]), (rates[0], rates[1], rates[2])))
        while len(log) > 2 and t_ns - log[1][0] >= _HISTORY_NS:
            log.popleft()

    def at(self, t_ns: int) -> tuple[Angles3, Angles3]:
        """``(angles, rates)`` at ``t_ns`` (at least one entry noted)."""
        log = self._log
        k = len(log) - 1
        while k > 0 and log[k - 1][0] > t_ns:
            k -= 1
        if k == 0:
            return log[0][1], log[0][2]
        (t0, a0, r0), (t1, a1, r1) = log[k - 1], log[k]
        w = (t_ns - t0) / (t1 - t0) if t1 > t0 else 1.0
        angles = tuple(x + w * (y - x) for x, y in zip(a0, a1, strict=True))
        rates = tuple(x + w * (y - x) for x, y in zip(r0, r1, strict=True))
        return angles, rates  # type: ignore[return-value]


class PlantTrack:
    """``dynamics`` stepped in host time (``t_ns``) at a held rate command, with a log to read it back."""

    def __init__(self, dynamics: GimbalDynamics, start_ns: int) -> None:
        self.dynamics = dynamics
        self.t_ns = start_ns
        self._log = PlantLog()
        self._note()

    def _note(self) -> None:
        self._log.note(self.t_ns, self.dynamics.angles_rad.tolist(), self.dynamics.rates_rad_s.tolist())

    def step_to(self, t_ns: int, command_rad_s: Angles3) -> None:
        """Advance to ``t_ns`` holding ``command_rad_s`` (nothing if already there or past it)."""
        while self.t_ns < t_ns:
            t_next = min(t_ns, self.t_ns + MAX_PLANT_STEP_NS)
            self.dynamics.step(command_rad_s, (t_next - self.t_ns) * 1e-9)
            self.t_ns = t_next
            self._note()

    def at(self, t_ns: int, offset: JointOffset | None) -> tuple[Angles3, Angles3]:
        """``(angles, rates)`` at ``t_ns`` plus ``offset`` there: the current state from ``t_ns`` on
        (call :meth:`step_to` first), else interpolated in the log (its oldest entry before it)."""
        if t_ns >= self.t_ns:
            return self.dynamics.disturbed(offset, t_ns)
        angles, rates = self._log.at(t_ns)
        if offset is None:
            return angles, rates
        (oa, ob, oc), (ra, rb, rc) = offset(t_ns)
        return (angles[0] + oa, angles[1] + ob, angles[2] + oc), (rates[0] + ra, rates[1] + rb, rates[2] + rc)
