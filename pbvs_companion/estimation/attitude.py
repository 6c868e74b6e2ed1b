"""The camera attitude estimator for the configured mode: ``ahrs`` (estimation/ahrs.py) or ``paper``.

See docs/estimation.md (Attitude).
"""

from __future__ import annotations

import math

import numpy as np

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation.ahrs import AhrsEstimator
from pbvs_companion.estimation.attitude_history import AttitudeHistory, attitude_message
from pbvs_companion.estimation.fc_attitude import FcAttitudeEstimator
from pbvs_companion.estimation.hardiron import calibrate_mag
from pbvs_companion.messages import CameraAttitude, ImuSample
from pbvs_companion.model.attitude_paper import paper_attitude
from pbvs_companion.model.rotation import camera_to_ned


class PaperEstimator:
    """The paper's Eq. 8-10: accelerometer + magnetometer only, valid only at rest (mode ``paper``)."""

    def __init__(self, config: AttitudeConfig, declination_rad: float) -> None:
        self.config = config
        self.declination_rad = declination_rad
        self.history = AttitudeHistory(config.history_s)
        self._latest: CameraAttitude | None = None

    @property
    def latest(self) -> CameraAttitude | None:
        return self._latest

    def update(self, sample: ImuSample) -> CameraAttitude | None:
        """Attitude from this one sample (Eq. 8-10, magnetic azimuth + declination)."""
        cfg = self.config
        mag = calibrate_mag(sample.mag_ut, cfg.mag_hard_iron_ut, cfg.mag_soft_iron)
        roll, tilt, azimuth_mag = paper_attitude(np.asarray(sample.accel_m_s2, dtype=float), mag)
        R_nc = camera_to_ned(roll, tilt, azimuth_mag + self.declination_rad)
        sigmas = (
            math.radians(cfg.sigma_tilt_deg),
            math.radians(cfg.sigma_azimuth_deg),
            math.radians(cfg.sigma_roll_deg),
        )
        self.history.push(sample.t_ns, R_nc, sigmas)
        self._latest = attitude_message(sample.t_ns, R_nc, sigmas)
        return self._latest


def make_attitude_estimator(
    config: AttitudeConfig, declination_rad: float
) -> AhrsEstimator | PaperEstimator | FcAttitudeEstimator:
    """The estimator for ``config.mode``."""
    if config.mode == "paper":
        return PaperEstimator(config, declination_rad)
    if config.mode == "joints_fc":
        return FcAttitudeEstimator(config, declination_rad)
    return AhrsEstimator(config, declination_rad)
