"""The flight-controller link, GNSS monitor and outputs (docs/flight-controller.md)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator, model_validator

from pbvs_companion.config._base import Section, non_negative, positive

_ENDPOINT_RE = re.compile(r"^(serial:[^:]+(:\d+)?|(udpin|udpout|tcp):[^:]+:\d{1,5})$")
# What a UART can be set to (Linux termios reaches 4 Mbaud; a few USB adapters 12 Mbaud).
_MIN_BAUD, _MAX_BAUD = 1200, 12_000_000
# The autopilots' EKF delay buffers (docs/flight-controller.md): ArduPilot 250 ms, PX4 300 ms.
_MAX_FIX_AGE_MS = {"gps_input": 250.0, "vision_position": 250.0, "global_position_sensor": 300.0}
# ArduPilot counts a GPS_INPUT gap over 245 ms as delayed: slower than this, every one is.
_MIN_GPS_INPUT_RATE_HZ = 5.0


def check_endpoint(value: str) -> str:
    """A MAVLink endpoint string, or ValueError saying what it should look like."""
    if not _ENDPOINT_RE.match(value):
        raise ValueError("expected serial:DEVICE[:BAUD], udpin:HOST:PORT, udpout:HOST:PORT or tcp:HOST:PORT")
    number = int(value.rsplit(":", 1)[1]) if value.count(":") >= 2 else None
    if value.startswith("serial:"):
        if number is not None and not _MIN_BAUD <= number <= _MAX_BAUD:
            raise ValueError(f"baud rate must be {_MIN_BAUD}-{_MAX_BAUD}")
    elif number is None or not 0 < number < 65536:
        raise ValueError("port must be 1-65535")
    return value


_RATE_Z2_MAX = 30.0


class IntegrityConfig(Section):
    """The GNSS integrity test: each GNSS fix against PBVS, a CUSUM of the disagreement (docs/integrity.md)."""

    enabled: bool = True
    hacc_floor_m: float = positive(1.0, le=100.0, description="GNSS 1-sigma per axis is max(h_acc, this)")
    vel_acc_floor_m_s: float = positive(0.3, le=20.0, description="GNSS velocity 1-sigma per axis at least this")
    velocity_window_s: float = positive(
        1.0, le=10.0, description="the GNSS velocity is tested against the slope of PBVS's positions over this long"
    )
    velocity_sigma_m_s: float = positive(
        0.1, le=10.0, description="honest disagreement of the two velocities beyond their own noise (1 sigma per axis)"
    )
    latency_s: float = non_negative(
        0.1, le=2.0, description="GPS_RAW_INT arrives this long after its fix; |v| * this is added to the sigma"
    )
    pair_window_s: float = positive(1.0, le=5.0, description="PBVS is carried at most this far to a GNSS fix")
    k: float = positive(5.0, le=100.0, description="CUSUM reference value (z^2 per second)")
    h_watch: float = positive(0.4, le=1000.0, description="watch level: GNSS suspect, nothing learns from it")
    h_alarm: float = positive(1.0, le=1000.0, description="alarm level: PBVS takes over")
    window_s: float = positive(1.0, le=10.0, description="the position difference is averaged over this long")
    z2_max: float = positive(10.0, le=1000.0, description="each sample's z^2 clipped here: no single outlier alarms")
    arm_s: float = non_negative(
        5.0, le=3600.0, description="the test acts only once PBVS has agreed with GNSS this long (a proven PBVS)"
    )
    rollback_s: float = non_negative(
        10.0, le=600.0, description="learning rolls back this long before the CUSUM left zero"
    )
    rate_enabled: bool = Field(default=True, description="the drift-rate test: a fix walked away steadily")
    rate_k: float = positive(8.0, le=1000.0, description="drift-rate CUSUM reference value (z^2 per second)")
    rate_h_alarm: float = positive(2.0, le=1000.0, description="drift-rate alarm level")
    rate_window_s: float = positive(5.0, le=60.0, description="the slope of the difference is fitted over this long")
    rate_sigma_m_s: float = positive(
        0.1, le=10.0, description="an honest receiver's error wanders this fast (1 sigma per axis)"
    )
    rate_position_z2_min: float = non_negative(
        1.0, le=100.0, description="a slope counts only while the difference's own z^2 is at least this"
    )
    agree_z2: float = positive(9.21, le=1000.0, description="release: every z^2 below this (chi2 2 dof, 99 %)")
    repeat_window_s: float = positive(
        60.0, le=3600.0, description="an engage this soon after a release doubles the dwell"
    )
    max_release_dwell_s: float = positive(60.0, le=3600.0)

    @model_validator(mode="after")
    def _levels(self) -> IntegrityConfig:
        if not self.h_watch < self.h_alarm:
            raise ValueError("integrity.h_watch must be below h_alarm")
        if not self.z2_max > self.k:
            raise ValueError("integrity.z2_max must be above k")
        if not self.rate_k < _RATE_Z2_MAX:
            raise ValueError(f"integrity.rate_k must be below {_RATE_Z2_MAX:g} (each slope's z^2 is clipped there)")
        return self


class GnssMonitorConfig(Section):
    """When PBVS takes over from the FC's GNSS, and when it hands back (hysteresis + dwell)."""

    hdop_engage: float = positive(10.0, le=99.0)
    hdop_release: float = positive(5.0, le=99.0)
    hacc_engage_m: float = positive(5.0, le=1000.0)
    hacc_release_m: float = positive(2.5, le=1000.0)
    release_dwell_s: float = non_negative(5.0, le=600.0)
    engage_dwell_s: float = non_negative(0.5, le=60.0, description="bad GNSS must persist this long")
    min_dwell_s: float = non_negative(3.0, le=600.0, description="minimum time in either state")
    gnss_timeout_s: float = positive(2.0, le=60.0, description="no GPS_RAW_INT this long = GNSS lost")
    shadow_log_interval_s: float = positive(30.0, le=3600.0)
    shadow_pair_window_ms: float = positive(200.0, le=2000.0)
    integrity: IntegrityConfig = IntegrityConfig()

    @model_validator(mode="after")
    def _hysteresis(self) -> GnssMonitorConfig:
        if self.hdop_release >= self.hdop_engage:
            raise ValueError("hdop_release must be below hdop_engage")
        if self.hacc_release_m >= self.hacc_engage_m:
            raise ValueError("hacc_release_m must be below hacc_engage_m")
        return self


class GpsInputConfig(Section):
    """GPS_INPUT specifics (ArduPilot GPSn_TYPE=14)."""

    gps_id: int = Field(default=1, ge=0, le=1, description="must equal the GPS instance: 0 = GPS1, 1 = GPS2")
    uere_m: float = positive(1.0, le=100.0, description="hdop = horiz_accuracy / uere_m")
    satellites_healthy: int = Field(default=10, ge=0, le=99, description="satellites_visible sent with fix_type 3")


class HandoverConfig(Section):
    """How engaging/releasing avoids presenting the EKF with a position step."""

    switch: Literal["auto", "none", "gps_primary", "source_set"] = "auto"
    blend_s: float = non_negative(8.0, le=120.0, description="offset decays to zero over this time")
    engaged_source_set: int = Field(default=2, ge=1, le=3)
    normal_source_set: int = Field(default=1, ge=1, le=3)
    primary_gnss_instance: int = Field(default=0, ge=0, le=1)

    @model_validator(mode="after")
    def _switches(self) -> HandoverConfig:
        if self.switch == "source_set" and self.engaged_source_set == self.normal_source_set:
            raise ValueError("engaged_source_set equals normal_source_set: the switch would change nothing")
        return self


class OutputConfig(Section):
    mode: Literal["gps_input", "vision_position", "global_position_sensor"] = "gps_input"
    rate_hz: float = positive(10.0, le=100.0)
    max_fix_age_ms: float = positive(250.0, le=2000.0)
    send_while_gnss_good: bool = Field(default=True, description="keep feeding the FC in shadow mode")
    vision_speed: bool = Field(default=True, description="send VISION_SPEED_ESTIMATE with each VPE")
    gnss_passthrough: bool = Field(
        default=True,
        description="ArduPilot: feed the FC's own GNSS to the PBVS input (GPS2 / VPE) until PBVS has a usable fix, "
        "so that the arming checks pass on the ground; never while GNSS is judged bad",
    )
    # PX4 main: EKF2_AGP0_ID 0 disables the slot, so 0 would be sent and silently never fused.
    sensor_id: int = Field(
        default=1,
        ge=1,
        le=255,
        description="GLOBAL_POSITION_SENSOR id: EKF2_AGP0_ID (px4-global_position_sensor.params)",
    )
    gps_input: GpsInputConfig = GpsInputConfig()
    handover: HandoverConfig = HandoverConfig()

    @model_validator(mode="after")
    def _what_the_fc_accepts(self) -> OutputConfig:
        limit_ms = _MAX_FIX_AGE_MS[self.mode]
        if self.max_fix_age_ms > limit_ms:
            raise ValueError(
                f"max_fix_age_ms {self.max_fix_age_ms:g} is beyond the {limit_ms:g} ms the autopilot's EKF "
                f"buffers for {self.mode}: an older fix is fused at the wrong time or dropped"
            )
        if self.mode == "gps_input" and self.rate_hz < _MIN_GPS_INPUT_RATE_HZ:
            raise ValueError(f"rate_hz below {_MIN_GPS_INPUT_RATE_HZ:g}: ArduPilot counts every GPS_INPUT as delayed")
        if (
            self.mode == "gps_input"
            and self.handover.switch == "gps_primary"
            and self.gps_input.gps_id == self.handover.primary_gnss_instance
        ):
            raise ValueError("handover.switch = gps_primary needs gps_input.gps_id != handover.primary_gnss_instance")
        if (
            self.mode == "vision_position"
            and self.handover.switch == "auto"
            and self.handover.engaged_source_set == self.handover.normal_source_set
        ):
            raise ValueError("handover.engaged_source_set equals normal_source_set: the switch would change nothing")
        return self


class StreamConfig(Section):
    """Message rates requested from the FC with MAV_CMD_SET_MESSAGE_INTERVAL."""

    gps_raw_int_hz: float = positive(5.0, le=50.0)
    system_time_hz: float = positive(1.0, le=50.0)
    attitude_hz: float = positive(10.0, le=100.0)
    global_position_int_hz: float = positive(
        10.0,
        le=50.0,
        description="the EKF velocity the position filter fuses: a sample must follow a frame's exposure within its latency",
    )
    home_position_hz: float = positive(0.5, le=10.0)
    gps_global_origin_hz: float = positive(0.5, le=10.0)
    ekf_status_report_hz: float = positive(1.0, le=10.0)
    attitude_quaternion_hz: float = Field(
        default=50.0, ge=50.0, le=200.0, description='the vehicle attitude of attitude.mode "joints_fc"'
    )
    scaled_pressure_hz: float = Field(
        default=10.0, ge=10.0, le=50.0, description='the FC barometer: the height of attitude.mode "joints_fc"'
    )


class OperatorConfig(Section):
    """The ground station's side (docs/operator.md): telemetry rate, who may command the companion."""

    telemetry_rate_hz: float = non_negative(1.0, le=10.0, description="NAMED_VALUE_FLOAT rate; 0: none")
    # The autopilot's own system is always allowed too (an RC switch it forwards).
    command_sysids: tuple[int, ...] = Field(default=(255,), max_length=16)

    @field_validator("command_sysids")
    @classmethod
    def _sysids(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if any(not 1 <= s <= 255 for s in value):
            raise ValueError("system ids are 1-255")
        return value


class LandingTargetConfig(Section):
    """LANDING_TARGET for ArduPilot's precision landing (PLND_TYPE = 1) from the landing pad's fixes."""

    enabled: bool = Field(default=False, description="send LANDING_TARGET while the pad is in view")
    landmark_id: int | None = Field(
        default=None, ge=0, le=4095, description="the pad's ArUco id; left out: the first landmark of site"
    )
    rate_hz: float = positive(10.0, le=50.0, description="at most this often (ArduPilot times out after 2 s)")
    # AC_PrecLand turns the body vector into NED with its attitude PLND_LAG before the arrival,
    # whatever the stamp: the daemon gives it in the body frame of then, carried on from the exposure.
    plnd_lag_ms: float = Field(
        default=100.0, ge=20.0, le=250.0, description="ArduCopter's PLND_LAG, the same value (ms)"
    )
    max_age_ms: float = positive(
        400.0, le=1000.0, description="a target whose sight (exposure to now) is older than this is not sent"
    )


class FcConfig(Section):
    endpoint: str = Field(default="serial:/dev/ttyAMA0:921600", min_length=1)
    signing_key_file: Path | None = None
    signing_link_id: int = Field(default=0, ge=0, le=255)
    source_system: int = Field(default=1, ge=1, le=255)
    source_component: int = Field(default=191, ge=1, le=255)
    target_system: int = Field(default=0, ge=0, le=255, description="0 = lock onto the first autopilot heard")
    link_timeout_s: float = positive(3.0, le=60.0)
    reconnect_backoff_max_s: float = positive(5.0, le=300.0)
    set_origin_if_missing: bool = True
    gnss: GnssMonitorConfig = GnssMonitorConfig()
    output: OutputConfig = OutputConfig()
    streams: StreamConfig = StreamConfig()
    operator: OperatorConfig = OperatorConfig()
    landing_target: LandingTargetConfig = LandingTargetConfig()

    _endpoint = field_validator("endpoint")(check_endpoint)
