"""The camera attitude over the last seconds, so that a frame's fix uses the attitude at its exposure."""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.messages import CameraAttitude
from pbvs_companion.model.rotation import camera_angles
from pbvs_companion.model.vec3 import rows

if TYPE_CHECKING:
    from pbvs_companion.estimation.landmark_azimuth import LandmarkAttitudeFilter


def attitude_message(t_ns: int, R_nc: NDArray[np.float64], sigmas_rad: Sequence[float]) -> CameraAttitude:
    """A CameraAttitude from ``R_nc`` and ``(sigma_tilt, sigma_azimuth, sigma_roll)``."""
    roll, tilt, azimuth = camera_angles(R_nc)
    return CameraAttitude(
        t_ns=t_ns,
        roll_rad=roll,
        tilt_rad=tilt,
        azimuth_rad=azimuth,
        sigma_tilt_rad=float(sigmas_rad[0]),
        sigma_azimuth_rad=float(sigmas_rad[1]),
        sigma_roll_rad=float(sigmas_rad[2]),
    )


Sigmas = tuple[float, float, float]


class DeferredSigmas:
    """A sample's sigmas as the inputs they are computed from: ``resolve(inputs)`` runs only if a
    frame reads that sample (a few per frame, against one push per IMU sample)."""

    __slots__ = ("inputs", "resolve")

    def __init__(self, resolve: Callable[[Any], Sigmas], inputs: Any) -> None:
        self.resolve = resolve
        self.inputs = inputs


def rotation_disagreement_rad(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """The angle (rad) of the rotation between two attitudes."""
    return quat.angle_between(quat.from_matrix(R_a), quat.from_matrix(R_b))


class AttitudeHistory:
    """A time-ordered ring of ``(t_ns, q_nc, sigmas)`` covering at least ``span_s`` seconds.

    :meth:`rotation_at` interpolates by slerp between the two samples that bracket ``t_ns``; it
    never extrapolates beyond ``max_extrapolation_ns`` past the newest sample.
    """

    def __init__(self, span_s: float = 2.0, max_extrapolation_ns: int = 20_000_000) -> None:
        if span_s <= 0.0:
            raise ValueError("span_s must be positive")
        self.span_ns = int(span_s * 1e9)
        self.max_extrapolation_ns = max_extrapolation_ns
        self._t: list[int] = []
        self._q: list[quat.QuatT] = []  # tuples: one is pushed per IMU sample, few are read per frame
        self._sigma: list[Sigmas | DeferredSigmas] = []
        self._start = 0  # entries before this index are expired
        # The landmark's correction of the estimator's attitude (estimation/landmark_azimuth.py),
        # applied as it is read (at the frame's time plus the camera's timestamp error), so that a
        # frame's attitude has the newest correction.
        self.correction: LandmarkAttitudeFilter | None = None

    def __len__(self) -> int:
        return len(self._t) - self._start

    def clear(self) -> None:
        self._t.clear()
        self._q.clear()
        self._sigma.clear()
        self._start = 0

    @property
    def newest_t_ns(self) -> int | None:
        return self._t[-1] if len(self) else None

    @property
    def oldest_t_ns(self) -> int | None:
        return self._t[self._start] if len(self) else None

    def push(self, t_ns: int, R_nc: NDArray[np.float64], sigmas_rad: Sequence[float]) -> None:
        """Append a sample; one not newer than the newest is ignored (out of order)."""
        self.push_rows(t_ns, rows(R_nc), sigmas_rad)

    def push_rows(self, t_ns: int, R_nc: quat.Mat3T, sigmas_rad: Sequence[float] | DeferredSigmas) -> None:
        """:meth:`push` of ``R_nc`` as three row tuples of floats (``sigmas_rad`` may be deferred)."""
        if self._t and t_ns <= self._t[-1]:
            return
        self._t.append(t_ns)
        self._q.append(quat.from_rows(R_nc))
        if isinstance(sigmas_rad, DeferredSigmas):
            self._sigma.append(sigmas_rad)
        else:
            self._sigma.append((float(sigmas_rad[0]), float(sigmas_rad[1]), float(sigmas_rad[2])))
        horizon = t_ns - self.span_ns
        while self._start < len(self._t) - 1 and self._t[self._start + 1] <= horizon:
            self._start += 1
        if self._start > 1024 and self._start * 2 > len(self._t):
            del self._t[: self._start], self._q[: self._start], self._sigma[: self._start]
            self._start = 0

    def _sigmas(self, i: int) -> Sigmas:
        s = self._sigma[i]
        if isinstance(s, DeferredSigmas):
            r = s.resolve(s.inputs)
            s = self._sigma[i] = (float(r[0]), float(r[1]), float(r[2]))
        return s

    def _bracket(self, t_ns: int) -> tuple[int, int, float] | None:
        if not len(self):
            return None
        t_list = self._t
        if t_ns < t_list[self._start]:
            return None
        if t_ns >= t_list[-1]:
            if t_ns - t_list[-1] > self.max_extrapolation_ns:
                return None
            return len(t_list) - 1, len(t_list) - 1, 0.0
        i = bisect.bisect_right(t_list, t_ns, lo=self._start) - 1
        t0, t1 = t_list[i], t_list[i + 1]
        return i, i + 1, (t_ns - t0) / (t1 - t0)

    def quaternion_at(self, t_ns: int) -> NDArray[np.float64] | None:
        """The slerped ``q_nc`` at ``t_ns``, or None when ``t_ns`` is outside the history."""
        b = self._bracket(t_ns)
        if b is None:
            return None
        i, j, f = b
        return np.array(self._q[i] if i == j else quat.slerp_tuple(self._q[i], self._q[j], f))

    def raw_down_at(self, t_ns: int, v: Sequence[float]) -> float | None:
        """``(raw_rotation_at(t_ns) @ v)[2]`` at the newest sample's time, else through
        :meth:`raw_rotation_at`; None outside the history (the IMU path's vertical specific force)."""
        if len(self) and self._t[-1] == t_ns:
            # matrix_rows(q)[2] alone (once per IMU sample).
            w, x, y, z = self._q[-1]
            r0, r1, r2 = 2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)
            return r0 * v[0] + r1 * v[1] + r2 * v[2]
        R = self.raw_rotation_at(t_ns)
        return None if R is None else float((R @ np.asarray(v, dtype=float))[2])

    def raw_rotation_at(self, t_ns: int) -> NDArray[np.float64] | None:
        """The estimator's own ``R_nc`` at ``t_ns``, without the landmark's correction."""
        q = self.quaternion_at(t_ns)
        return None if q is None else quat.to_matrix(q)

    def rotation_at(self, t_ns: int) -> NDArray[np.float64] | None:
        """``R_nc`` (3x3) at ``t_ns``, or None when ``t_ns`` is outside the history."""
        if self.correction is None:
            return self.raw_rotation_at(t_ns)
        R = self.raw_rotation_at(t_ns + self.correction.time_shift_ns)
        return None if R is None else self.correction.corrected(R)

    def raw_attitude_at(self, t_ns: int) -> tuple[NDArray[np.float64], tuple[float, float, float]] | None:
        """The estimator's own ``R_nc`` and sigmas at ``t_ns`` (the larger of the two bracketing samples)."""
        b = self._bracket(t_ns)
        if b is None:
            return None
        i, j, f = b
        q = np.array(self._q[i] if i == j else quat.slerp_tuple(self._q[i], self._q[j], f))
        a, c = self._sigmas(i), self._sigmas(j)
        return quat.to_matrix(q), (max(a[0], c[0]), max(a[1], c[1]), max(a[2], c[2]))

    def attitude_at(self, t_ns: int) -> CameraAttitude | None:
        """The CameraAttitude at ``t_ns`` (sigmas: the larger of the two bracketing samples)."""
        shift_ns = 0 if self.correction is None else self.correction.time_shift_ns
        raw = self.raw_attitude_at(t_ns + shift_ns)
        if raw is None:
            return None
        R, sigmas = raw
        if self.correction is not None:
            R = self.correction.corrected(R)
            sigmas = self.correction.sigmas(R, sigmas)
        return attitude_message(t_ns, R, sigmas)
