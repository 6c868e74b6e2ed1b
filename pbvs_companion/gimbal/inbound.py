"""Physical-range checks on the gimbal's sensor values, at the link boundary (pure); see docs/gimbal-protocol.md.

Each decoded sample is checked against :data:`RANGES` before it becomes a host-time message
(pbvs_companion/inbound.py gives the reasons, as at the FC boundary); one that fails is refused
with its reason and never delivered. Limits are the sensors' full scales with 10 % margin, since a
saturated axis reads full scale plus its offset, never far past it.
"""

from __future__ import annotations

import math

from pbvs_companion.gimbal.protocol import WireBaro, WireImu, WireJoints
from pbvs_companion.inbound import range_reason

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


Range = tuple[str, str | tuple[str, ...], float, float]  # reason label, field(s), low, high
_TEMPERATURE = (MIN_TEMPERATURE_C, MAX_TEMPERATURE_C)
RANGES: dict[type, tuple[Range, ...]] = {
    WireImu: (
        ("imu.accel", "accel_m_s2", -MAX_ACCEL_M_S2, MAX_ACCEL_M_S2),
        ("imu.gyro", "gyro_rad_s", -MAX_GYRO_RAD_S, MAX_GYRO_RAD_S),
        ("imu.mag", "mag_ut", -MAX_MAG_UT, MAX_MAG_UT),
        ("imu.temperature", "temperature_c", *_TEMPERATURE),
    ),
    WireBaro: (
        ("baro.pressure", "pressure_pa", MIN_PRESSURE_PA, MAX_PRESSURE_PA),
        ("baro.temperature", "temperature_c", *_TEMPERATURE),
    ),
    # Encoders may report a multi-turn yaw: only a non-finite angle is impossible.
    WireJoints: (("joints", ("yaw_rad", "pitch_rad", "roll_rad"), -math.inf, math.inf),),
}


def _flat(ranges: tuple[Range, ...]) -> tuple[tuple[str, float, float], ...]:
    return tuple(
        (f, lo, hi) for _label, fields, lo, hi in ranges for f in (fields if isinstance(fields, tuple) else (fields,))
    )


# Each kind's fields with their limits, one row a field: the per-message common case (every value
# physical) is one pass over these, and only a sample that fails it is taken through RANGES for
# its reason. Some 360 messages a second pass here.
_FLAT = {kind: _flat(ranges) for kind, ranges in RANGES.items()}
_isfinite = math.isfinite


def check(event: object) -> str | None:
    """Why this decoded sample cannot be (a short reason), or None if every value is physical."""
    flat = _FLAT.get(type(event))
    if flat is None:
        return None
    for field, lo, hi in flat:
        value = getattr(event, field)
        if type(value) is tuple:
            for v in value:
                if not (lo <= v <= hi and _isfinite(v)):
                    return _reason(event)
        elif type(value) is not float or not (lo <= value <= hi and _isfinite(value)):
            return _reason(event)  # (any other kind of value: the general check says)
    return None


def _reason(event: object) -> str | None:
    for label, fields, lo, hi in RANGES.get(type(event), ()):
        value = tuple(getattr(event, f) for f in fields) if isinstance(fields, tuple) else getattr(event, fields)
        reason = range_reason(label, value, lo, hi)
        if reason is not None:
            return reason
    return None
