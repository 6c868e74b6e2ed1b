"""The constant errors of a real field set-up, drawn per run from the scenario's seed.

Boresight, motor field and soft iron, landmark survey, intrinsics, latency, rolling shutter and
the barometer's wash and warm-up (docs/simulator.md, "Field errors"). Each key at zero draws
nothing, and the run is the same as without it. The simulator's truth never carries them: the
renderer draws the true world, the daemon is told the surveyed one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.sim import noise
from pbvs_companion.sim.scenario import Scenario

Array = NDArray[np.float64]


def rotation_from_vector(w: Array) -> Array:
    """The rotation matrix of rotation vector ``w`` (rad), Rodrigues' formula."""
    angle = float(np.linalg.norm(w))
    if angle < 1e-15:
        return np.eye(3)
    k = np.asarray(w, dtype=float) / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True, slots=True, eq=False)  # holds arrays
class FieldErrors:
    """One run's drawn field errors.

    ``R_boresight``: the true camera is ``R_nc_imu @ R_boresight`` (the IMU's frame is the one the
    joints and the gimbal's sensors report). ``motor_field_b_ut``: the body-frame field at hover
    thrust. ``soft_iron``: the raw field is ``soft_iron @ m`` before hard iron. ``survey_ned_m``
    and ``survey_yaw_deg``: surveyed minus true, per landmark. ``focal_error_fraction`` and
    ``k1_error``: the daemon's minus the lens's. ``survey_level_deg``: each landmark's tilt as laid
    (a turn about north, east) against the level the daemon is told.
    """

    boresight_rad: Array
    R_boresight: Array
    motor_field_b_ut: Array
    soft_iron: Array
    survey_ned_m: Array
    survey_yaw_deg: Array
    survey_level_deg: Array
    focal_error_fraction: float
    k1_error: float
    latency_error_ms: float
    rolling_shutter_ms: float
    baro_wash_m_per_m_s: float
    baro_thermal_m: float
    baro_thermal_tau_s: float
    gnss_while_good: str

    @property
    def magnetometer_disturbed(self) -> bool:
        return bool(np.any(self.motor_field_b_ut) or not np.array_equal(self.soft_iron, np.eye(3)))

    def mag_error_ut(self, R_nb: Array, R_nc: Array, accel_ned_m_s2: Array, field_ned_ut: Array) -> Array:
        """What the motors and the soft iron add to the camera-frame field reading (uT, (3,))."""
        field_c = R_nc.T @ field_ned_ut
        error = (self.soft_iron - np.eye(3)) @ field_c
        if np.any(self.motor_field_b_ut):
            # Thrust from the specific force along the body: the motors' current follows it.
            specific_force_b = R_nb.T @ (np.asarray(accel_ned_m_s2) - np.array([0.0, 0.0, GRAVITY_M_S2]))
            thrust_ratio = max(0.0, -float(specific_force_b[2])) / GRAVITY_M_S2
            error = error + R_nc.T @ (R_nb @ (self.motor_field_b_ut * thrust_ratio))
        return error

    def baro_error_m(self, t_s: float, airspeed_m_s: float) -> float:
        """The barometer's height error from propeller wash and warm-up at ``t_s``."""
        if not (self.baro_wash_m_per_m_s or self.baro_thermal_m):
            return 0.0
        thermal = self.baro_thermal_m * (1.0 - math.exp(-max(t_s, 0.0) / self.baro_thermal_tau_s))
        return self.baro_wash_m_per_m_s * airspeed_m_s + thermal

    def report(self) -> dict[str, Any]:
        """The report's ``error_sources``: what this run faced, in the scenario's units."""
        return {
            "boresight_deg": [round(math.degrees(float(x)), 4) for x in self.boresight_rad],
            "motor_field_at_hover_ut": [round(float(x), 4) for x in self.motor_field_b_ut],
            "soft_iron": [[round(float(x), 5) for x in row] for row in self.soft_iron],
            "survey_error_ned_m": [[round(float(x), 4) for x in row] for row in self.survey_ned_m],
            "survey_yaw_error_deg": [round(float(x), 4) for x in self.survey_yaw_deg],
            "survey_level_error_deg": [[round(float(x), 4) for x in row] for row in self.survey_level_deg],
            "focal_error_pct": round(100.0 * self.focal_error_fraction, 4),
            "k1_error": round(self.k1_error, 5),
            "latency_error_ms": self.latency_error_ms,
            "rolling_shutter_ms": self.rolling_shutter_ms,
            "baro_wash_m_per_m_s": self.baro_wash_m_per_m_s,
            "baro_thermal_drift_m": round(self.baro_thermal_m, 4),
            "gnss_while_good": self.gnss_while_good,
        }


def _field_ut(scenario: Scenario) -> float:
    from pbvs_companion.model.declination import magnetic_field_ned_ut

    origin = scenario.origin
    return float(np.linalg.norm(magnetic_field_ned_ut(origin.lat_deg, origin.lon_deg, scenario.site.date)))


def _unit(rng: np.random.Generator) -> Array:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def draw_field_errors(scenario: Scenario) -> FieldErrors:
    """The run's errors: each source from its own named stream, so switching one off leaves the others."""
    seed, cam, imu, site, baro = scenario.seed, scenario.camera, scenario.imu, scenario.site, scenario.baro
    boresight = math.radians(cam.boresight_sigma_deg) * noise.stream(seed, "field.boresight").normal(size=3)
    motor = np.zeros(3)
    if imu.mag_motor_field_pct > 0.0:
        motor = _unit(noise.stream(seed, "field.motor")) * _field_ut(scenario) * imu.mag_motor_field_pct / 100.0
    sym = noise.stream(seed, "field.soft-iron").normal(size=(3, 3))
    soft = np.eye(3) + imu.mag_soft_iron_pct / 100.0 * (sym + sym.T) / math.sqrt(2.0)
    n_lm = len(site.landmarks)
    survey_rng = noise.stream(seed, "field.survey")
    survey = survey_rng.normal(size=(n_lm, 3)) * np.array(
        [site.survey_horizontal_sigma_m, site.survey_horizontal_sigma_m, site.survey_vertical_sigma_m]
    )
    survey_yaw = site.survey_yaw_sigma_deg * survey_rng.normal(size=n_lm)
    # Its own stream: the place and yaw drawn before this key existed stay what they were.
    survey_level = site.survey_level_sigma_deg * noise.stream(seed, "field.survey-level").normal(size=(n_lm, 2))
    lens = noise.stream(seed, "field.intrinsics").normal(size=2)
    thermal = baro.thermal_drift_sigma_m * float(noise.stream(seed, "field.baro-thermal").normal())
    return FieldErrors(
        boresight_rad=boresight,
        R_boresight=rotation_from_vector(boresight),
        motor_field_b_ut=motor,
        soft_iron=soft,
        survey_ned_m=survey,
        survey_yaw_deg=survey_yaw,
        survey_level_deg=survey_level,
        focal_error_fraction=cam.focal_error_sigma_pct / 100.0 * float(lens[0]),
        k1_error=cam.k1_error_sigma * float(lens[1]),
        latency_error_ms=cam.latency_error_ms,
        rolling_shutter_ms=cam.rolling_shutter_ms,
        baro_wash_m_per_m_s=baro.wash_m_per_m_s,
        baro_thermal_m=thermal,
        baro_thermal_tau_s=baro.thermal_tau_s,
        gnss_while_good=scenario.gnss.while_good_error,
    )


def surveyed_sections(scenario: Scenario, sections: dict[str, Any]) -> dict[str, Any]:
    """:func:`~pbvs_companion.sim.scenario.daemon_sections` as a field set-up would write them:
    the landmarks where the survey put them, the lens as it was calibrated."""
    errors = draw_field_errors(scenario)
    for lm, table, (dn, de, dd) in zip(scenario.site.landmarks, sections["site"]["landmarks"], errors.survey_ned_m,
                                       strict=True):  # fmt: skip
        if dn or de:
            table["lat_deg"], table["lon_deg"] = offset_ne_to_geodetic(lm.lat_deg, lm.lon_deg, float(dn), float(de))
        table["alt_m"] = lm.alt_m - float(dd)
    if _daemon_knows_landmark_yaw():
        for lm, table, dyaw in zip(scenario.site.landmarks, sections["site"]["landmarks"], errors.survey_yaw_deg,
                                   strict=True):  # fmt: skip
            table["yaw_deg"] = (lm.yaw_deg + float(dyaw) + 180.0) % 360.0 - 180.0
    camera = sections["camera"]
    scale = 1.0 + errors.focal_error_fraction
    camera["fx_px"], camera["fy_px"] = camera["fx_px"] * scale, camera["fy_px"] * scale
    camera["distortion"] = [camera["distortion"][0] + errors.k1_error, *camera["distortion"][1:]]
    return sections


def _daemon_knows_landmark_yaw() -> bool:
    """The daemon's site config takes a landmark's yaw (the landmark-azimuth work adds it)."""
    from pbvs_companion.config.site import LandmarkConfig

    return "yaw_deg" in LandmarkConfig.model_fields


__all__ = ["FieldErrors", "draw_field_errors", "rotation_from_vector", "surveyed_sections"]
