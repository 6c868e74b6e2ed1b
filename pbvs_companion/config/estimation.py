"""Attitude, height and position estimation (docs/estimation.md)."""

from __future__ import annotations

from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from pbvs_companion.config._base import Section, non_negative, positive

_IDENTITY3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
# Near motors a magnetometer sees hundreds of uT of hard iron; the Earth's field is 25-65 uT.
HardIronUt = Annotated[float, Field(ge=-2000.0, le=2000.0)]
SoftIronElement = Annotated[float, Field(ge=-10.0, le=10.0)]
SoftIronRow = tuple[SoftIronElement, SoftIronElement, SoftIronElement]
# A soft-iron correction rescales an axis by a few tens of percent; one that squeezes an axis
# tenfold flattens the field it is meant to round, and a singular one loses the heading.
_SOFT_IRON_MAX_CONDITION = 10.0


class AttitudeConfig(Section):
    """Camera attitude: ``paper`` (Eq. 8-10, at rest only), ``ahrs`` (imufusion) or ``joints_fc``
    (the FC's attitude composed with the gimbal's angles, estimation/fc_attitude.py).

    The magnetometer is calibrated as ``m = mag_soft_iron @ (m_raw - mag_hard_iron_ut)``.
    """

    mode: Literal["paper", "ahrs", "joints_fc"] = "ahrs"
    gain: float = positive(0.3, le=10.0, description="imufusion complementary gain")
    acquire_gain: float = positive(0.5, le=10.0, description="gain for the first bias_acquire_s")
    acceleration_rejection_deg: float = non_negative(4.0, le=90.0)
    magnetic_rejection_deg: float = non_negative(10.0, le=90.0)
    recovery_trigger_period_s: float = non_negative(10.0, le=600.0)
    accel_lowpass_hz: float = positive(5.0, le=200.0, description="two first-order stages")
    bias_gain_per_s2: float = non_negative(0.02, le=10.0, description="gyro-bias integral gain")
    bias_acquire_s: float = non_negative(10.0, le=600.0, description="faster bias learning after start")
    bias_acquire_factor: float = Field(default=10.0, ge=1.0, le=100.0)
    max_gyro_bias_deg_s: float = positive(3.0, le=50.0)
    gyroscope_range_deg_s: float = positive(2000.0, le=10000.0)
    mag_hard_iron_ut: tuple[HardIronUt, HardIronUt, HardIronUt] = (0.0, 0.0, 0.0)
    mag_inflight_hard_iron: bool = Field(
        default=True, description="fit the residual hard iron in flight as the gimbal turns (hardiron.InflightHardIron)"
    )
    mag_residual_hard_iron_fraction: float = positive(
        0.006,
        le=0.2,
        description="the hard iron the calibration left, 1-sigma per axis as a fraction of the field: the "
        "in-flight fit's prior, and so the azimuth sigma before the gimbal has turned (1 % in any direction "
        "is 0.0058 per axis)",
    )
    mag_inflight_min_spread: float = positive(
        0.03,
        le=1.0,
        description="the in-flight fit is used once the field's directions spread this far over two axes "
        "(the second-largest eigenvalue's square root of their scatter; the stabilisation jitter alone "
        "reaches 0.03): raise it if the soft-iron calibration is poor, since over a small turn the field on "
        "an ellipsoid, not a sphere, moves the centre",
    )
    mag_noise_fraction: float = positive(
        0.005,
        le=0.1,
        description="the magnetometer's white noise per axis as a fraction of the field: the in-flight "
        "fit's noise model (its covariance, and the bias its own noise would cause, taken out)",
    )
    mag_soft_iron: tuple[SoftIronRow, SoftIronRow, SoftIronRow] = _IDENTITY3
    magnetometer: bool = Field(
        default=True,
        description="use the gimbal's magnetometer (ahrs mode); false: its field is ignored and the azimuth "
        "has no reference, so no single landmark's fix is fused: the position comes from resections only",
    )
    history_s: float = Field(
        default=5.0, ge=1.0, le=30.0, description="attitude kept this long: a vision template's rotation since then"
    )
    sigma_tilt_deg: float = positive(0.25, le=30.0, description="while aided")
    # Aided 1-sigmas are the RMS over flights, not the worst flight's: tools/ahrs_closed_loop.py
    # --external-accel fc, paper-field seeds 1-5: tilt 0.09-0.13 deg RMS (0.11 over all),
    # azimuth 0.13-0.35 deg (0.27 over all) with the in-flight hard-iron fit, 0.19-0.51 (0.42)
    # without (and gnss-dropout, whose route turns the gimbal too little for the fit: 0.28-0.60).
    sigma_tilt_aligned_deg: float = positive(
        0.12, le=30.0, description="while aided by the span-aligned FC-velocity reference"
    )
    sigma_azimuth_deg: float = positive(
        0.45,
        le=30.0,
        description="while aided, without the in-flight hard-iron fit (or in its first 0.5 s)",
    )
    # With the fit in use, what remains with the reference exact (the fit's own uncertainty is
    # added from its covariance): after the fit, paper-field seeds 1-4 flew 0.07-0.22 deg RMS in
    # 5-s bins, about 0.13 deg over all (tools/error_budget.py; the 0.27 deg above is whole flights).
    sigma_azimuth_fitted_deg: float = positive(
        0.15, le=30.0, description="while aided and the in-flight hard-iron fit is in use"
    )
    sigma_roll_deg: float = positive(0.3, le=30.0)
    innovation_tau_s: float = non_negative(
        1.0,
        le=60.0,
        description="smoothing of the magnetometer's disagreement added to the azimuth 1-sigma (the AHRS's "
        "lag while its gyro bias is learned); 0 = not added",
    )
    unaided_growth_deg_s: float = non_negative(0.05, le=10.0, description="sigma growth without aiding")
    gyro_trapezoid: bool = Field(default=True, description="integrate the mean of consecutive gyro samples")
    external_accel: Literal["off", "fc_velocity"] = Field(
        default="fc_velocity",
        description="reference the accelerometer to gravity alone, with the FC's velocity differentiated",
    )
    external_accel_align: bool = Field(
        default=True,
        description="compare the accelerometer over each velocity difference's own span, not the newest sample",
    )
    external_accel_timeout_s: float = positive(
        0.5, le=10.0, description="hold a set_external_acceleration value at most this long"
    )
    fc_heading_sigma_deg: float = positive(
        1.0,
        le=30.0,
        description="joints_fc: the FC's heading 1-sigma (a calibrated compass); raised by EKF_STATUS_REPORT's "
        "compass_variance above 0.5 in proportion",
    )
    fc_tilt_sigma_deg: float = positive(
        0.2, le=30.0, description="joints_fc: the FC's roll/pitch 1-sigma (used where the gimbal reports joints)"
    )
    gimbal_angle_sigma_deg: float = positive(
        0.1,
        le=30.0,
        description="joints_fc: the gimbal's reported angles' 1-sigma (SIYI reports 0.1 deg steps; a MAVLink "
        "gimbal's stabilisation reference)",
    )
    time_alignment_sigma_ms: float = non_negative(
        5.0, le=500.0, description="joints_fc: the gimbal's and the FC's stamps' 1-sigma against the frame's"
    )
    fc_heading_smoothing_s: float = non_negative(
        1.0,
        le=30.0,
        description="joints_fc: the FC's heading is carried on by its reported yaw rate and pulled to its "
        "reported heading with this time constant (0: taken as reported)",
    )

    @model_validator(mode="after")
    def _soft_iron_invertible(self) -> AttitudeConfig:
        singular = np.linalg.svd(np.asarray(self.mag_soft_iron, dtype=float), compute_uv=False)
        if np.linalg.det(np.asarray(self.mag_soft_iron, dtype=float)) <= 0.0 or (
            singular[-1] * _SOFT_IRON_MAX_CONDITION < singular[0]
        ):
            raise ValueError(
                f"mag_soft_iron must be a proper rotation-and-scale (determinant > 0, condition number at most "
                f"{_SOFT_IRON_MAX_CONDITION:g}): check the mag-calibrate output"
            )
        return self


class HeightConfig(Section):
    """Height of the camera above the landmark: ISA baro + GNSS/take-off reference + PnP range."""

    reference: Literal["gnss", "takeoff"] = "gnss"
    takeoff_elevation_m: float | None = Field(default=None, ge=-500.0, le=9000.0)
    takeoff_sigma_m: float = positive(0.3, le=100.0)
    baro_noise_m: float = positive(0.15, le=100.0, description="white, 1 sigma per sample")
    baro_bias_prior_m: float = positive(200.0, le=10000.0, description="QNH unknown")
    baro_drift_psd_m2_s3: float = non_negative(1e-8, le=1.0, description="random-walk PSD of the baro drift rate")
    baro_bias_psd_m2_s: float = non_negative(
        8.4e-4, le=1.0, description="random-walk PSD of the bias: 0.7 m 1-sigma per 10 min"
    )
    baro_wash_sigma_m_per_m_s: float = non_negative(
        0.0,
        le=5.0,
        description="prior 1-sigma of the propellers' wash: baro height error per m/s of horizontal speed (0: none)",
    )
    vertical_accel_psd_m2_s3: float = positive(
        0.5, le=100.0, description="white vertical acceleration PSD without the accelerometer"
    )
    accel_noise_psd_m2_s3: float = positive(
        1e-4, le=100.0, description="white-noise PSD of the vertical accelerometer input"
    )
    accel_bias_prior_m_s2: float = positive(0.3, le=10.0, description="vertical accel input bias")
    accel_bias_psd_m2_s5: float = non_negative(4e-5, le=1.0, description="random-walk PSD of the accel input bias")
    accel_timeout_s: float = positive(0.1, le=10.0, description="hold an accel sample at most this long")
    fc_velocity_input: bool = Field(
        default=True,
        description="without accelerometer samples, the FC's vertical velocity carries the height between its measurements",
    )
    fc_velocity_sigma_m_s: float = positive(
        0.1, le=10.0, description="1-sigma of the FC's vertical velocity (its EKF's), as the height's input"
    )
    fc_velocity_correlation_s: float = positive(
        1.0, le=600.0, description="the FC vertical velocity's error wanders over this time"
    )
    gnss_vertical_sigma_m: float = positive(1.5, le=100.0, description="floor for GNSS altitude")
    gnss_min_interval_s: float = non_negative(
        10.0, le=600.0, description="GNSS altitude errors' correlation time: one update per interval"
    )
    gnss_min_fix_type: int = Field(default=3, ge=2, le=6)
    pnp_gate_sigma: float = positive(4.0, le=100.0)

    @model_validator(mode="after")
    def _takeoff_reference(self) -> HeightConfig:
        if self.reference == "takeoff" and self.takeoff_elevation_m is None:
            raise ValueError('reference = "takeoff" needs takeoff_elevation_m (else the barometer has no reference)')
        return self


class FilterConfig(Section):
    """The north/east position filter: constant velocity, chi-square gate, coasting limit."""

    gate_probability: float = Field(default=0.999, gt=0.5, lt=1.0)
    coast_limit_s: float = positive(1.0, le=30.0)
    accel_psd_m2_s3: float = positive(
        5.0, le=100.0, description="white-acceleration PSD: a multirotor's 1.5 m/s^2 manoeuvres"
    )
    track_down: bool = False
    initial_velocity_sigma_m_s: float = positive(3.0, le=100.0)
    reset_after_rejections: int = Field(default=8, ge=2, le=1000, description="consecutive gate rejections")
    max_fix_age_s: float = positive(
        0.5,
        le=10.0,
        description="no PBVS fix older than this is sent to the FC (nor older than fc.output.max_fix_age_ms)",
    )
    error_correlation_s: float = non_negative(
        0.25,
        le=60.0,
        description="the filter's smoothing: at most one fix's information per interval in its gains",
    )
    slow_error_correlation_s: float = non_negative(
        5.0,
        le=600.0,
        description="the azimuth's and height's errors wander over this time: the reported covariance carries them "
        "(0 = off: the filter's own covariance is reported)",
    )
    fast_error_correlation_s: float = non_negative(
        0.05,
        le=60.0,
        description="the rest of a fix's error (tilt, pixel) decorrelates over this time, as the reported covariance counts it",
    )
    velocity_aiding: Literal["off", "fc_velocity"] = Field(
        default="fc_velocity",
        description="fuse the flight controller's EKF velocity (GLOBAL_POSITION_INT) with each fix",
    )
    velocity_sigma_m_s: float = positive(0.1, le=10.0, description="1-sigma of the FC's velocity")
    velocity_correlation_s: float = non_negative(
        1.0, le=60.0, description="the FC velocity's error wanders over this time"
    )
    velocity_max_gap_s: float = positive(
        0.25, le=5.0, description="FC velocities further apart are not interpolated to a fix's time"
    )


class LandmarkAttitudeConfig(Section):
    """The camera attitude from a surveyed landmark's pose, fused with the AHRS (docs/estimation.md,
    "Landmark attitude"). On by default; it acts only on a landmark with a surveyed ``yaw_deg``.
    Off: the magnetometer alone gives the azimuth (the paper's way)."""

    enabled: bool = True
    fuse_tilt: bool = Field(default=True, description="also the pose's tilt, not only its turn about the vertical")
    corner_sigma_px: float = positive(0.2, le=50.0, description="1-sigma of a sharp detected corner, per axis")
    corner_sigma_smear_frac: float = non_negative(0.06, le=1.0, description="... plus this share of the smear (px/px)")
    corner_sigma_readout_frac: float = non_negative(
        0.008, le=1.0, description="... and of the image motion over the rolling shutter's readout (px/px)"
    )
    board_level_sigma_deg: float = non_negative(0.2, le=10.0, description="how level the boards are laid")
    tilt_tau_s: float = positive(3.0, le=600.0, description="the AHRS's tilt error's correlation time")
    azimuth_tau_s: float = positive(60.0, le=3600.0, description="its azimuth error's (magnetometer bias)")
    initial_azimuth_sigma_deg: float = positive(10.0, le=180.0, description="the AHRS's azimuth before a view")
    alignment_sigma_deg: float = positive(1.0, le=30.0, description="prior of the camera vs its IMU, per axis")
    time_offset_sigma_ms: float = positive(20.0, le=500.0, description="prior of the camera's timestamp error")
    rolling_shutter_ms: float = non_negative(0.0, le=100.0, description="the sensor's readout, first row to last")
    readout_speed_sigma_m_s: float = non_negative(
        3.0, le=50.0, description="the camera's velocity over the readout when the FC gives none (1-sigma per axis)"
    )
    max_normal_deg: float = positive(10.0, le=60.0, description="board normal vs the AHRS's vertical")
    gate_probability: float = Field(default=0.999, gt=0.5, lt=1.0)
    reset_after_rejections: int = Field(default=15, ge=2, le=10000, description="consecutive gate rejections")


class LandmarkGateConfig(Section):
    """Wrong-landmark safety: a detection that cannot be of its surveyed landmark is refused
    (docs/estimation.md, "Wrong landmark")."""

    size_tolerance_rel: float = non_negative(
        0.3, le=10.0, description="size: the range by size and by height may differ by this share"
    )
    size_nsigma: float = positive(5.0, le=100.0, description="... or by this many sigma, the larger")
    # 1 - 1e-5: a corridor of thousands of fixes refuses none of its own.
    position_gate_probability: float = Field(
        default=0.99999, gt=0.5, lt=1.0, description="position: refused past this NIS quantile (2 dof)"
    )
    min_offset_m: float = non_negative(1.0, le=1000.0, description="position: and never nearer than this")
    max_prior_sigma_m: float = positive(2.0, le=1000.0, description="the prediction judges while under this")
    convict_after: int = Field(default=3, ge=1, le=1000, description="position refusals in a row: refused for good")
    dead_reckoning_max_s: float = non_negative(
        20.0, le=600.0, description="after a loss, the dead-reckoned estimate judges this long"
    )
    dead_reckoning_sigma_m_s: float = non_negative(
        0.2, le=100.0, description="its 1-sigma grows this fast (a velocity bias)"
    )
    dead_reckoning_min_offset_m: float = non_negative(2.0, le=1000.0, description="and refuses only this far off")


class ResectionConfig(Section):
    """Two or more landmarks in one frame fix the horizontal position without the azimuth
    (estimation/resection.py), fused into the position filter (docs/estimation.md, "Resection")."""

    enabled: bool = True
    max_residual_m: float = positive(
        1.0, le=100.0, description="a landmark whose offset misses the fit by more (and by 5 sigma) is refused"
    )
    min_baseline_m: float = positive(
        2.0, le=1000.0, description="landmarks closer together than this, as seen, make no resection"
    )
    max_azimuth_sigma_deg: float = positive(
        2.0,
        le=30.0,
        description="without a magnetometer, one landmark's fix is turned by the resections' azimuth while "
        "its 1-sigma is under this (it grows 0.5 deg/s after the last), else not fused",
    )


class CalibrationConfig(Section):
    """In-flight calibration in shadow mode: learned while GNSS is trusted, reported, not applied
    (docs/estimation.md, "In-flight calibration")."""

    enabled: bool = True
    boresight_converged_sigma_deg: float = positive(0.1, le=30.0)
    time_offset_converged_sigma_ms: float = positive(2.0, le=500.0)
    min_samples: int = Field(default=100, ge=1, le=1_000_000, description="landmark views before converged")
    landmark_yaw_min_range_m: float = positive(3.0, le=1000.0, description="nearer, the yaw hardly moves a fix")
    landmark_yaw_interval_s: float = positive(1.0, le=600.0, description="one GNSS comparison per interval")
    gnss_error_correlation_s: float = positive(
        60.0, le=3600.0, description="a consumer GNSS's error wanders this slowly"
    )
    baro_converged_sigma_m: float = positive(0.5, le=1000.0)


class EstimationConfig(Section):
    attitude: AttitudeConfig = AttitudeConfig()
    height: HeightConfig = HeightConfig()
    filter: FilterConfig = FilterConfig()
    landmark_attitude: LandmarkAttitudeConfig = LandmarkAttitudeConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    landmark_gate: LandmarkGateConfig = LandmarkGateConfig()
    resection: ResectionConfig = ResectionConfig()
