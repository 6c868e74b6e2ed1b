"""The gimbal's sensor values are checked against what its sensors can report at all."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pbvs_companion.gimbal import inbound
from pbvs_companion.gimbal.protocol import WireBaro, WireImu, WireJoints, WireStatus

_GOOD_IMU = WireImu(0, (0.1, -0.2, 9.8), (0.01, 0.0, -0.02), (20.0, -5.0, 40.0), 35.0)
_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])


def _imu(**fields: object) -> WireImu:
    values = {name: getattr(_GOOD_IMU, name) for name in WireImu.__slots__}
    values.update(fields)
    return WireImu(**values)  # type: ignore[arg-type]


def test_nominal_samples_pass() -> None:
    assert inbound.check(_GOOD_IMU) is None
    assert inbound.check(WireBaro(0, 101_325.0, 20.0)) is None
    assert inbound.check(WireJoints(0, 7.0, -0.5, 0.1)) is None  # a multi-turn yaw is possible
    assert inbound.check(WireStatus(0, 1, 0, math.inf, 0)) is None


@given(
    accel=st.tuples(*[st.floats(-inbound.MAX_ACCEL_M_S2, inbound.MAX_ACCEL_M_S2)] * 3),
    gyro=st.tuples(*[st.floats(-inbound.MAX_GYRO_RAD_S, inbound.MAX_GYRO_RAD_S)] * 3),
    mag=st.tuples(*[st.floats(-inbound.MAX_MAG_UT, inbound.MAX_MAG_UT)] * 3),
    temperature=st.floats(inbound.MIN_TEMPERATURE_C, inbound.MAX_TEMPERATURE_C),
)
def test_any_value_within_full_scale_passes(
    accel: tuple[float, float, float],
    gyro: tuple[float, float, float],
    mag: tuple[float, float, float],
    temperature: float,
) -> None:
    assert inbound.check(WireImu(0, accel, gyro, mag, temperature)) is None


_LIMITS = {
    "accel_m_s2": ("imu.accel", inbound.MAX_ACCEL_M_S2),
    "gyro_rad_s": ("imu.gyro", inbound.MAX_GYRO_RAD_S),
    "mag_ut": ("imu.mag", inbound.MAX_MAG_UT),
}


@given(
    field=st.sampled_from(sorted(_LIMITS)),
    axis=st.integers(0, 2),
    excess=st.one_of(_NON_FINITE, st.floats(1e-3, 1e30)),
    sign=st.sampled_from([1.0, -1.0]),
)
def test_a_vector_axis_past_full_scale_or_non_finite_is_refused(
    field: str, axis: int, excess: float, sign: float
) -> None:
    name, limit = _LIMITS[field]
    vector = list(getattr(_GOOD_IMU, field))
    vector[axis] = sign * (limit + excess)
    expected = "out of range" if math.isfinite(excess) else "non-finite"
    assert inbound.check(_imu(**{field: tuple(vector)})) == f"{name}: {expected}"


@pytest.mark.parametrize(
    ("sample", "reason"),
    [
        (_imu(accel_m_s2=(0.0, 0.0, 17 * 9.81 * 1.1)), "imu.accel: out of range"),
        (_imu(gyro_rad_s=(math.radians(2300.0), 0.0, 0.0)), "imu.gyro: out of range"),
        (_imu(mag_ut=(0.0, -1400.0, 0.0)), "imu.mag: out of range"),
        (_imu(temperature_c=130.0), "imu.temperature: out of range"),
        (_imu(temperature_c=-70.0), "imu.temperature: out of range"),
        (_imu(temperature_c=math.nan), "imu.temperature: non-finite"),
        (WireBaro(0, 0.0, 20.0), "baro.pressure: out of range"),
        (WireBaro(0, -101_325.0, 20.0), "baro.pressure: out of range"),
        (WireBaro(0, 29_000.0, 20.0), "baro.pressure: out of range"),
        (WireBaro(0, 121_000.0, 20.0), "baro.pressure: out of range"),
        (WireBaro(0, math.inf, 20.0), "baro.pressure: non-finite"),
        (WireBaro(0, 101_325.0, 200.0), "baro.temperature: out of range"),
        (WireJoints(0, 0.0, math.nan, 0.0), "joints: non-finite"),
        (WireJoints(0, -math.inf, 0.0, 0.0), "joints: non-finite"),
    ],
)
def test_impossible_samples_are_refused_with_their_reason(sample: object, reason: str) -> None:
    assert inbound.check(sample) == reason


@given(pressure_pa=st.floats(inbound.MIN_PRESSURE_PA, inbound.MAX_PRESSURE_PA), temperature_c=st.floats(-60, 125))
def test_any_pressure_of_flight_passes(pressure_pa: float, temperature_c: float) -> None:
    assert inbound.check(WireBaro(0, pressure_pa, temperature_c)) is None


_ANY_FLOAT = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(-200.0, 200.0), st.integers(-5, 5))
_ANY_VEC = st.one_of(st.tuples(_ANY_FLOAT, _ANY_FLOAT, _ANY_FLOAT), st.lists(_ANY_FLOAT, min_size=3, max_size=3))


@settings(max_examples=60, deadline=None)
@given(accel=_ANY_VEC, gyro=_ANY_VEC, mag=_ANY_VEC, temperature=_ANY_FLOAT, pressure=_ANY_FLOAT, angles=_ANY_VEC)
def test_the_one_pass_check_says_what_the_range_table_says(
    accel: tuple[float, ...],
    gyro: tuple[float, ...],
    mag: tuple[float, ...],
    temperature: float,
    pressure: float,
    angles: tuple[float, ...],
) -> None:
    """The per-message fast path against the table's reasons, range by range (pbvs_companion.inbound)."""
    events = (
        WireImu(0, accel, gyro, mag, temperature),  # type: ignore[arg-type]
        WireBaro(0, pressure, temperature),
        WireJoints(0, *angles),
    )
    for event in events:
        expected = None
        for label, fields, lo, hi in inbound.RANGES[type(event)]:
            value = tuple(getattr(event, f) for f in fields) if isinstance(fields, tuple) else getattr(event, fields)
            if (expected := inbound.range_reason(label, value, lo, hi)) is not None:
                break
        assert inbound.check(event) == expected
