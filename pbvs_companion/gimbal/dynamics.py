"""Pure dynamics of a rate-commanded 3-axis gimbal: a rate limit and a first-order lag per axis.

Shared by the gimbal emulator, the simulator and the servo tests, so that every part of the
project sees the same plant. Axis order everywhere is (yaw, pitch, roll), joint conventions as in
:mod:`pbvs_companion.model.rotation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray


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

    def step(self, commanded_rate_rad_s: NDArray[np.float64] | tuple[float, float, float], dt_s: float) -> None:
        """Advance by ``dt_s`` seconds holding ``commanded_rate_rad_s`` (shape (3,))."""
        if dt_s <= 0.0:
            return
        target = np.clip(np.asarray(commanded_rate_rad_s, dtype=float), -self.max_rate_rad_s, self.max_rate_rad_s)
        rate0 = self.rates_rad_s
        if self.tau_s > 0.0:
            decay = math.exp(-dt_s / self.tau_s)
            rate1 = target + (rate0 - target) * decay
            # Exact integral of the exponential approach over the step.
            delta = target * dt_s + (rate0 - target) * self.tau_s * (1.0 - decay)
        else:
            rate1 = target
            delta = target * dt_s
        angles = self.angles_rad + delta
        lo = np.asarray(self.angle_min_rad)
        hi = np.asarray(self.angle_max_rad)
        at_stop = (angles <= lo) | (angles >= hi)
        self.angles_rad = np.clip(angles, lo, hi)
        self.rates_rad_s = np.where(at_stop, 0.0, rate1)

    def set_angles(self, angles_rad: tuple[float, float, float]) -> None:
        """Teleport to ``angles_rad`` at rest (for initial pointing and tests)."""
        self.angles_rad = np.clip(np.asarray(angles_rad, dtype=float), self.angle_min_rad, self.angle_max_rad)
        self.rates_rad_s = np.zeros(3)
