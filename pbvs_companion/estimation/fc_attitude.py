"""The ``joints_fc`` camera attitude: the FC's vehicle attitude composed with the gimbal's angles.

Pure. Each gimbal sample (``GimbalAttitude``, in the frames it states) is composed with the FC's
attitude slerped to the sample's time, once the FC stream has a sample at or after it (no
extrapolation of the vehicle); the results go into an :class:`AttitudeHistory`, which slerps them
to a frame's exposure time as the AHRS's do. Equations and the error budget: docs/estimation.md
("Attitude from the flight controller").
"""

from __future__ import annotations

import bisect
import math
from collections import deque

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.attitude_history import AttitudeHistory, attitude_message
from pbvs_companion.messages import CameraAttitude, GimbalAttitude, ImuSample, VehicleQuaternion
from pbvs_companion.model.rotation import camera_angles, camera_in_body, rot_z, wrap_pi

_NS = 1_000_000_000
# ArduPilot's EKF compass innovation test ratio below this is a healthy compass; above it the
# heading 1-sigma grows in proportion (at the EKF's gate, 1.0, it is doubled).
COMPASS_VARIANCE_NOMINAL = 0.5
# A gimbal sample the FC stream has not caught up with within this is dropped (counted).
_MAX_WAIT_NS = 500_000_000
_VEHICLE_HISTORY_NS = 2 * _NS


def heading_sigma_rad(config: AttitudeConfig, compass_variance: float) -> float:
    """The FC heading's 1-sigma: ``fc_heading_sigma_deg`` x max(1, compass_variance / 0.5)."""
    scale = max(1.0, compass_variance / COMPASS_VARIANCE_NOMINAL) if math.isfinite(compass_variance) else 1.0
    return math.radians(config.fc_heading_sigma_deg) * scale


def vehicle_heading_rad(q_nb: NDArray[np.float64]) -> float:
    """The ZYX yaw of ``q_nb`` (the FC's true heading: ArduPilot's EKF yaw is from true north)."""
    w, x, y, z = (float(v) for v in q_nb)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def compose(gimbal: GimbalAttitude, q_nb: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """``R_nc`` of a gimbal sample with the vehicle at ``q_nb``; None for a frame pair not defined.

    - tilt ``horizon``, yaw ``vehicle``: ``R_z(psi_b + yaw) R_y(pitch) R_x(roll) R_fwd``
    - tilt ``horizon``, yaw ``earth``: ``R_z(yaw) R_y(pitch) R_x(roll) R_fwd`` (the FC does not enter)
    - tilt ``vehicle``, yaw ``vehicle`` (joints): ``R_nb R_bc(yaw, pitch, roll)``
    """
    if gimbal.tilt_frame == "horizon":
        if gimbal.yaw_frame == "vehicle":
            return rot_z(vehicle_heading_rad(q_nb)) @ camera_in_body(gimbal.yaw_rad, gimbal.pitch_rad, gimbal.roll_rad)
        if gimbal.yaw_frame == "earth":
            return camera_in_body(gimbal.yaw_rad, gimbal.pitch_rad, gimbal.roll_rad)
        return None
    if gimbal.tilt_frame == "vehicle" and gimbal.yaw_frame == "vehicle":
        return quat.to_matrix(q_nb) @ camera_in_body(gimbal.yaw_rad, gimbal.pitch_rad, gimbal.roll_rad)
    return None


class HeadingSmoother:
    """The FC's heading carried on by its yaw rate and pulled towards the reported heading with the
    time constant ``tau_s`` (a complementary filter): what the FC's EKF says sample to sample is
    not how its heading error moves. Its white part (0.3 deg per sample in the simulator) is
    camera motion to the tracker's frame-to-frame rotation and the servo: at 50 Hz it rotated the
    image 5-10 px between frames and kept the MAVLink and SIYI servo-step hover wandering 4-6 px.
    The rate is the FC's own (ATTITUDE_QUATERNION's body rates, gyro-true: an FC that sends zeros
    there while it yaws needs ``tau_s`` 0); a non-finite rate, a gap over ``max_gap_s`` or ``tau_s``
    0 takes the heading as reported."""

    __slots__ = ("_t_ns", "_yaw_rad", "_yaw_rate_rad_s", "max_gap_s", "tau_s")

    def __init__(self, tau_s: float, max_gap_s: float = 0.5) -> None:
        self.tau_s = tau_s
        self.max_gap_s = max_gap_s
        self._t_ns: int | None = None
        self._yaw_rad = 0.0
        self._yaw_rate_rad_s = 0.0

    def update(self, t_ns: int, q_nb: NDArray[np.float64], rate_rad_s: tuple[float, float, float]) -> float:
        """The smoothed heading at ``t_ns`` (rad) for the reported ``q_nb`` and body rates."""
        measured = vehicle_heading_rad(q_nb)
        yaw_rate = _heading_rate_rad_s(q_nb, rate_rad_s)
        previous, self._t_ns = self._t_ns, t_ns
        dt_s = 0.0 if previous is None else (t_ns - previous) / _NS
        if self.tau_s <= 0.0 or yaw_rate is None or previous is None or not 0.0 <= dt_s <= self.max_gap_s:
            self._yaw_rad = measured
        else:
            predicted = self._yaw_rad + 0.5 * (self._yaw_rate_rad_s + yaw_rate) * dt_s
            gain = dt_s / (self.tau_s + dt_s)
            self._yaw_rad = wrap_pi(predicted + gain * wrap_pi(measured - predicted))
        self._yaw_rate_rad_s = 0.0 if yaw_rate is None else yaw_rate
        return self._yaw_rad


def _heading_rate_rad_s(q_nb: NDArray[np.float64], rate_rad_s: tuple[float, float, float]) -> float | None:
    """The ZYX yaw's rate from body rates ``(p, q, r)``: ``(q sin(roll) + r cos(roll)) / cos(pitch)``;
    None for a non-finite rate or a pitch within 5 deg of vertical."""
    _, q, r = rate_rad_s
    if not all(math.isfinite(v) for v in rate_rad_s):
        return None
    w, x, y, z = (float(v) for v in q_nb)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    if math.cos(pitch) < math.sin(math.radians(5.0)):
        return None
    return (q * math.sin(roll) + r * math.cos(roll)) / math.cos(pitch)


def with_heading(q_nb: NDArray[np.float64], yaw_rad: float) -> NDArray[np.float64]:
    """``q_nb`` turned about the vertical so that its ZYX yaw is ``yaw_rad`` (roll and pitch kept)."""
    turn = 0.5 * wrap_pi(yaw_rad - vehicle_heading_rad(q_nb))
    return quat.normalize(quat.multiply(np.array([math.cos(turn), 0.0, 0.0, math.sin(turn)]), q_nb))


class FcAttitudeEstimator:
    """Camera attitude of mode ``joints_fc``: ``history`` as the AHRS's, fed by FC and gimbal samples."""

    def __init__(self, config: AttitudeConfig, declination_rad: float = 0.0) -> None:
        # The FC's EKF yaw is already true: the site's declination is not added (kept for the interface).
        del declination_rad
        self.config = config
        self.history = AttitudeHistory(config.history_s)
        self._vehicle_t: deque[int] = deque()
        self._vehicle_q: deque[NDArray[np.float64]] = deque()
        self._vehicle_var: deque[float] = deque()
        self._heading = HeadingSmoother(config.fc_heading_smoothing_s)
        self._pending: deque[GimbalAttitude] = deque()
        self._previous: tuple[int, NDArray[np.float64]] | None = None
        self._latest: CameraAttitude | None = None
        self.composed = 0
        self.dropped = 0  # gimbal samples the FC's attitude never bracketed
        self.unsupported = 0  # frame pairs compose() does not define

    @property
    def latest(self) -> CameraAttitude | None:
        return self._latest

    def update(self, sample: ImuSample) -> CameraAttitude | None:
        """No IMU enters this mode (an STM32 board's samples are ignored): None."""
        del sample
        return None

    def on_vehicle(self, vehicle: VehicleQuaternion) -> list[CameraAttitude]:
        """The FC's attitude; returns the gimbal samples it lets be composed."""
        if self._vehicle_t and vehicle.t_ns <= self._vehicle_t[-1]:
            return []
        q = quat.normalize(np.asarray(vehicle.q_nb, dtype=float))
        q = with_heading(q, self._heading.update(vehicle.t_ns, q, vehicle.rate_rad_s))
        if self._vehicle_q and float(np.dot(q, self._vehicle_q[-1])) < 0.0:
            q = -q  # the same rotation, on the side slerp takes the short way from
        self._vehicle_t.append(vehicle.t_ns)
        self._vehicle_q.append(q)
        self._vehicle_var.append(vehicle.compass_variance)
        while len(self._vehicle_t) > 2 and vehicle.t_ns - self._vehicle_t[0] > _VEHICLE_HISTORY_NS:
            self._vehicle_t.popleft(), self._vehicle_q.popleft(), self._vehicle_var.popleft()
        return self._drain()

    def on_gimbal(self, gimbal: GimbalAttitude) -> list[CameraAttitude]:
        """A gimbal sample: composed now if the FC's attitude brackets it, else when it does."""
        if self._pending and gimbal.t_ns <= self._pending[-1].t_ns:
            return []
        self._pending.append(gimbal)
        while self._pending and gimbal.t_ns - self._pending[0].t_ns > _MAX_WAIT_NS:
            self._pending.popleft()
            self.dropped += 1
        return self._drain()

    def vehicle_at(self, t_ns: int) -> tuple[NDArray[np.float64], float] | None:
        """``(q_nb, compass_variance)`` slerped to ``t_ns``; None outside the FC samples (never extrapolated)."""
        ts = self._vehicle_t
        if not ts or t_ns < ts[0] or t_ns > ts[-1]:
            return None
        k = bisect.bisect_left(ts, t_ns)
        if ts[k] == t_ns:
            return self._vehicle_q[k], self._vehicle_var[k]
        f = (t_ns - ts[k - 1]) / (ts[k] - ts[k - 1])
        return quat.slerp(self._vehicle_q[k - 1], self._vehicle_q[k], f), self._vehicle_var[k]

    def _drain(self) -> list[CameraAttitude]:
        out = []
        while self._pending and self._vehicle_t and self._pending[0].t_ns <= self._vehicle_t[-1]:
            gimbal = self._pending.popleft()
            vehicle = self.vehicle_at(gimbal.t_ns)
            if vehicle is None:  # older than the FC's history
                self.dropped += 1
                continue
            attitude = self._push(gimbal, *vehicle)
            if attitude is not None:
                out.append(attitude)
        return out

    def _push(
        self, gimbal: GimbalAttitude, q_nb: NDArray[np.float64], compass_variance: float
    ) -> CameraAttitude | None:
        R_nc = compose(gimbal, q_nb)
        if R_nc is None:
            self.unsupported += 1
            return None
        sigmas = self._sigmas(gimbal, R_nc, compass_variance)
        self.history.push(gimbal.t_ns, R_nc, sigmas)
        self._previous = (gimbal.t_ns, R_nc)
        self.composed += 1
        self._latest = attitude_message(gimbal.t_ns, R_nc, sigmas)
        return self._latest

    def _sigmas(
        self, gimbal: GimbalAttitude, R_nc: NDArray[np.float64], compass_variance: float
    ) -> tuple[float, float, float]:
        """``(tilt, azimuth, roll)`` 1-sigmas: FC heading, gimbal angle, rate x timing, in quadrature."""
        cfg = self.config
        sigma_gimbal = math.radians(cfg.gimbal_angle_sigma_deg)
        sigma_fc_tilt = math.radians(cfg.fc_tilt_sigma_deg) if gimbal.tilt_frame == "vehicle" else 0.0
        sigma_heading = heading_sigma_rad(cfg, compass_variance)
        rate_tilt = rate_azimuth = 0.0
        sigma_t = cfg.time_alignment_sigma_ms * 1e-3
        if self._previous is not None and gimbal.t_ns > self._previous[0]:
            # Over no less than the timing's sigma: samples a datagram burst stamped 1 ns apart
            # (siyi_link keeps stamps increasing) would turn one 0.1 deg step into 10^5 deg/s, a
            # sigma of thousands of degrees that the landmark attitude then held for good.
            dt_s = max((gimbal.t_ns - self._previous[0]) / _NS, sigma_t)
            _, tilt0, az0 = camera_angles(self._previous[1])
            _, tilt1, az1 = camera_angles(R_nc)
            rate_tilt = abs(tilt1 - tilt0) / dt_s
            rate_azimuth = abs(wrap_pi(az1 - az0)) / dt_s
        tilt = math.hypot(sigma_gimbal, sigma_fc_tilt, rate_tilt * sigma_t)
        azimuth = math.hypot(sigma_heading, sigma_gimbal, rate_azimuth * sigma_t)
        roll = math.hypot(sigma_gimbal, sigma_fc_tilt)
        return tilt, azimuth, roll
