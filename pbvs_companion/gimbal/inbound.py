"""Physical-range checks on the gimbal's sensor values, at the link boundary (pure).

A CRC-valid frame proves only that its bytes arrived as sent: a broken MCU or sensor (a NaN from
a failed division, a byte-swapped float, an unplugged I2C sensor) still sends values no sensor
can report. Each sample is checked here before it becomes a host-time message; one that fails is
refused with a reason (``"imu.gyro: out of range"``) that the link counts, and is never delivered.
The decoder already refuses non-finite values (``value_errors``); they are checked here again so
that this contract holds for any source of wire messages.

Limits are the gimbal's sensors' full scales (sim/gimbal_sensors.py: MPU6500, LSM303D, MS5611) with
10 % margin, since a saturated axis reads full scale plus its offset, never far past it.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

from pbvs_companion.gimbal.protocol import WireBaro, WireImu, WireJoints

_MARGIN = 1.1
_G_M_S2 = 9.80665
# MPU6500 at its widest ranges: +-16 g, +-2000 deg/s, per axis.
MAX_ACCEL_M_S2 = 16.0 * _G_M_S2 * _MARGIN
MAX_GYRO_RAD_S = math.radians(2000.0) * _MARGIN
# LSM303D at its widest range, +-12 gauss per axis (Earth's field is 25-65 uT).
MAX_MAG_UT = 1200.0 * _MARGIN
# 30 kPa is about 9 km in the ISA, above any ceiling this daemon serves; 120 kPa is the MS5611's top.
MIN_PRESSURE_PA = 30_000.0
MAX_PRESSURE_PA = 120_000.0
# Die temperatures the sensors report at all (their specified ranges are within -40..125 C).
MIN_TEMPERATURE_C = -60.0
MAX_TEMPERATURE_C = 125.0


def _vector(name: str, values: Iterable[float], limit: float) -> str | None:
    values = tuple(values)
    if not all(math.isfinite(v) for v in values):
        return f"{name}: non-finite"
    if any(abs(v) > limit for v in values):
        return f"{name}: out of range"
    return None


def _scalar(name: str, value: float, low: float, high: float) -> str | None:
    if not math.isfinite(value):
        return f"{name}: non-finite"
    if not low <= value <= high:
        return f"{name}: out of range"
    return None


def check(event: object) -> str | None:
    """Why this decoded sample cannot be (a short reason), or None if every value is physical."""
    if isinstance(event, WireImu):
        return (
            _vector("imu.accel", event.accel_m_s2, MAX_ACCEL_M_S2)
            or _vector("imu.gyro", event.gyro_rad_s, MAX_GYRO_RAD_S)
            or _vector("imu.mag", event.mag_ut, MAX_MAG_UT)
            or _scalar("imu.temperature", event.temperature_c, MIN_TEMPERATURE_C, MAX_TEMPERATURE_C)
        )
    if isinstance(event, WireBaro):
        return _scalar("baro.pressure", event.pressure_pa, MIN_PRESSURE_PA, MAX_PRESSURE_PA) or _scalar(
            "baro.temperature", event.temperature_c, MIN_TEMPERATURE_C, MAX_TEMPERATURE_C
        )
    if isinstance(event, WireJoints):
        # Encoders may report a multi-turn yaw: only a non-finite angle is impossible.
        return _vector("joints", (event.yaw_rad, event.pitch_rad, event.roll_rad), math.inf)
    return None
