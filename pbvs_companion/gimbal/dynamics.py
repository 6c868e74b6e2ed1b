"""Pure dynamics of a rate-commanded 3-axis gimbal: a rate limit and a first-order lag per axis.

The one plant the emulator, the simulator and the servo tests share; axes (yaw, pitch, roll),
joint conventions as in docs/conventions.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Angles3 = tuple[float, float, float]
# A disturbance the joint sensors and the camera see and the plant does not (the simulator's
# servo-step knock): host time (ns) -> (yaw, pitch, roll) offset (rad) and its rate (rad/s).
JointOffset = Callable[[int], tuple[Angles3, Angles3]]


@dataclass(slots=True)
class GimbalDynamics:
    """First-order rate response ``d(rate)/dt = (clip(cmd) - rate) / tau`` integrated into angles.

    ``step`` integrates exactly over ``dt_s`` for a command held constant (zero-order hold), so
    the result does not depend on how finely the caller slices time.
    """

    tau_s: float = 0.040
    max_rate_rad_s: float = math.radians(180.0)
    angle_min_rad: tuple[float, float, float] = (-math.inf, math.radians(-135.0), math.radians(-45.0))
    angle_max_rad: tuple[float, float, float] = (math.inf, math.radians(45.0), math.radians(45.0))
    angles_rad: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    rates_rad_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))

    @classmethod
    def at_rest_deg(cls, *, tau_s: float, max_rate_deg_s: float, angles_deg: Angles3) -> GimbalDynamics:
        """A plant with the rate limit and ``(yaw, pitch, roll)`` in degrees, at rest there (the emulators')."""
        plant = cls(tau_s=tau_s, max_rate_rad_s=math.radians(max_rate_deg_s))
        plant.set_angles((math.radians(angles_deg[0]), math.radians(angles_deg[1]), math.radians(angles_deg[2])))
        return plant

    def step(self, commanded_rate_rad_s: NDArray[np.float64] | tuple[float, float, float], dt_s: float) -> None:
        """Advance by ``dt_s`` seconds holding ``commanded_rate_rad_s`` (shape (3,))."""
        if dt_s <= 0.0:
            return
        if self.tau_s > 0.0:
            decay = math.exp(-dt_s / self.tau_s)
            lag_s = self.tau_s * (1.0 - decay)
        else:
            decay = lag_s = 0.0
        limit = self.max_rate_rad_s
        angles, rates = [], []
        # Per axis in floats: the emulator steps this several hundred times a simulated second,
        # and numpy's per-call cost on 3-vectors was most of the simulator's plant time.
        for cmd, angle0, rate0, lo, hi in zip(
            np.asarray(commanded_rate_rad_s, dtype=float).tolist(),
            self.angles_rad.tolist(),
            self.rates_rad_s.tolist(),
            self.angle_min_rad,
            self.angle_max_rad,
            strict=True,
        ):
            target = min(max(cmd, -limit), limit)
            # Exact integral of the exponential approach over the step.
            angle = angle0 + target * dt_s + (rate0 - target) * lag_s
            rate = target + (rate0 - target) * decay
            if angle <= lo or angle >= hi:
                angle, rate = min(max(angle, lo), hi), 0.0
            angles.append(angle)
            rates.append(rate)
        self.angles_rad = np.array(angles)
        self.rates_rad_s = np.array(rates)

    def set_angles(self, angles_rad: tuple[float, float, float]) -> None:
        """Teleport to ``angles_rad`` at rest (for initial pointing and tests)."""
        self.angles_rad = np.clip(np.asarray(angles_rad, dtype=float), self.angle_min_rad, self.angle_max_rad)
        self.rates_rad_s = np.zeros(3)

    def disturbed(self, offset: JointOffset | None, t_ns: int) -> tuple[Angles3, Angles3]:
        """``(angles, rates)`` now plus ``offset`` at ``t_ns``: what the sensors and camera see."""
        angles, rates = self.angles_rad.tolist(), self.rates_rad_s.tolist()
        if offset is None:
            return (angles[0], angles[1], angles[2]), (rates[0], rates[1], rates[2])
        (oa, ob, oc), (ra, rb, rc) = offset(t_ns)
        return (angles[0] + oa, angles[1] + ob, angles[2] + oc), (rates[0] + ra, rates[1] + rb, rates[2] + rc)
