"""The gimbal head's sensors from truth: camera attitude and rate, IMU, magnetometer, barometer.

Readings are in the camera frame (docs/conventions.md); used by the emulator and the fixtures.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.atmosphere import GRAVITY_M_S2, altitude_pressure_pa
from pbvs_companion.model.declination import magnetic_field_ned_ut
from pbvs_companion.model.rotation import Matrix3, body_to_ned, camera_in_body, rot_y, rot_z

GRAVITY_NED_M_S2 = np.array([0.0, 0.0, GRAVITY_M_S2])
IDENTITY_3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True, slots=True)
class BodyState:
    """Truth of the UAV body at one instant.

    ``R_nb`` (3, 3) body to NED; ``omega_b_rad_s`` (3,) body rate in the body frame;
    ``accel_ned_m_s2`` (3,) kinematic acceleration in NED (zero at rest, not specific force);
    ``lat_deg``/``lon_deg``/``alt_m`` (MSL) where the gimbal is, for the field and the pressure.
    """

    R_nb: Matrix3
    omega_b_rad_s: NDArray[np.float64]
    accel_ned_m_s2: NDArray[np.float64]
    lat_deg: float
    lon_deg: float
    alt_m: float


class BodyTruth(Protocol):
    """Anything that tells the emulator where the body is; the simulator implements this."""

    def body_state(self, t_s: float) -> BodyState:
        """The body state ``t_s`` seconds after the emulator started."""
        ...


@dataclass(frozen=True, slots=True)
class StaticMount:
    """A level, motionless mount at a fixed heading (the default truth)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    heading_rad: float = 0.0
    _R_nb: Matrix3 = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_R_nb", body_to_ned(0.0, 0.0, self.heading_rad))

    def body_state(self, t_s: float) -> BodyState:
        return BodyState(self._R_nb, np.zeros(3), np.zeros(3), self.lat_deg, self.lon_deg, self.alt_m)


def joint_rate_to_body(joints_rad: NDArray[np.float64], joint_rates_rad_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Angular velocity (3,) of the camera relative to the body, in body axes, from joint rates.

    ``R_bc = Rz(yaw) Ry(pitch) Rx(roll) R_FORWARD``: the yaw axis is body z, the pitch axis is y
    after yaw, the roll axis is x after yaw and pitch.
    """
    yaw, pitch, _ = joints_rad
    Rz = rot_z(float(yaw))
    Rzy = Rz @ rot_y(float(pitch))
    return (
        joint_rates_rad_s[0] * np.array([0.0, 0.0, 1.0])
        + joint_rates_rad_s[1] * Rz[:, 1]
        + joint_rates_rad_s[2] * Rzy[:, 0]
    )


def camera_kinematics(
    body: BodyState, joints_rad: NDArray[np.float64], joint_rates_rad_s: NDArray[np.float64]
) -> tuple[Matrix3, NDArray[np.float64]]:
    """``(R_nc, omega_c_rad_s)``: camera attitude and its angular rate in camera axes."""
    R_bc = camera_in_body(float(joints_rad[0]), float(joints_rad[1]), float(joints_rad[2]))
    R_nc = body.R_nb @ R_bc
    omega_b = body.omega_b_rad_s + joint_rate_to_body(joints_rad, joint_rates_rad_s)
    return R_nc, R_bc.T @ omega_b


@dataclass(frozen=True, slots=True)
class SensorErrors:
    """Noise (1-sigma, white), biases and offsets of the gimbal head sensors; radians inside."""

    accel_noise_m_s2: float = 0.0
    gyro_noise_rad_s: float = 0.0
    gyro_bias_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mag_noise_ut: float = 0.0
    hard_iron_ut: tuple[float, float, float] = (0.0, 0.0, 0.0)
    baro_noise_pa: float = 0.0
    temperature_c: float = 35.0
    # W in the calibration W (m_raw - b): the raw reading is W^-1 m + b.
    soft_iron: tuple[tuple[float, float, float], ...] = IDENTITY_3


ImuReading = tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]


class SensorModel:
    """Ideal readings from truth, plus :class:`SensorErrors` drawn from ``rng``."""

    def __init__(self, errors: SensorErrors, date: dt.date, rng: np.random.Generator) -> None:
        self.errors = errors
        self.date = date
        self._rng = rng
        soft = np.asarray(errors.soft_iron, dtype=float)
        self._soft_inv = None if np.array_equal(soft, np.eye(3)) else np.linalg.inv(soft)

    def field_ned_ut(self, body: BodyState) -> NDArray[np.float64]:
        return np.asarray(magnetic_field_ned_ut(body.lat_deg, body.lon_deg, self.date, body.alt_m))

    def imu(self, body: BodyState, R_nc: Matrix3, omega_c_rad_s: NDArray[np.float64]) -> ImuReading:
        """``(accel_m_s2, gyro_rad_s, mag_ut)`` in the camera frame, each (3,)."""
        return self.camera_imu(R_nc, omega_c_rad_s, body.accel_ned_m_s2, self.field_ned_ut(body))

    def camera_imu(
        self,
        R_nc: Matrix3,
        omega_c_rad_s: NDArray[np.float64],
        accel_ned_m_s2: NDArray[np.float64],
        field_ned_ut: NDArray[np.float64],
    ) -> ImuReading:
        """:meth:`imu` for a camera whose kinematic acceleration (NED) and field are given directly."""
        e = self.errors
        n = self._rng.standard_normal(9)
        specific_force_c = R_nc.T @ (accel_ned_m_s2 - GRAVITY_NED_M_S2)
        accel = specific_force_c + e.accel_noise_m_s2 * n[0:3]
        gyro = omega_c_rad_s + np.asarray(e.gyro_bias_rad_s) + e.gyro_noise_rad_s * n[3:6]
        mag_c = R_nc.T @ field_ned_ut
        if self._soft_inv is not None:
            mag_c = self._soft_inv @ mag_c
        mag = mag_c + np.asarray(e.hard_iron_ut) + e.mag_noise_ut * n[6:9]
        return accel, gyro, mag

    def baro_pa(self, body: BodyState) -> float:
        return altitude_pressure_pa(body.alt_m) + self.errors.baro_noise_pa * float(self._rng.standard_normal())

    def temperature_c(self) -> float:
        return self.errors.temperature_c + 0.05 * float(self._rng.standard_normal())


def gyro_bias_rad_s(gyro_bias_deg_s: tuple[float, float, float]) -> tuple[float, float, float]:
    return (
        math.radians(gyro_bias_deg_s[0]),
        math.radians(gyro_bias_deg_s[1]),
        math.radians(gyro_bias_deg_s[2]),
    )
