"""The ``joints_fc`` attitude: gimbal joints composed with the FC's attitude, checked against the AHRS."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import AttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.attitude_history import AttitudeHistory, attitude_message
from pbvs_companion.messages import CameraAttitude, JointAngles, VehicleAttitude
from pbvs_companion.model.rotation import body_to_ned, camera_in_body


def joints_fc_rotation(joints: JointAngles, vehicle: VehicleAttitude) -> NDArray[np.float64]:
    """``R_nc = R_nb(FC attitude) @ R_bc(gimbal joints)`` (3x3); the FC's yaw must be true heading."""
    return body_to_ned(vehicle.roll_rad, vehicle.pitch_rad, vehicle.yaw_rad) @ camera_in_body(
        joints.yaw_rad, joints.pitch_rad, joints.roll_rad
    )


def rotation_disagreement_rad(R_a: NDArray[np.float64], R_b: NDArray[np.float64]) -> float:
    """The angle (rad) of the rotation between two attitudes."""
    return quat.angle_between(quat.from_matrix(R_a), quat.from_matrix(R_b))


class JointsFcChecker:
    """Cross-checks ``ahrs`` against gimbal joints composed with the FC attitude (mode ``joints_fc``).

    In ``joints_fc`` mode the composed attitude is what the fix uses; the AHRS history is the
    check. A disagreement larger than the configured limit marks the attitude unhealthy.
    """

    def __init__(self, config: AttitudeConfig) -> None:
        self.config = config
        self.history = AttitudeHistory(config.history_s)
        self.disagreements = 0
        self.last_disagreement_rad = math.nan

    def update(
        self, joints: JointAngles, vehicle: VehicleAttitude, reference: AttitudeHistory | None = None
    ) -> tuple[CameraAttitude, bool]:
        """The composed attitude at the joints' time and whether it agrees with ``reference``."""
        cfg = self.config
        R_nc = joints_fc_rotation(joints, vehicle)
        sigmas = (
            math.radians(cfg.sigma_tilt_deg),
            math.radians(cfg.sigma_azimuth_deg),
            math.radians(cfg.sigma_roll_deg),
        )
        self.history.push(joints.t_ns, R_nc, sigmas)
        healthy = True
        if reference is not None:
            R_ref = reference.rotation_at(joints.t_ns)
            if R_ref is not None:
                self.last_disagreement_rad = rotation_disagreement_rad(R_nc, R_ref)
                if self.last_disagreement_rad > math.radians(cfg.joints_fc_max_disagreement_deg):
                    self.disagreements += 1
                    healthy = False
        return attitude_message(joints.t_ns, R_nc, sigmas), healthy
