"""The simulated FC's precision landing: LANDING_TARGET in, the descent steered onto the target.

A model of ArduCopter's ``AC_PrecLand`` with ``PLND_TYPE = 1`` (MAVLink) in LAND, as its source
reads the message (``AC_PrecLand_MAVLink::handle_msg``, ``construct_pos_meas_using_rangefinder``):
frame ``BODY_FRD`` or ``LOCAL_FRD``; with ``position_valid = 1`` the direction ``(x, y, z) / distance``,
else ``(-tan(angle_y), tan(angle_x), 1)`` normalised; the range ``distance``; the body vector turned
to NED with the attitude ``PLND_LAG`` before its arrival, from where the vehicle was then; the
target's place filtered as ``PLND_EST_TYPE = 1`` (the default) does, a position-velocity Kalman
filter per axis (``PosVelEKF``: ``PLND_ACC_P_NSE`` 2.5, the measurement's variance from the range
and the body rate, innovations past NIS 3 refused up to 3 in a row), used once it has had targets
for 2 s none more than 0.5 s apart (``EKF_INIT_TIME_MS``; a longer gap, ``Init Failed``, starts it
again). From the first target after LAND with the filter in use, the position target is that place: a velocity of ``gain * error`` (``PSC_POSXY_P``),
bounded in speed and acceleration. A target lost (too close
to see it whole) leaves that place the position target, as ArduCopter's LAND keeps its position
controller's target; the FC's own navigation is taken as exact over those last seconds. Left out:
the descent paused beyond ``PLND_XY_DIST_MAX`` and slowed near the ground.

The correction is added to the precomputed truth (:class:`SteeredTruth`, the same interface as
:class:`~pbvs_companion.sim.vehicle.VehicleTruth`): its velocity and acceleration are in what the
IMU and the FC report, but the body does not lean for it (at most ``max_accel_m_s2``).
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbvs_companion import clock
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.sim.scenario import LandingScenario, Scenario
from pbvs_companion.sim.vehicle import VehicleSamples, VehicleState, VehicleTruth, lat_lon_at

_NS = 1_000_000_000
_STEP_S = 0.01
_VELOCITY_TAU_S = 0.25  # the velocity loop's time constant
# AC_PrecLand's Kalman filter (PLND_EST_TYPE 1): PLND_ACC_P_NSE, its 400 Hz prediction, NIS gate.
_ACCEL_NOISE_M_S2 = 2.5
_PREDICT_DT_S = 1.0 / 400.0
_NIS_MAX = 3.0
_OUTLIERS_MAX = 3
# LANDING_TARGET_TIMEOUT_MS: this long without a target fused, it is lost and its place held.
_TIMEOUT_S = 2.0
# EKF_INIT_TIME_MS, EKF_INIT_SENSOR_MIN_UPDATE_MS: the filter is used once it has had targets for
# 2 s, none more than 0.5 s apart ("PrecLand: Init Complete"); a longer gap: "Init Failed".
_INIT_S = 2.0
_INIT_GAP_S = 0.5


class _PosVel:
    """One axis of AC_PrecLand's PosVelEKF, in the local frame: the target's place and velocity."""

    def __init__(self, pos_m: float, pos_var_m2: float) -> None:
        self.pos, self.vel = pos_m, 0.0
        self.p00, self.p01, self.p11 = pos_var_m2, 0.0, 4.0  # ArduCopter: velocity var 2^2

    def predict(self, dt: float) -> None:
        self.pos += self.vel * dt
        self.p00 += dt * (2.0 * self.p01 + dt * self.p11)
        self.p01 += dt * self.p11
        # The noise of ArduCopter's 400 Hz steps ((noise * dt)^2 each), over this dt.
        self.p11 += _ACCEL_NOISE_M_S2**2 * _PREDICT_DT_S * dt

    def nis(self, pos_m: float, var_m2: float) -> float:
        return (pos_m - self.pos) ** 2 / (self.p00 + var_m2)

    def fuse(self, pos_m: float, var_m2: float) -> None:
        s = self.p00 + var_m2
        k0, k1 = self.p00 / s, self.p01 / s
        innovation = pos_m - self.pos
        self.pos += k0 * innovation
        self.vel += k1 * innovation
        self.p00, self.p01, self.p11 = (1.0 - k0) * self.p00, (1.0 - k0) * self.p01, self.p11 - k1 * self.p01


_FRAMES = (mavlink2.MAV_FRAME_BODY_FRD, mavlink2.MAV_FRAME_LOCAL_FRD)


def target_ned_m(msg: Any, R_nb: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """The target from the vehicle in NED as AC_PrecLand reads LANDING_TARGET; None for what it drops."""
    if msg.frame not in _FRAMES or not msg.distance > 0.0:
        return None  # ArduPilot: "Plnd: Frame not supported"; no range, no position (no rangefinder here)
    if msg.position_valid == 1:
        unit = np.array([msg.x, msg.y, msg.z], dtype=float) / msg.distance
    else:
        los = np.array([-math.tan(msg.angle_y), math.tan(msg.angle_x), 1.0])
        unit = los / np.linalg.norm(los)
    if msg.frame == mavlink2.MAV_FRAME_BODY_FRD:
        unit_ned = np.asarray(R_nb, dtype=float) @ unit
    else:  # LOCAL_FRD: as ArduCopter's source turns it, rotate_xy(-yaw) (the daemon sends BODY_FRD)
        yaw = math.atan2(float(R_nb[1, 0]), float(R_nb[0, 0]))
        c, s = math.cos(-yaw), math.sin(-yaw)
        unit_ned = np.array([c * unit[0] - s * unit[1], s * unit[0] + c * unit[1], unit[2]])
    return unit_ned * float(msg.distance)


class SteeredTruth:
    """The vehicle truth plus the precision landing's horizontal correction, integrated as time goes."""

    def __init__(self, base: VehicleTruth, landing: LandingScenario, clock_ns: Callable[[], int], t0_ns: int) -> None:
        self.base = base
        self.landing = landing
        self.duration_s = base.duration_s
        self._clock_ns, self.t0_ns = clock_ns, t0_ns
        # The correction's history: time (s), north/east offset (m), velocity (m/s), acceleration (m/s^2).
        self._t: list[float] = [0.0]
        self._rows: list[tuple[float, float, float, float, float, float]] = [(0.0,) * 6]
        self._filters: tuple[_PosVel, _PosVel] | None = None
        self._outliers = 0
        self._fused_s = -math.inf
        self._init_s: float | None = None  # the filter's start while it initialises; None once in use
        self.init_failures = 0
        self.targets = 0  # LANDING_TARGET taken
        self.refused = 0  # LANDING_TARGET dropped (frame, range)
        self.acquired_s: float | None = None  # the first target taken after LAND
        self.touchdown_s: float | None = None

    # --- the FC's side: a peer responder (sim/fc_peer.py) -------------------------------------------

    def on_message(self, msg: Any) -> bool:
        """LANDING_TARGET as AC_PrecLand takes it; never an answer of its own (returns False)."""
        if msg.get_type() != "LANDING_TARGET":
            return False
        t_s = (self._clock_ns() - self.t0_ns) / _NS
        then = self.state(max(t_s - self.landing.lag_s, 0.0), geodetic=False)
        rel = target_ned_m(msg, np.asarray(then.R_nb))
        if rel is None:
            self.refused += 1
            return False
        self.targets += 1
        if self._fuse(np.asarray(then.position_ned_m[:2]) + rel[:2], float(rel[2]), then.body_rate_rad_s):
            self._fused_s = t_s
        if self._init_s is not None and t_s - self._init_s >= _INIT_S:
            self._init_s = None  # Init Complete: the target is acquired
        if self.acquired_s is None and self._init_s is None and t_s >= self.landing.land_at_s:
            self.acquired_s = t_s
        return False

    def _fuse(self, place_ne: NDArray[np.float64], down_m: float, rate_rad_s: tuple[float, float, float]) -> bool:
        """A measured place of the target into the filter, as AC_PrecLand's Kalman filter takes it;
        False for an outlier refused. Lost (``_TIMEOUT_S``), the filter starts again from it."""
        var = (down_m * (0.01 + 0.01 * math.hypot(*rate_rad_s)) + 0.02) ** 2
        t_s = self._t[-1]
        gap_s = t_s - self._fused_s
        if self._init_s is not None and gap_s > _INIT_GAP_S:
            self.init_failures += 1  # "PrecLand: Init Failed": it starts again from this target
        if self._filters is None or gap_s > _TIMEOUT_S or (self._init_s is not None and gap_s > _INIT_GAP_S):
            self._filters = (_PosVel(float(place_ne[0]), var), _PosVel(float(place_ne[1]), var))
            self._init_s = t_s
            return True
        nis = max(f.nis(float(v), var) for f, v in zip(self._filters, place_ne, strict=True))
        if nis < _NIS_MAX or self._outliers >= _OUTLIERS_MAX:
            self._outliers = 0
            for f, v in zip(self._filters, place_ne, strict=True):
                f.fuse(float(v), var)
            return True
        self._outliers += 1
        return False

    def target_ne(self) -> NDArray[np.float64] | None:
        """The filtered place of the target (north, east m), or None before the first."""
        return None if self._filters is None else np.array([f.pos for f in self._filters])

    def advance(self, t_s: float) -> None:
        """Integrate the correction up to ``t_s`` (the FC's position loop, ``_STEP_S`` steps)."""
        land = self.landing
        while self._t[-1] < t_s:
            t0 = self._t[-1]
            dt = min(_STEP_S, t_s - t0)
            n, e, vn, ve, _, _ = self._rows[-1]
            landed = self.touchdown_s is not None
            if (
                not landed
                and t0 >= land.land_at_s
                and -self.base.state(t0, geodetic=False).position_ned_m[2] <= (land.touchdown_height_m + 1e-3)
            ):
                self.touchdown_s = landed = t0
            v_cmd = np.zeros(2)
            if self._filters is not None and t0 - self._fused_s <= _TIMEOUT_S:  # lost: its place held
                for f in self._filters:
                    f.predict(dt)
            target = self.target_ne()
            if not landed and self.acquired_s is not None and t0 >= self.acquired_s and target is not None:
                here = np.asarray(self.base.state(t0, geodetic=False).position_ned_m[:2]) + np.array([n, e])
                v_cmd = land.position_gain_per_s * (target - here)
                speed = float(np.linalg.norm(v_cmd))
                if speed > land.max_speed_m_s:
                    v_cmd *= land.max_speed_m_s / speed
            if landed:  # on its skids: it moves no more
                a, vn, ve = np.zeros(2), 0.0, 0.0
            else:  # the velocity loop: first order, bounded
                a = (v_cmd - (vn, ve)) / _VELOCITY_TAU_S
                norm = float(np.linalg.norm(a))
                if norm > land.max_accel_m_s2:
                    a *= land.max_accel_m_s2 / norm
            vn2, ve2 = vn + float(a[0]) * dt, ve + float(a[1]) * dt
            row = (n + 0.5 * (vn + vn2) * dt, e + 0.5 * (ve + ve2) * dt, vn2, ve2, float(a[0]), float(a[1]))
            self._t.append(t0 + dt)
            self._rows.append(row)

    def _correction(self, t_s: float) -> tuple[float, float, float, float, float, float]:
        i = bisect.bisect_right(self._t, t_s) - 1
        if i < 0:
            return self._rows[0]
        n, e, vn, ve, an, ae = self._rows[i]
        dt = t_s - self._t[i]  # within a step, or past the newest: carried on at its velocity
        return (n + vn * dt, e + ve * dt, vn, ve, an, ae)

    # --- the BodyTruth interface ---------------------------------------------------------------------

    def state(self, t_s: float, *, geodetic: bool = True) -> VehicleState:
        v = self.base.state(t_s, geodetic=False)
        n, e, vn, ve, an, ae = self._correction(t_s)
        north, east, down = v.position_ned_m[0] + n, v.position_ned_m[1] + e, v.position_ned_m[2]
        ref = self.base._ref
        lat, lon = lat_lon_at(ref, north, east) if geodetic else (math.nan, math.nan)
        return dataclasses.replace(
            v,
            t_s=float(t_s),
            position_ned_m=(north, east, down),
            velocity_ned_m_s=(v.velocity_ned_m_s[0] + vn, v.velocity_ned_m_s[1] + ve, v.velocity_ned_m_s[2]),
            accel_ned_m_s2=(v.accel_ned_m_s2[0] + an, v.accel_ned_m_s2[1] + ae, v.accel_ned_m_s2[2]),
            lat_deg=lat,
            lon_deg=lon,
        )

    def sample(self, t_s: ArrayLike) -> VehicleSamples:
        s = self.base.sample(t_s)
        rows = np.array([self._correction(float(t)) for t in s.t_s]).reshape(-1, 6)
        pad = np.zeros((rows.shape[0], 1))
        return dataclasses.replace(
            s,
            position_ned_m=s.position_ned_m + np.hstack([rows[:, 0:2], pad]),
            velocity_ned_m_s=s.velocity_ned_m_s + np.hstack([rows[:, 2:4], pad]),
            accel_ned_m_s2=s.accel_ned_m_s2 + np.hstack([rows[:, 4:6], pad]),
        )

    def geodetic(self, north_m: ArrayLike, east_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        return self.base.geodetic(north_m, east_m)

    def report(self, pad_ne_m: tuple[float, float]) -> dict[str, Any]:
        """``landing_error_m``: the body origin at touchdown from the pad's true place (None: not landed)."""
        error = None
        if self.touchdown_s is not None:
            here = self.state(self.touchdown_s, geodetic=False).position_ned_m
            error = math.hypot(here[0] - pad_ne_m[0], here[1] - pad_ne_m[1])
        return {
            "landing_error_m": error,
            "touchdown_s": self.touchdown_s,
            "target_acquired_s": self.acquired_s,
            "landing_targets": self.targets,
            "landing_targets_refused": self.refused,
            "init_failures": self.init_failures,
        }


def pad_ne_m(scenario: Scenario) -> tuple[float, float]:
    """Where the pad truly is, north/east of landmark 0 (where the renderer draws it)."""
    landing = scenario.landing
    pad_id = landing.pad_marker_id if landing is not None else None
    origin = scenario.origin
    pad = next((lm for lm in scenario.site.landmarks if pad_id is not None and lm.marker_id == pad_id), origin)
    return local_ne_m(origin.lat_deg, origin.lon_deg, pad.lat_deg, pad.lon_deg)


def steer_landing(vehicle: Any, peer: Any, scenario: Scenario, t0_ns: int) -> Any:
    """``vehicle`` steered by what ``peer`` receives, for a scenario with ``[landing]``; else ``vehicle``."""
    if scenario.landing is None or not isinstance(vehicle, VehicleTruth):
        return vehicle
    steered = SteeredTruth(vehicle, scenario.landing, clock.monotonic_ns, t0_ns)
    peer.responders.append(steered.on_message)
    return steered


def landing_report(scenario: Scenario, vehicle: Any) -> dict[str, Any]:
    """The report's ``landing`` (``landing_error_m`` and what the FC took), for a steered run; else {}."""
    return vehicle.report(pad_ne_m(scenario)) if isinstance(vehicle, SteeredTruth) else {}


__all__ = ["SteeredTruth", "landing_report", "pad_ne_m", "steer_landing", "target_ned_m"]
