"""The camera's attitude from a surveyed landmark's pose, fused with the AHRS (docs/estimation.md,
"Landmark attitude").

The four outer corners of a board whose heading was surveyed (``site.landmarks[].yaw_deg``) give,
through the planar PnP, the camera's rotation relative to the board: its in-plane part (the turn
about the board's normal) to a few hundredths of a degree, its tilt less well. With the board's
surveyed yaw that is an absolute attitude measurement. :class:`LandmarkAttitudeFilter` estimates
the AHRS's error ``C`` (``R_true = C R_ahrs``, a rotation in NED) from these measurements: the gyro
carries the attitude between views (the AHRS), the magnetometer stays its coarse prior (it picks
the board's symmetric twin and holds the heading out of view), and ``C`` decays back to the AHRS's
own attitude as a Gauss-Markov error when no landmark is seen.

Frames: the board frame has x to the board's right, y towards its bottom edge and z down into the
ground; its "up" axis (centre -> top edge) is at azimuth ``yaw`` (true north, clockwise). The
detection's corners are TL, TR, BR, BL of the board (ArUco: of the marker as printed).
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.config.estimation import LandmarkAttitudeConfig
from pbvs_companion.estimation import quaternion as quat
from pbvs_companion.estimation.chi2 import chi2_ppf

Array = NDArray[np.float64]

# Corners that miss their fit by more than this (pixels, RMS) are not the board.
_MAX_REPROJECTION_PX = 3.0
# The stamp's error the readout's time sensitivity is differenced over (s).
_SENSITIVITY_STEP_S = 0.001
# The camera velocity's error the readout's velocity Jacobian is differenced over (m/s).
_VELOCITY_STEP_M_S = 0.1


def board_corners(width_m: float, height_m: float) -> Array:
    """TL, TR, BR, BL of a ``width_m`` x ``height_m`` board in its own frame, shape (4, 3)."""
    w2, h2 = width_m / 2.0, height_m / 2.0
    return np.array([[-w2, -h2, 0.0], [w2, -h2, 0.0], [w2, h2, 0.0], [-w2, h2, 0.0]])


def board_to_ned(yaw_rad: float) -> Array:
    """``R_nb`` of a level board whose up axis is at azimuth ``yaw_rad``: columns right, bottom, down."""
    s, c = math.sin(yaw_rad), math.cos(yaw_rad)
    return np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 1.0]])


def rotation_vector(R: Array) -> Array:
    """The rotation vector (axis * angle, rad) of the rotation matrix ``R``."""
    return quat.to_rotation_vector(quat.from_matrix(R))


def exp_rotation(rv: Array) -> Array:
    """The rotation matrix of the rotation vector ``rv``."""
    return quat.to_matrix(quat.from_rotation_vector(np.asarray(rv, dtype=float)))


def corner_sigma_px(
    floor_px: float, smear_px: float, smear_frac: float, readout_px: float, readout_frac: float
) -> float:
    """1-sigma (px, per axis) of a detected outer corner (tools/corner_error.py measures the parts).

    ``floor_px`` for a sharp board, plus ``smear_frac`` of the frame's smear and ``readout_frac`` of
    the image motion over the rolling shutter's readout (``f |w| readout``, px), in quadrature: a
    board sheared by the readout is not one homography, so its fitted outer corners miss.
    """
    return math.sqrt(floor_px**2 + (smear_frac * smear_px) ** 2 + (readout_frac * readout_px) ** 2)


def moving_corner_sigma_px(
    config: LandmarkAttitudeConfig, rate_cam_rad_s: Array | None, focal_px: float, exposure_s: float
) -> float:
    """:func:`corner_sigma_px` of a frame taken while the camera turned at ``rate_cam_rad_s``.

    The smear is the image motion over the exposure, the readout's the motion over the rolling
    shutter's readout (both ``f |w| t``; the whole rate, the turn about the optical axis included,
    is an upper bound for a board near the centre). Without a rate only the floor is known.
    """
    w = 0.0 if rate_cam_rad_s is None else float(np.linalg.norm(rate_cam_rad_s))
    readout_s = config.rolling_shutter_ms * 1e-3
    return corner_sigma_px(
        config.corner_sigma_px,
        focal_px * w * exposure_s,
        config.corner_sigma_smear_frac,
        focal_px * w * readout_s,
        config.corner_sigma_readout_frac,
    )


def pose_rotation_covariance(R_cb: Array, t_cb: Array, obj: Array, sigma_normalized: float) -> Array:
    """Covariance (3x3, rad^2) of ``w`` in ``R_cb_est = Exp(w) R_cb`` from white corner noise.

    Gauss-Newton at the solution: the projections ``x/z, y/z`` of ``R_cb p + t`` have the Jacobian
    ``[-[R p]_x, I]`` through ``d(x/z, y/z)/dP``; the covariance of ``(w, t)`` is
    ``sigma^2 (J^T J)^-1`` (``sigma`` in normalized image units: pixels over the focal length).
    """
    rows = []
    for p in obj:
        q = R_cb @ p
        P = q + t_cb
        z = P[2]
        d_proj = np.array([[1.0 / z, 0.0, -P[0] / z**2], [0.0, 1.0 / z, -P[1] / z**2]])
        # d(R p)/dw = -[q]_x for a left perturbation Exp(w).
        dq_dw = -np.array([[0.0, -q[2], q[1]], [q[2], 0.0, -q[0]], [-q[1], q[0], 0.0]])
        rows.append(np.hstack([d_proj @ dq_dw, d_proj]))
    J = np.vstack(rows)
    info = J.T @ J
    return sigma_normalized**2 * np.linalg.inv(info)[:3, :3]


@dataclass(frozen=True, slots=True)
class LandmarkAttitude:
    """The camera attitude from one detection: ``R_nc`` and its per-frame covariance (NED, rad^2).

    ``covariance_ned`` holds the corner noise only; the board's survey (yaw, level) is a constant
    of the landmark, carried by the filter beside it.
    """

    t_ns: int
    R_nc: Array
    covariance_ned: Array
    reprojection_px: float
    # d rotvec(R_nc) / d(the stamp's error), rad/s in NED: a rolling shutter's correction uses the
    # rate at the stamp, so a wrong stamp also shears the board (zero without a readout).
    readout_time_sensitivity_ned: Array = field(default_factory=lambda: np.zeros(3))


def _row_offsets_s(rows_px: Array, readout_s: float, height_px: float) -> Array:
    """When each row was exposed, from the stamp (the middle row's time), seconds."""
    return (np.asarray(rows_px, dtype=float) / height_px - 0.5) * readout_s


def _translation_to_mid_exposure(norm: Array, row_offsets_s: Array, depth_m: Array, velocity_cam_m_s: Array) -> Array:
    """Normalized corners as seen from where the camera was at the stamp, not at each row's time.

    Rays already turned to the stamp's attitude (:func:`_rows_to_mid_exposure`) still come from
    the camera's position at their row's time, ``v dt`` away: the point ``X`` (stamp's camera
    axes) was seen along ``X - v dt``, whose depth is ``Z - v_z dt``. Rows of one board are
    exposed milliseconds apart, so an aircraft at 2 m/s shears a board 10 m away by a few tenths
    of a pixel, the same way for as long as it flies the same way: the PnP's weak tilt takes it
    as a turn that a constant (the boresight) then absorbs.
    """
    u = np.asarray(velocity_cam_m_s, dtype=float)
    out = np.empty_like(norm)
    for k in range(len(norm)):
        dt_s = float(row_offsets_s[k])
        seen_depth = float(depth_m[k]) - u[2] * dt_s
        X = seen_depth * np.array([norm[k, 0], norm[k, 1], 1.0]) + u * dt_s
        out[k] = X[:2] / X[2]
    return out


def _rows_to_mid_exposure(
    norm: Array,
    rows_px: Array,
    rate_cam_rad_s: Array,
    readout_s: float,
    height_px: float,
    rate_change_cam_rad_s2: Array | None = None,
) -> Array:
    """Normalized corners as the camera saw them at the stamp (the middle row's time).

    A rolling shutter exposes row ``v`` at ``(v / height - 1/2) * readout`` from the stamp; over
    that the camera turns by ``w dt`` (its rate in its own axes), so the ray seen then is turned
    back by ``Exp(w dt)``: at 2.5 rad/s of stabilisation jitter and 20 ms readout, a board 70 rows
    tall is sheared by several pixels, which the PnP would read as a turn of the board. With
    ``rate_change_cam_rad_s2`` the rate changes over the readout (the jitter's 10 Hz changes it by
    a fifth over 5 ms: a board far from the middle row is sheared by the rate at its own rows).
    """
    out = np.empty_like(norm)
    rate = np.asarray(rate_cam_rad_s, dtype=float)
    change = np.zeros(3) if rate_change_cam_rad_s2 is None else np.asarray(rate_change_cam_rad_s2, dtype=float)
    offsets = _row_offsets_s(rows_px, readout_s, height_px)
    for k in range(len(norm)):
        dt_s = float(offsets[k])
        ray = exp_rotation(rate * dt_s + 0.5 * change * dt_s**2) @ np.array([norm[k, 0], norm[k, 1], 1.0])
        out[k] = ray[:2] / ray[2]
    return out


def _ippe_candidates(obj: Array, image_norm: Array) -> list[tuple[Array, Array, float]]:
    import cv2

    out = []
    pts = image_norm.reshape(-1, 1, 2)
    n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, pts, np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
    if n and not np.all(np.isfinite(rvecs[0])):
        # IPPE's homography decomposition is singular for a board seen exactly face-on.
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, pts, np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
    for k in range(n):
        t = tvecs[k].reshape(3)
        if not (np.all(np.isfinite(rvecs[k])) and np.all(np.isfinite(t))) or t[2] <= 0.0:
            continue
        R, _ = cv2.Rodrigues(rvecs[k])
        err = float(np.ravel(errs)[k]) if errs is not None else 0.0
        out.append((R, t, err))
    return out


def measure_landmark_attitude(
    corners_px: Array,
    t_ns: int,
    *,
    width_m: float,
    height_m: float,
    yaw_rad: float,
    symmetry: int,
    camera_matrix: Array,
    distortion: Array,
    R_prior: Array,
    prior_azimuth_sigma_rad: float,
    corner_sigma_px: float,
    max_normal_deg: float,
    rolling_shutter: tuple[Array, float, float] | None = None,
    rate_change_cam_rad_s2: Array | None = None,
    readout_velocity: tuple[Array, float] | None = None,
) -> LandmarkAttitude | None:
    """The attitude from a board's four raw-image corners, or None where it cannot be trusted.

    ``symmetry`` is how many turns about its normal map the board onto itself as the detector sees
    it (1: an ArUco marker, whose corners come in the marker's own order; 2: a chessboard, the same
    board turned by 180 degrees; 4: a square one). Among them the one nearest the prior ``R_prior`` is taken, and only if the prior's
    azimuth is sure enough (3 sigma within half the symmetry's angle); the planar PnP's twin whose
    board normal is not within ``max_normal_deg`` of the prior's vertical is discarded.
    ``rate_change_cam_rad_s2`` (the camera's angular acceleration, camera axes) gives the
    measurement's :attr:`LandmarkAttitude.readout_time_sensitivity_ned` through a rolling shutter.
    ``readout_velocity``: ``(v, sigma)``, the camera's velocity (camera axes, m/s) over the rolling
    shutter's readout and its 1-sigma per axis; the camera's travel over the readout is taken out
    with ``v`` and what ``sigma`` leaves is added to the covariance.
    """
    import cv2

    if symmetry > 1 and 3.0 * prior_azimuth_sigma_rad >= math.pi / symmetry:
        return None  # the magnetometer's prior cannot tell the board's twins apart
    image = np.asarray(corners_px, dtype=np.float64).reshape(4, 1, 2)
    undistorted = cv2.undistortPoints(image, camera_matrix, distortion).reshape(4, 2)
    rows_px = image.reshape(4, 2)[:, 1]
    norm = undistorted
    if rolling_shutter is not None:
        norm = _rows_to_mid_exposure(undistorted, rows_px, *rolling_shutter, rate_change_cam_rad_s2)
    focal_px = 0.5 * (camera_matrix[0, 0] + camera_matrix[1, 1])
    base = board_corners(width_m, height_m)
    R_nb = board_to_ned(yaw_rad)
    down_c = R_prior.T @ np.array([0.0, 0.0, 1.0])
    best: tuple[float, Array, Array, Array, float] | None = None
    # Each hypothesis says which board corner each image corner is (an ArUco marker's are fixed);
    # the right one and the board's symmetric twins fit, the others do not.
    for shift in range(4 if symmetry > 1 else 1):
        obj = np.roll(base, -shift, axis=0)
        for R_cb, t_cb, err in _ippe_candidates(obj, norm):
            err_px = err * focal_px
            if err_px > _MAX_REPROJECTION_PX:
                continue
            normal_c = R_cb[:, 2]  # the board's down axis in the camera frame
            if math.degrees(math.acos(min(1.0, float(normal_c @ down_c)))) > max_normal_deg:
                continue
            R_nc = R_nb @ R_cb.T
            distance = float(np.linalg.norm(rotation_vector(R_nc @ R_prior.T)))
            if best is None or distance < best[0]:
                best = (distance, R_nc, R_cb, t_cb, err_px, obj)
    if best is None:
        return None
    _, R_nc, R_cb, t_cb, err_px, obj = best
    offsets = depth_m = None
    if rolling_shutter is not None and readout_velocity is not None:
        # The camera's travel over the readout: each corner's depth from this first pose.
        offsets = _row_offsets_s(rows_px, rolling_shutter[1], rolling_shutter[2])
        depth_m = (obj @ R_cb.T + t_cb)[:, 2]
        refit = _refit(obj, _translation_to_mid_exposure(norm, offsets, depth_m, readout_velocity[0]), R_cb)
        if refit is None:
            return None
        R_cb, t_cb, err = refit
        R_nc, err_px = R_nb @ R_cb.T, err * focal_px

    def turned(corrected: Array) -> Array | None:
        """The pose's turn (NED rotation vector) when the corners are ``corrected`` instead."""
        twin = _refit(obj, corrected, R_cb)
        return None if twin is None else rotation_vector(R_nb @ twin[0].T @ R_nc.T)

    sigma_norm = max(corner_sigma_px, err_px) / focal_px
    cov_c = pose_rotation_covariance(R_cb, t_cb, base, sigma_norm)
    cov_n = R_nc @ cov_c @ R_nc.T
    if offsets is not None and depth_m is not None and readout_velocity is not None:
        velocity, sigma_v = np.asarray(readout_velocity[0], dtype=float), float(readout_velocity[1])
        if sigma_v > 0.0:
            # What the velocity's error leaves of the travel: its Jacobian, differenced per axis.
            J = np.zeros((3, 3))
            for axis in range(3):
                step = np.zeros(3)
                step[axis] = _VELOCITY_STEP_M_S
                turn = turned(_translation_to_mid_exposure(norm, offsets, depth_m, velocity + step))
                if turn is not None:
                    J[:, axis] = turn / _VELOCITY_STEP_M_S
            cov_n = cov_n + sigma_v**2 * (J @ J.T)
    sensitivity = np.zeros(3)
    if rolling_shutter is not None and rate_change_cam_rad_s2 is not None:
        rate, readout_s, height_px = rolling_shutter
        step_s = _SENSITIVITY_STEP_S
        shifted = np.asarray(rate) + np.asarray(rate_change_cam_rad_s2, dtype=float) * step_s
        norm2 = _rows_to_mid_exposure(undistorted, rows_px, shifted, readout_s, height_px, rate_change_cam_rad_s2)
        if offsets is not None and depth_m is not None and readout_velocity is not None:
            norm2 = _translation_to_mid_exposure(norm2, offsets, depth_m, readout_velocity[0])
        turn = turned(norm2)
        if turn is not None:
            sensitivity = turn / step_s
    return LandmarkAttitude(t_ns, R_nc, cov_n, err_px, sensitivity)


def _refit(obj: Array, image_norm: Array, R_near: Array) -> tuple[Array, Array, float] | None:
    """The planar PnP's solution for these corners nearest the rotation ``R_near`` (None if none)."""
    twins = _ippe_candidates(obj, image_norm)
    if not twins:
        return None
    return min(twins, key=lambda c: float(np.linalg.norm(rotation_vector(c[0] @ R_near.T))))


@dataclass(slots=True)
class LandmarkAttitudeCounters:
    used: int = 0  # measurements fused
    rejected: int = 0  # ... that failed the gate
    resets: int = 0  # the filter widened after that many rejections in a row


class LandmarkAttitudeFilter:
    """The AHRS's attitude error from landmark attitudes: ``R_true = C R_ahrs Exp(b)``, with covariance.

    ``C`` is the AHRS's own error, a rotation in NED; ``b`` the camera's constant misalignment from
    the AHRS's frame (its IMU's), in camera axes. The error state is ``(dC, db, dt)`` and, for each
    board seen, its level error ``e`` (north and east tilt of the board as laid against the level
    board the survey states, prior ``board_level_sigma_deg``): 7 + 2 per board. Between
    measurements each axis of ``dC`` is a first-order Gauss-Markov process whose stationary 1-sigma
    is the AHRS's own (tilt axes with ``tilt_tau_s``, azimuth with ``azimuth_tau_s``), so out of view
    the correction is held for a while and then gives way to the AHRS; ``b`` is a constant with the
    prior ``alignment_sigma_rad``, told from ``C`` as the camera turns. A measurement is
    ``rotvec(R_meas R_est^T) = dC + C R_ahrs db + C w dt - e`` with the PnP covariance, chi-square
    gated (a board laid tilted by ``e`` reads the camera tilted by ``-e``), where ``dt`` is the camera's timestamp error (``w`` the AHRS's NED rate): with the
    gimbal's stabilisation jitter (rad/s) a few milliseconds are a fraction of a degree, so the
    jitter itself tells it. The attitude of a frame is read at its time plus :attr:`time_offset_s`.
    """

    def __init__(self, config: LandmarkAttitudeConfig, *, apply_time_offset_sigma_s: float = 0.002) -> None:
        """``apply_time_offset_sigma_s``: the time offset is applied once its 1-sigma is below this."""
        self.config = config
        self.apply_time_offset_sigma_s = apply_time_offset_sigma_s
        # The prior's 1-sigmas in the units the filter works in.
        self.initial_azimuth_sigma_rad = math.radians(config.initial_azimuth_sigma_deg)
        self.alignment_sigma_rad = math.radians(config.alignment_sigma_deg)
        self.time_offset_sigma_s = config.time_offset_sigma_ms * 1e-3
        self.gate = chi2_ppf(config.gate_probability, 3)
        self.gate_1dof = chi2_ppf(config.gate_probability, 1)
        self.C = np.eye(3)
        self.b = np.zeros(3)
        self.time_offset_s = 0.0  # the camera's timestamps are this much before the IMU's
        self._B = np.eye(3)
        self.P: Array | None = None  # None: no measurement yet, the AHRS alone
        self._t_ns: int | None = None
        self._consecutive_rejections = 0
        self._yaw_survey_sigma_rad = 0.0  # the last landmark's surveyed yaw's 1-sigma
        # Each board's level error (N, E rotation, rad) and where it sits in the state.
        self.board_level_rad: dict[Hashable, Array] = {}
        self._board_index: dict[Hashable, int] = {}
        # The AHRS's azimuth error as the last accepted view measured it (|C| about the vertical).
        self._azimuth_error_seen_rad = 0.0
        self.counters = LandmarkAttitudeCounters()

    @property
    def active(self) -> bool:
        return self.P is not None

    @property
    def time_shift_ns(self) -> int:
        """Where a frame's attitude is read, from its timestamp (0 before any measurement)."""
        # Only once it is known: a wandering offset moves every frame's attitude, and the tracker's
        # prediction with it (a live field-realistic flight ran to 50 ms on 4 views and lost the board).
        if self.P is None or math.sqrt(max(self.P[6, 6], 0.0)) > self.apply_time_offset_sigma_s:
            return 0
        return round(self.time_offset_s * 1e9)

    def _initial_covariance(self, sigma_tilt_rad: float, sigma_azimuth_rad: float) -> Array:
        az0 = max(sigma_azimuth_rad, self.initial_azimuth_sigma_rad)
        return np.diag(
            [sigma_tilt_rad**2, sigma_tilt_rad**2, az0**2]
            + [self.alignment_sigma_rad**2] * 3
            + [self.time_offset_sigma_s**2]
        )

    def predict(self, t_ns: int, ahrs_sigma_tilt_rad: float, ahrs_sigma_azimuth_rad: float) -> None:
        """Move the error's covariance on to ``t_ns`` (Gauss-Markov towards the AHRS's own sigmas)."""
        if self.P is None or self._t_ns is None or t_ns <= self._t_ns:
            return
        dt_s = (t_ns - self._t_ns) * 1e-9
        self._t_ns = t_ns
        phi3 = np.exp(-dt_s / np.array([self.config.tilt_tau_s, self.config.tilt_tau_s, self.config.azimuth_tau_s]))
        phi = np.concatenate([phi3, np.ones(len(self.P) - 3)])  # b, dt and the boards' level are constants
        # The AHRS's azimuth error is what its magnetometer makes it, which its own sigma does not
        # know (the motors' field, soft iron: 2-4 deg where it claims 0.15-0.45 deg). The views
        # measure it: out of view the correction gives way to an AHRS that is as wrong as the last
        # view found it, at least.
        azimuth = max(ahrs_sigma_azimuth_rad, self._azimuth_error_seen_rad)
        stationary = np.array([ahrs_sigma_tilt_rad, ahrs_sigma_tilt_rad, azimuth]) ** 2
        self.C = exp_rotation(phi3 * rotation_vector(self.C))
        self.P = phi[:, None] * self.P * phi[None, :]
        self.P[:3, :3] += np.diag((1.0 - phi3**2) * stationary)

    def update(
        self,
        measurement: LandmarkAttitude,
        R_ahrs: Array,
        ahrs_sigma_tilt_rad: float,
        ahrs_sigma_azimuth_rad: float,
        survey_sigma_rad: Array,
        rate_ned_rad_s: Array | None = None,
        applied_shift_ns: int | None = None,
        board: Hashable = None,
    ) -> bool:
        """Fuse one landmark attitude; True if accepted. ``R_ahrs`` is the AHRS's own at the
        measurement's time plus ``applied_shift_ns`` (:attr:`time_shift_ns` when None), ``rate_ned_rad_s``
        its angular rate there. ``survey_sigma_rad``: the board's level (N, E; the prior of its level
        state, taken at its first view) and yaw 1-sigmas; ``board`` names the board (its level is its own)."""
        applied_s = (self.time_shift_ns if applied_shift_ns is None else applied_shift_ns) * 1e-9
        if self.P is None:
            self.P = self._initial_covariance(ahrs_sigma_tilt_rad, ahrs_sigma_azimuth_rad)
            self._t_ns = measurement.t_ns
        self.predict(measurement.t_ns, ahrs_sigma_tilt_rad, ahrs_sigma_azimuth_rad)
        level = self._board_level_column(board, survey_sigma_rad)
        y = rotation_vector(measurement.R_nc @ self.corrected(R_ahrs).T)
        if level is not None:
            y = y + self._level_ned(board)  # what the board's estimated level makes the view read
        # The whole rotation, or only its turn about the vertical.
        sel = np.eye(3) if self.config.fuse_tilt else np.array([[0.0, 0.0, 1.0]])
        rate = np.zeros(3) if rate_ned_rad_s is None else np.asarray(rate_ned_rad_s, dtype=float)
        # A stamp late by dt: the attitude read is the one dt before, and a rolling shutter's
        # correction used the rate dt before (its shear turns the board: the sensitivity).
        h_time = self.C @ rate - measurement.readout_time_sensitivity_ned
        H_full = np.zeros((3, len(self.P)))
        H_full[:, :3], H_full[:, 3:6], H_full[:, 6] = np.eye(3), self.C @ R_ahrs, h_time
        if level is not None:
            H_full[:2, level : level + 2] = -np.eye(2)
        H = sel @ H_full
        R = sel @ measurement.covariance_ned @ sel.T
        # What the estimated offset predicts beyond the shift the attitude was read at.
        z = sel @ (y - h_time * (self.time_offset_s - applied_s))
        S = H @ self.P @ H.T + R
        nis = float(z @ np.linalg.solve(S, z))
        if not math.isfinite(nis) or nis > (self.gate if self.config.fuse_tilt else self.gate_1dof):
            self.counters.rejected += 1
            self._consecutive_rejections += 1
            if self._consecutive_rejections >= self.config.reset_after_rejections:
                # The estimate itself is wrong (a magnetometer far off, a correction gone astray):
                # start over from the AHRS.
                self.counters.resets += 1
                self._consecutive_rejections = 0
                self.C, self.b, self._B, self.time_offset_s = np.eye(3), np.zeros(3), np.eye(3), 0.0
                self.P = self._initial_covariance(ahrs_sigma_tilt_rad, ahrs_sigma_azimuth_rad)
                self.board_level_rad, self._board_index = {}, {}
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        dx = K @ z
        self.C = exp_rotation(dx[:3]) @ self.C
        self.b = self.b + dx[3:6]
        self._B = exp_rotation(self.b)
        self.time_offset_s += float(dx[6])
        for key, index in self._board_index.items():
            self.board_level_rad[key] = self.board_level_rad[key] + dx[index : index + 2]
        I_KH = np.eye(len(self.P)) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T  # Joseph form
        self._consecutive_rejections = 0
        self._yaw_survey_sigma_rad = float(survey_sigma_rad[2])
        self._azimuth_error_seen_rad = abs(float(rotation_vector(self.C)[2]))
        self.counters.used += 1
        return True

    def _board_level_column(self, board: Hashable, survey_sigma_rad: Array) -> int | None:
        """Where ``board``'s level error sits in the state (added at its first view), or None if level."""
        index = self._board_index.get(board)
        sigma_n, sigma_e = float(survey_sigma_rad[0]), float(survey_sigma_rad[1])
        if index is None and self.P is not None and (sigma_n > 0.0 or sigma_e > 0.0):
            index = len(self.P)
            P = np.zeros((index + 2, index + 2))
            P[:index, :index] = self.P
            P[index, index], P[index + 1, index + 1] = sigma_n**2, sigma_e**2
            self.P = P
            self._board_index[board] = index
            self.board_level_rad[board] = np.zeros(2)
        return index

    def _level_ned(self, board: Hashable) -> Array:
        """``board``'s estimated level error as a rotation vector in NED (no turn about the vertical)."""
        return np.array([*self.board_level_rad[board], 0.0])

    def board_level_sigma_rad(self, board: Hashable) -> Array | None:
        """1-sigmas (N, E) of ``board``'s level error, or None before its first view."""
        index = self._board_index.get(board)
        if index is None or self.P is None:
            return None
        return np.sqrt(np.maximum(np.diag(self.P)[index : index + 2], 0.0))

    def corrected(self, R_ahrs: Array) -> Array:
        """``C R_ahrs Exp(b)``: the AHRS's attitude with the landmark's correction (itself before any)."""
        return R_ahrs if self.P is None else self.C @ R_ahrs @ self._B

    def attitude_covariance(self, R_nc: Array) -> Array:
        """The corrected attitude's error covariance (NED rotation, 3x3), the survey's constants included."""
        if self.P is None:
            raise ValueError("no landmark attitude yet")
        G = np.hstack([np.eye(3), R_nc @ self._B.T])  # db turns the camera in its own axes
        # (The time offset's share depends on the rate at the instant; it is left out here.) The
        # boards' level is in P: its share reaches dC through their correlation, no more.
        return G @ self.P[:6, :6] @ G.T + np.diag([0.0, 0.0, self._yaw_survey_sigma_rad**2])

    def sigmas(self, R_nc: Array, ahrs_sigmas: tuple[float, float, float]) -> tuple[float, float, float]:
        """``(tilt, azimuth, roll)`` 1-sigmas of the corrected attitude ``R_nc`` (the AHRS's before any
        measurement). The survey's yaw error is constant over the flight and nothing else the filter
        sees tells it, so it is beside the filter's; the boards' level is a state (the AHRS's horizon
        tells it as the views accumulate)."""
        if self.P is None:
            return ahrs_sigmas
        P = self.attitude_covariance(R_nc)
        s_az = math.sqrt(max(P[2, 2], 0.0))
        axis = R_nc[:, 2]
        horizontal = np.array([-axis[1], axis[0], 0.0])  # turns the optical axis up/down
        norm = float(np.linalg.norm(horizontal))
        s_tilt = ahrs_sigmas[0]
        if norm > 1e-3:
            h = horizontal / norm
            s_tilt = math.sqrt(max(float(h @ P @ h), 0.0))
        return s_tilt, s_az, ahrs_sigmas[2]


def make_landmark_attitude_filter(config: LandmarkAttitudeConfig) -> LandmarkAttitudeFilter | None:
    """The filter ``config`` asks for, or None when the landmark attitude is off."""
    return LandmarkAttitudeFilter(config) if config.enabled else None
