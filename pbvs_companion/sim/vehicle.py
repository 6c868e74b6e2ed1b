"""The simulated multirotor's truth: route, gusts, body shake and attitude, precomputed on a grid.

Built once from a scenario (pure, deterministic by seed), then read at any time by
:meth:`VehicleTruth.state` or :meth:`VehicleTruth.sample`. How the route, the gusts and the
attitude are made, and what is read past the grid's end: docs/simulator.md, "The vehicle truth".
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.model.rotation import Matrix3, body_to_ned
from pbvs_companion.sim.noise import BandNoise, band_noise, evaluate_together, stream
from pbvs_companion.sim.scenario import RouteScenario, Scenario

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]
_PAD_S = 2.0  # truth kept this long past duration_s (late frames, latency, the smoothing window)
_FACE_MIN_RANGE_M = 0.5  # closer than this to the landmark, facing it holds the last yaw

# Columns of the truth grid.
_POS, _VEL, _ACC, _EUL, _RATE = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)


@dataclass(frozen=True, slots=True, eq=False)  # holds arrays: compare fields, not objects
class VehicleState:
    """The vehicle's truth at ``t_s`` (seconds from scenario start).

    ``accel_ned_m_s2`` is kinematic (no gravity); ``R_nb`` maps body to NED
    (:func:`~pbvs_companion.model.rotation.body_to_ned` of ``roll_rad, pitch_rad, yaw_rad``);
    ``body_rate_rad_s`` is the body's angular rate in body axes (p, q, r).
    """

    t_s: float
    position_ned_m: Vec3
    velocity_ned_m_s: Vec3
    accel_ned_m_s2: Vec3
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    R_nb: Matrix3
    body_rate_rad_s: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float

    @property
    def height_m(self) -> float:
        """Height above landmark 0's plane."""
        return -self.position_ned_m[2]


@dataclass(frozen=True, slots=True, eq=False)  # holds arrays: compare fields, not objects
class VehicleSamples:
    """:class:`VehicleState` for n times, as arrays: vectors (n, 3), ``R_nb`` (n, 3, 3), scalars (n,)."""

    t_s: FloatArray
    position_ned_m: FloatArray
    velocity_ned_m_s: FloatArray
    accel_ned_m_s2: FloatArray
    euler_rad: FloatArray
    R_nb: FloatArray
    body_rate_rad_s: FloatArray


class BodyTruth(Protocol):
    """What the gimbal emulator, the renderer and the test peer read the vehicle through."""

    def state(self, t_s: float) -> VehicleState: ...


def lat_lon_at(ref: tuple[float, float, float], north_m: float, east_m: float) -> tuple[float, float]:
    """Latitude and longitude (degrees) of a local north/east offset from ``ref`` (lat, lon, alt)."""
    return offset_ne_to_geodetic(ref[0], ref[1], north_m, east_m)


def lat_lon_arrays(
    ref: tuple[float, float, float], north_m: ArrayLike, east_m: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """:func:`lat_lon_at` of north/east offsets given as arrays of one shape."""
    n = np.atleast_1d(np.asarray(north_m, dtype=float))
    e = np.atleast_1d(np.asarray(east_m, dtype=float))
    out = np.array([offset_ne_to_geodetic(ref[0], ref[1], a, b) for a, b in zip(n, e, strict=True)])
    if out.size == 0:
        return np.empty(0), np.empty(0)
    return out[:, 0], out[:, 1]


def trapezoid_duration_s(distance_m: float, max_speed_m_s: float, max_accel_m_s2: float) -> float:
    """Time of a rest-to-rest move over ``distance_m`` with speed and acceleration limits."""
    if distance_m <= 0.0:
        return 0.0
    if distance_m >= max_speed_m_s**2 / max_accel_m_s2:
        return distance_m / max_speed_m_s + max_speed_m_s / max_accel_m_s2
    return 2.0 * math.sqrt(distance_m / max_accel_m_s2)


def _trapezoid(
    tau: FloatArray, distance_m: float, vmax: float, amax: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Distance, speed and acceleration along a rest-to-rest move at times ``tau`` from its start."""
    total = trapezoid_duration_s(distance_m, vmax, amax)
    t_acc = min(vmax / amax, total / 2.0)
    v_peak = amax * t_acc
    tau = np.clip(tau, 0.0, total)
    s = np.empty_like(tau)
    v = np.empty_like(tau)
    a = np.empty_like(tau)
    up = tau < t_acc
    down = tau > total - t_acc
    mid = ~(up | down)
    s[up] = 0.5 * amax * tau[up] ** 2
    v[up] = amax * tau[up]
    a[up] = amax
    s[mid] = 0.5 * amax * t_acc**2 + v_peak * (tau[mid] - t_acc)
    v[mid] = v_peak
    a[mid] = 0.0
    rem = total - tau[down]
    s[down] = distance_m - 0.5 * amax * rem**2
    v[down] = amax * rem
    a[down] = -amax
    return s, v, a


@dataclass(frozen=True, slots=True)
class RouteLeg:
    """One piece of the route: ``kind`` is "hold", "line" or "orbit", from ``t0_s`` to ``t1_s``."""

    kind: str
    t0_s: float
    t1_s: float
    start_ned_m: FloatArray
    end_ned_m: FloatArray


def plan_route(route: RouteScenario) -> list[RouteLeg]:
    """The legs of a route, in time order; the last one ("hold" or "orbit") lasts forever."""
    legs: list[RouteLeg] = []
    here = np.array([route.start_north_m, route.start_east_m, -route.start_height_m])
    t = 0.0

    def add(kind: str, duration_s: float, end: FloatArray) -> None:
        nonlocal t, here
        legs.append(RouteLeg(kind, t, t + duration_s, here.copy(), end.copy()))
        t += duration_s
        here = end

    add("hold", route.start_hover_s, here)
    points = [np.array([wp.north_m, wp.east_m, -wp.height_m]) for wp in route.waypoints]
    hovers = [wp.hover_s for wp in route.waypoints]
    if route.orbit is not None:
        o = route.orbit
        bearing = math.atan2(here[1] - o.center_east_m, here[0] - o.center_north_m)
        points.append(
            np.array(
                [
                    o.center_north_m + o.radius_m * math.cos(bearing),
                    o.center_east_m + o.radius_m * math.sin(bearing),
                    -o.height_m,
                ]
            )
        )
        hovers.append(0.0)
    for point, hover_s in zip(points, hovers, strict=True):
        distance = float(np.linalg.norm(point - here))
        add("line", trapezoid_duration_s(distance, route.max_speed_m_s, route.max_accel_m_s2), point)
        if hover_s > 0.0:
            add("hold", hover_s, point)
    legs.append(RouteLeg("orbit" if route.orbit is not None else "hold", t, math.inf, here.copy(), here.copy()))
    return legs


def _route_kinematics(route: RouteScenario, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Unsmoothed route position, velocity and acceleration (n, 3) at times ``t`` (n,)."""
    pos = np.empty((t.size, 3))
    vel = np.zeros((t.size, 3))
    acc = np.zeros((t.size, 3))
    vmax, amax = route.max_speed_m_s, route.max_accel_m_s2
    legs = plan_route(route)
    for n, leg in enumerate(legs):
        mask = (t >= leg.t0_s) & (t < leg.t1_s) if n else t < leg.t1_s
        if not np.any(mask):
            continue
        tau = t[mask] - leg.t0_s
        if leg.kind == "hold":
            pos[mask] = leg.start_ned_m
        elif leg.kind == "line":
            delta = leg.end_ned_m - leg.start_ned_m
            distance = float(np.linalg.norm(delta))
            unit = delta / distance if distance > 0.0 else np.zeros(3)
            s, v, a = _trapezoid(tau, distance, vmax, amax)
            pos[mask] = leg.start_ned_m + s[:, None] * unit
            vel[mask] = v[:, None] * unit
            acc[mask] = a[:, None] * unit
        else:
            o = route.orbit
            assert o is not None
            r, v_orbit = o.radius_m, o.speed_m_s
            # Tangential acceleration leaves room for the centripetal part: |a| <= max_accel.
            a_t = math.sqrt(max(amax**2 - (v_orbit**2 / r) ** 2, 0.0))
            t_acc = v_orbit / a_t
            s = np.where(tau < t_acc, 0.5 * a_t * tau**2, 0.5 * a_t * t_acc**2 + v_orbit * (tau - t_acc))
            sdot = np.where(tau < t_acc, a_t * tau, v_orbit)
            sddot = np.where(tau < t_acc, a_t, 0.0)
            sign = 1.0 if o.direction == "cw" else -1.0  # clockwise from above = bearing increasing
            bearing0 = math.atan2(leg.start_ned_m[1] - o.center_east_m, leg.start_ned_m[0] - o.center_north_m)
            beta = bearing0 + sign * s / r
            radial = np.stack([np.cos(beta), np.sin(beta), np.zeros_like(beta)], axis=1)
            tangent = sign * np.stack([-np.sin(beta), np.cos(beta), np.zeros_like(beta)], axis=1)
            pos[mask] = np.array([o.center_north_m, o.center_east_m, -o.height_m]) + r * radial
            vel[mask] = sdot[:, None] * tangent
            acc[mask] = sddot[:, None] * tangent - (sdot**2 / r)[:, None] * radial
    return pos, vel, acc


def _hann(width_s: float, rate_hz: float) -> FloatArray:
    n = round(width_s * rate_hz)
    if n < 3:
        return np.ones(1)
    w = np.hanning(n + 2)[1:-1]
    return w / w.sum()


def _smooth(x: FloatArray, kernel: FloatArray) -> FloatArray:
    """Columns of ``x`` (n, k) averaged by ``kernel``, edges held (the route is at rest there)."""
    if kernel.size == 1:
        return x
    half = kernel.size // 2
    padded = np.concatenate([np.repeat(x[:1], half, axis=0), x, np.repeat(x[-1:], kernel.size - 1 - half, axis=0)])
    return np.stack([np.convolve(padded[:, j], kernel[::-1], mode="valid") for j in range(x.shape[1])], axis=1)


def _rate_limit(angle: FloatArray, max_rate: float, dt: float) -> FloatArray:
    step = max_rate * dt
    target = angle.tolist()
    out = [target[0]]
    last = target[0]
    for value in target[1:]:
        last += min(max(value - last, -step), step)
        out.append(last)
    return np.asarray(out)


def euler_rates_to_body(euler_rad: FloatArray, euler_rate_rad_s: FloatArray) -> FloatArray:
    """Body rates (p, q, r) from ZYX Euler angles and their rates, both (n, 3) as (roll, pitch, yaw)."""
    roll, pitch = euler_rad[:, 0], euler_rad[:, 1]
    droll, dpitch, dyaw = euler_rate_rad_s[:, 0], euler_rate_rad_s[:, 1], euler_rate_rad_s[:, 2]
    p = droll - dyaw * np.sin(pitch)
    q = dpitch * np.cos(roll) + dyaw * np.cos(pitch) * np.sin(roll)
    r = -dpitch * np.sin(roll) + dyaw * np.cos(pitch) * np.cos(roll)
    return np.stack([p, q, r], axis=1)


def _position_loop(w_rad_s: float, zeta: float):
    def response(s: NDArray[np.complex128]) -> NDArray[np.complex128]:
        return 1.0 / (s**2 + 2.0 * zeta * w_rad_s * s + w_rad_s**2)

    return response


class VehicleTruth:
    """The vehicle truth of one scenario and seed (see the module docstring for the model)."""

    def __init__(self, scenario: Scenario, seed: int | None = None) -> None:
        self.scenario = scenario
        self.seed = scenario.seed if seed is None else seed
        self.rate_hz = scenario.truth_rate_hz
        self.duration_s = scenario.duration_s
        origin = scenario.origin
        self._ref = (origin.lat_deg, origin.lon_deg, origin.alt_m)
        route = scenario.route
        dist = scenario.disturbance
        dt = 1.0 / self.rate_hz
        n = math.ceil((self.duration_s + _PAD_S) * self.rate_hz) + 1
        t = np.arange(n) * dt

        kernel = _hann(route.smoothing_s, self.rate_hz)
        pos, vel, acc = _route_kinematics(route, t)
        route_pos, route_vel, route_acc = (_smooth(x, kernel) for x in (pos, vel, acc))

        # Gusts: per-axis horizontal RMS from the vector RMS, vertical a fraction of it.
        per_axis = dist.gust_accel_rms_m_s2 / math.sqrt(2.0)
        self.gust: BandNoise = band_noise(
            stream(self.seed, "vehicle.gust"),
            [per_axis, per_axis, per_axis * dist.gust_vertical_ratio],
            dist.gust_band_hz,
        )
        loop = _position_loop(2.0 * math.pi * dist.position_loop_hz, dist.position_loop_damping)
        deviation = self.gust.filtered(loop)
        gust_acc, dev_pos, dev_vel, dev_acc = evaluate_together(
            t, [(self.gust, 0), (deviation, 0), (deviation, 1), (deviation, 2)]
        )
        pos_total = route_pos + dev_pos
        vel_total = route_vel + dev_vel
        acc_total = route_acc + dev_acc

        # Thrust direction: body z along g - (a - gust), i.e. the vehicle leans into its
        # acceleration and into the wind.
        thrust_acc = acc_total - gust_acc
        z_body = np.column_stack([-thrust_acc[:, 0], -thrust_acc[:, 1], GRAVITY_M_S2 - thrust_acc[:, 2]])
        z_body /= np.linalg.norm(z_body, axis=1, keepdims=True)

        yaw = self._yaw(route, route_pos, dt, kernel)
        cy, sy = np.cos(yaw), np.sin(yaw)
        # z_body in the yawed (heading) frame: Rz(yaw)^T z_body.
        wx = cy * z_body[:, 0] + sy * z_body[:, 1]
        wy = -sy * z_body[:, 0] + cy * z_body[:, 1]
        wz = z_body[:, 2]
        roll = np.arcsin(np.clip(-wy, -1.0, 1.0))
        pitch = np.arctan2(wx, wz)

        shake_rms = math.radians(dist.shake_amplitude_deg) / math.sqrt(2.0)
        self.shake: BandNoise = band_noise(stream(self.seed, "vehicle.shake"), shake_rms, dist.shake_band_hz, 3)
        euler = np.column_stack([roll, pitch, yaw]) + self.shake(t)
        euler_rate = np.gradient(euler, dt, axis=0)
        rates = euler_rates_to_body(euler, euler_rate)

        grid = np.empty((n, 15))
        grid[:, _POS] = pos_total
        grid[:, _VEL] = vel_total
        grid[:, _ACC] = acc_total
        grid[:, _EUL] = euler
        grid[:, _RATE] = rates
        self._grid = grid
        self._n = n
        hover = grid[-1].copy()
        hover[_VEL] = hover[_ACC] = hover[_RATE] = 0.0
        self._hover_row = hover
        self.t_grid_s = t

    @staticmethod
    def _yaw(route: RouteScenario, pos: FloatArray, dt: float, kernel: FloatArray) -> FloatArray:
        offset = math.radians(route.yaw_deg)
        if route.yaw_mode == "fixed":
            return np.full(pos.shape[0], offset)
        horizontal = np.hypot(pos[:, 0], pos[:, 1])
        facing = np.arctan2(-pos[:, 1], -pos[:, 0])
        # Too close to see a direction: hold the last good one (the first good one at the start).
        good = horizontal >= _FACE_MIN_RANGE_M
        if np.any(good):
            idx = np.where(good, np.arange(pos.shape[0]), 0)
            np.maximum.accumulate(idx, out=idx)
            first = int(np.argmax(good))
            idx[:first] = first
            facing = facing[idx]
        else:
            facing = np.zeros(pos.shape[0])
        target = np.unwrap(facing) + offset
        limited = _rate_limit(target, math.radians(route.max_yaw_rate_deg_s), dt)
        return _smooth(limited[:, None], kernel)[:, 0]

    def _interp(self, t_s: FloatArray) -> FloatArray:
        x_raw = np.asarray(t_s, dtype=float) * self.rate_hz
        x = np.clip(x_raw, 0.0, self._n - 1.0)
        i = np.minimum(np.floor(x).astype(np.int64), self._n - 2)
        w = (x - i)[..., None]
        rows = self._grid[i] * (1.0 - w) + self._grid[i + 1] * w
        rows[x_raw > self._n - 1.0] = self._hover_row
        return rows

    def state(self, t_s: float, *, geodetic: bool = True) -> VehicleState:
        """The truth at ``t_s`` seconds (clamped below at 0; past duration_s + 2 s, the hover).

        ``geodetic=False`` skips the geodesic (about 35 us) and leaves lat/lon NaN: for
        consumers at IMU rate that never read them.
        """
        x = max(float(t_s) * self.rate_hz, 0.0)
        if x > self._n - 1.0:
            v = self._hover_row.tolist()
        else:
            i = min(int(x), self._n - 2)
            w = x - i
            v = (self._grid[i] * (1.0 - w) + self._grid[i + 1] * w).tolist()
        north, east, down = v[0], v[1], v[2]
        roll, pitch, yaw = v[9], v[10], v[11]
        lat, lon = lat_lon_at(self._ref, north, east) if geodetic else (math.nan, math.nan)
        return VehicleState(
            t_s=float(t_s),
            position_ned_m=(north, east, down),
            velocity_ned_m_s=(v[3], v[4], v[5]),
            accel_ned_m_s2=(v[6], v[7], v[8]),
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=math.remainder(yaw, 2.0 * math.pi),
            R_nb=body_to_ned(roll, pitch, yaw),
            body_rate_rad_s=(v[12], v[13], v[14]),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=self._ref[2] - down,
        )

    def sample(self, t_s: ArrayLike) -> VehicleSamples:
        """The truth at n times (shape (n,)), as arrays; yaw is unwrapped (continuous)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        rows = self._interp(t)
        euler = rows[:, _EUL]
        R = np.stack([body_to_ned(*e) for e in euler]) if t.size else np.empty((0, 3, 3))
        return VehicleSamples(
            t_s=t,
            position_ned_m=rows[:, _POS],
            velocity_ned_m_s=rows[:, _VEL],
            accel_ned_m_s2=rows[:, _ACC],
            euler_rad=euler,
            R_nb=R,
            body_rate_rad_s=rows[:, _RATE],
        )

    def geodetic(self, north_m: ArrayLike, east_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Latitude and longitude (deg) of north/east offsets from landmark 0, arrays of one shape."""
        return lat_lon_arrays(self._ref, north_m, east_m)


__all__ = [
    "BodyTruth",
    "RouteLeg",
    "VehicleSamples",
    "VehicleState",
    "VehicleTruth",
    "euler_rates_to_body",
    "plan_route",
    "trapezoid_duration_s",
]
