"""The vehicle truth taken from a flight controller's simulator state (``sim --truth-from-fc``).

:class:`FcTruthSource` is a drop-in for :class:`~pbvs_companion.sim.vehicle.VehicleTruth` built
from ArduPilot's SIMSTATE / SIM_STATE or PX4's HIL_STATE_QUATERNION (pure: messages and times in,
states out); :class:`FcTruthFeed` taps an FC link for them and asks for the streams. Which message
gives what, and how samples are stamped and read: docs/simulator.md, "Truth from the flight
controller".
"""

from __future__ import annotations

import asyncio
import bisect
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pbvs_companion import clock
from pbvs_companion.clock import NS_PER_S
from pbvs_companion.errors import InputError
from pbvs_companion.estimation import quaternion
from pbvs_companion.fc.codec import mavlink2
from pbvs_companion.model.atmosphere import GRAVITY_M_S2
from pbvs_companion.model.geodesy import local_ne_m
from pbvs_companion.model.rotation import body_to_ned
from pbvs_companion.reconnect import LinkState, cancel_and_await
from pbvs_companion.sim.scenario import Scenario
from pbvs_companion.sim.vehicle import VehicleSamples, VehicleState, lat_lon_arrays, lat_lon_at

_LOGGER = logging.getLogger(__name__)
EXTRAPOLATE_MAX_S = 0.1
GROUND_CLEARANCE_M = 0.1
# A source (SIMSTATE for the pose, SIM_STATE for the altitude) counts as present this long.
SOURCE_FRESH_NS = NS_PER_S
STREAM_RATE_HZ = 25.0
REQUEST_PERIOD_S = 2.0
POLL_S = 0.2
SIMSTATE_ID = mavlink2.MAVLINK_MSG_ID_SIMSTATE
SIM_STATE_ID = mavlink2.MAVLINK_MSG_ID_SIM_STATE
HIL_STATE_QUATERNION_ID = mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION
# HIL_STATE_QUATERNION's specific force: the velocity difference over at least this span of FC time
# (one 25 Hz step of cm/s velocity would give ~0.25 m/s² of quantisation noise).
ACCEL_SPAN_US = 100_000
# Rates and extrapolation use sample pairs at least this far apart (see _base).
MIN_SPAN_NS = 20_000_000

# Columns of a pose row: north, east (m from landmark 0), roll, pitch, yaw (unwrapped), p, q, r,
# specific force x, y, z (body).
_N, _E, _ROLL, _PITCH, _YAW, _RATES, _FORCE = 0, 1, 2, 3, 4, slice(5, 8), slice(8, 11)


@dataclass(frozen=True, slots=True)
class FcTruthStats:
    """What the source received: counts per message type and the pose stream's span and rate."""

    simstate: int
    sim_state: int
    altitude_samples: int
    first_t_s: float | None
    last_t_s: float | None
    rate_hz: float | None
    altitude_source: str
    hil_state_quaternion: int = 0


def _base(t: list[int], i: int) -> int:
    """The sample to pair with ``i`` for a rate: the newest one at least MIN_SPAN_NS older (else 0).

    Two samples that arrived nearly together (a burst after a stall) would otherwise give a rate
    of centimetres over a millisecond, which the extrapolation turns into metres.
    """
    j = i - 1
    while j > 0 and t[i] - t[j] < MIN_SPAN_NS:
        j -= 1
    return j


def _lerp_series(t: list[int], rows: list[list[float]], t_ns: int) -> list[float] | None:
    """Row at ``t_ns``: linear between neighbours, linear extrapolation capped, held beyond."""
    n = len(t)
    if n == 0:
        return None
    if n == 1 or t_ns <= t[0]:
        return list(rows[0])
    i = bisect.bisect_right(t, t_ns)
    if i >= n:
        horizon = min(t_ns - t[-1], round(EXTRAPOLATE_MAX_S * NS_PER_S))
        i = n - 1
        t_query = t[-1] + horizon
        j = _base(t, i)
    else:
        t_query = t_ns
        j = i - 1
    t0, t1 = t[j], t[i]
    a, b = rows[j], rows[i]
    w = (t_query - t0) / (t1 - t0) if t1 > t0 else 1.0
    return [x + (y - x) * w for x, y in zip(a, b, strict=True)]


def _slope(t: list[int], rows: list[list[float]], t_ns: int, cols: tuple[int, ...]) -> tuple[float, ...]:
    """d/dt of ``cols`` over the sample pair around ``t_ns`` (the newest pair past the end)."""
    n = len(t)
    if n < 2:
        return tuple(0.0 for _ in cols)
    i = min(max(bisect.bisect_right(t, t_ns), 1), n - 1)
    j = _base(t, i)
    while i < n - 1 and t[i] - t[j] < MIN_SPAN_NS:  # at the start of the series: widen forward
        i += 1
    dt_s = (t[i] - t[j]) / NS_PER_S
    if dt_s <= 0.0:
        return tuple(0.0 for _ in cols)
    return tuple((rows[i][c] - rows[j][c]) / dt_s for c in cols)


class FcTruthSource:
    """The vehicle truth from SIMSTATE/SIM_STATE/HIL_STATE_QUATERNION (see the module docstring); ``t0_ns`` is t_s = 0."""

    def __init__(self, scenario: Scenario, t0_ns: int = 0) -> None:
        self.scenario = scenario
        origin = scenario.origin
        self._ref = (origin.lat_deg, origin.lon_deg, origin.alt_m)
        self.t0_ns = t0_ns
        self.duration_s = scenario.duration_s
        route = scenario.route
        # Before the first sample: level, on the ground at the route's start, facing landmark 0.
        self._fallback_ne = (route.start_north_m, route.start_east_m)
        self._fallback_yaw = math.atan2(-route.start_east_m, -route.start_north_m)
        self.min_height_m = float(np.linalg.norm(scenario.camera.lever_arm_body_m)) + GROUND_CLEARANCE_M
        self._pose_t: list[int] = []
        self._pose: list[list[float]] = []
        self._alt_t: dict[str, list[int]] = {
            "simstate": [],
            "sim_state": [],
            "hil_state_quaternion": [],
            "global_position_int": [],
        }
        self._alt: dict[str, list[list[float]]] = {k: [] for k in self._alt_t}
        self._last_simstate_ns: int | None = None
        # HIL_STATE_QUATERNION's recent (FC time_usec, NED velocity m/s), for its specific force
        self._hil_velocity: list[tuple[int, tuple[float, float, float]]] = []
        self._hil_offset_ns: int | None = None  # host minus FC clock, the least seen (see _hil_time_ns)
        self._hil_last_fc_ns: int | None = None
        self.counts = {"SIMSTATE": 0, "SIM_STATE": 0, "HIL_STATE_QUATERNION": 0, "GLOBAL_POSITION_INT": 0}
        self.rejected = 0

    # --- input ----------------------------------------------------------------------------------
    def observe(self, msg: Any, t_ns: int) -> bool:
        """Take one MAVLink message received at host ``t_ns``; True if it was a truth sample."""
        mtype = msg.get_type()
        if mtype == "SIMSTATE":
            self.counts["SIMSTATE"] += 1
            self._last_simstate_ns = t_ns
            alt = getattr(msg, "alt", None)  # not in today's dialect; used if a dialect adds it
            if alt is not None and math.isfinite(alt):
                self._add_alt("simstate", t_ns, float(alt))
            return self._add_pose(
                t_ns,
                msg.lat * 1e-7,
                msg.lng * 1e-7,
                (msg.roll, msg.pitch, msg.yaw),
                (msg.xgyro, msg.ygyro, msg.zgyro),
                (msg.xacc, msg.yacc, msg.zacc),
            )
        if mtype == "SIM_STATE":
            self.counts["SIM_STATE"] += 1
            lat = msg.lat_int * 1e-7 if getattr(msg, "lat_int", 0) else float(msg.lat)
            lon = msg.lon_int * 1e-7 if getattr(msg, "lon_int", 0) else float(msg.lon)
            if math.isfinite(msg.alt):
                self._add_alt("sim_state", t_ns, float(msg.alt))
            if self._last_simstate_ns is not None and t_ns - self._last_simstate_ns < SOURCE_FRESH_NS:
                return True  # SIMSTATE is the pose stream; this one gave the altitude
            return self._add_pose(
                t_ns,
                lat,
                lon,
                (msg.roll, msg.pitch, msg.yaw),
                (msg.xgyro, msg.ygyro, msg.zgyro),
                (msg.xacc, msg.yacc, msg.zacc),
            )
        if mtype == "HIL_STATE_QUATERNION":
            return self._observe_hil_state(msg, t_ns)
        if mtype == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:
                return False
            self.counts["GLOBAL_POSITION_INT"] += 1
            self._add_alt("global_position_int", t_ns, msg.alt / 1000.0)
        return False

    def _observe_hil_state(self, msg: Any, t_ns: int) -> bool:
        """PX4's HIL_STATE_QUATERNION: the pose unless SIMSTATE is present, and an altitude."""
        self.counts["HIL_STATE_QUATERNION"] += 1
        t_ns = self._hil_time_ns(int(msg.time_usec), t_ns)
        q = [float(v) for v in msg.attitude_quaternion]
        vel = (msg.vx / 100.0, msg.vy / 100.0, msg.vz / 100.0)
        if not all(math.isfinite(v) for v in q) or math.fsum(v * v for v in q) < 0.5:
            self.rejected += 1
            return False
        R_nb = quaternion.to_matrix(quaternion.normalize(np.asarray(q)))
        euler = (
            math.atan2(R_nb[2, 1], R_nb[2, 2]),
            math.asin(max(-1.0, min(1.0, -R_nb[2, 0]))),
            math.atan2(R_nb[1, 0], R_nb[0, 0]),
        )
        force = R_nb.T @ (np.asarray(self._hil_accel_ned(int(msg.time_usec), vel)) - [0.0, 0.0, GRAVITY_M_S2])
        if msg.lat or msg.lon:
            self._add_alt("hil_state_quaternion", t_ns, msg.alt / 1000.0)
        if self._last_simstate_ns is not None and t_ns - self._last_simstate_ns < SOURCE_FRESH_NS:
            return True
        rates = (msg.rollspeed, msg.pitchspeed, msg.yawspeed)
        return self._add_pose(t_ns, msg.lat * 1e-7, msg.lon * 1e-7, euler, rates, tuple(map(float, force)))

    def _hil_time_ns(self, time_us: int, arrival_ns: int) -> int:
        """Host time of a HIL_STATE_QUATERNION sample: its FC ``time_usec`` plus the least delay seen.

        Arrival times bunch up when the host is busy (samples 40 ms apart at the FC arrive 1 ms
        apart); the FC's own clock keeps their spacing. A clock going back (an FC restart) starts over.
        """
        fc_ns = time_us * 1000
        offset_ns = arrival_ns - fc_ns
        last = self._hil_last_fc_ns
        if self._hil_offset_ns is None or offset_ns < self._hil_offset_ns or (last is not None and fc_ns < last):
            self._hil_offset_ns = offset_ns
        self._hil_last_fc_ns = fc_ns
        mapped = fc_ns + self._hil_offset_ns
        if self._pose_t and mapped <= self._pose_t[-1] and (last is None or fc_ns > last):
            mapped = self._pose_t[-1] + 1  # a smaller delay was just learnt: keep the series in order
        return mapped

    def _hil_accel_ned(self, time_us: int, vel: tuple[float, float, float]) -> tuple[float, float, float]:
        """NED acceleration (m/s²): the velocity change since the newest sample >= ACCEL_SPAN_US older."""
        history = self._hil_velocity
        if history and time_us <= history[-1][0]:
            history.clear()  # the FC restarted (or reordered): start over, no acceleration from it
        history.append((time_us, vel))
        while len(history) > 2 and time_us - history[1][0] >= ACCEL_SPAN_US:
            history.pop(0)
        t_old, v_old = history[0]
        if time_us - t_old < ACCEL_SPAN_US:
            return (0.0, 0.0, 0.0)
        dt_s = (time_us - t_old) * 1e-6
        return tuple((a - b) / dt_s for a, b in zip(vel, v_old, strict=True))  # type: ignore[return-value]

    def _add_alt(self, source: str, t_ns: int, alt_m: float) -> None:
        times = self._alt_t[source]
        if times and t_ns < times[-1]:
            return
        times.append(t_ns)
        self._alt[source].append([alt_m])

    def _add_pose(
        self,
        t_ns: int,
        lat_deg: float,
        lon_deg: float,
        euler_rad: tuple[float, float, float],
        rates_rad_s: tuple[float, float, float],
        force_b_m_s2: tuple[float, float, float],
    ) -> bool:
        values = (lat_deg, lon_deg, *euler_rad, *rates_rad_s, *force_b_m_s2)
        if not all(math.isfinite(v) for v in values) or (lat_deg == 0.0 and lon_deg == 0.0):
            self.rejected += 1  # an FC without a position yet, or garbage: counted, dropped
            return False
        if self._pose_t and t_ns < self._pose_t[-1]:
            self.rejected += 1
            return False
        north, east = local_ne_m(self._ref[0], self._ref[1], lat_deg, lon_deg)
        yaw = float(euler_rad[2])
        if self._pose:
            last = self._pose[-1][_YAW]
            yaw = last + math.remainder(yaw - last, 2.0 * math.pi)  # unwrapped: interpolation stays short
        self._pose_t.append(t_ns)
        self._pose.append(
            [
                north,
                east,
                float(euler_rad[0]),
                float(euler_rad[1]),
                yaw,
                *map(float, rates_rad_s),
                *map(float, force_b_m_s2),
            ]
        )
        return True

    # --- queries --------------------------------------------------------------------------------
    @property
    def has_samples(self) -> bool:
        return bool(self._pose_t)

    def altitude_source(self, t_ns: int | None = None) -> str:
        """Which altitude series is used at ``t_ns`` (the newest sample time if None)."""
        if t_ns is None:
            t_ns = self._pose_t[-1] if self._pose_t else 0
        for source in ("simstate", "sim_state", "hil_state_quaternion"):
            times = self._alt_t[source]
            if times and times[0] - SOURCE_FRESH_NS <= t_ns <= times[-1] + SOURCE_FRESH_NS:
                return source
        if self._alt_t["global_position_int"]:
            return "global_position_int"
        return "none"

    def _alt_at(self, t_ns: int) -> tuple[float, float]:
        """Altitude (m MSL) and its rate (m/s, up) at ``t_ns``; the landmark plane if none is known."""
        source = self.altitude_source(t_ns)
        if source == "none":
            return self._ref[2], 0.0
        times, rows = self._alt_t[source], self._alt[source]
        row = _lerp_series(times, rows, t_ns)
        assert row is not None
        return row[0], _slope(times, rows, t_ns, (0,))[0]

    def _row(self, t_s: float) -> tuple[list[float], float, tuple[float, float, float]]:
        """Pose row, altitude and NED velocity at ``t_s``."""
        t_ns = self.t0_ns + round(t_s * NS_PER_S)
        row = _lerp_series(self._pose_t, self._pose, t_ns)
        if row is None:
            north, east = self._fallback_ne
            row = [north, east, 0.0, 0.0, self._fallback_yaw, 0.0, 0.0, 0.0, 0.0, 0.0, -GRAVITY_M_S2]
            return row, self._ref[2] + self.min_height_m, (0.0, 0.0, 0.0)
        alt_m, climb_m_s = self._alt_at(t_ns)
        if alt_m < self._ref[2] + self.min_height_m:
            alt_m, climb_m_s = self._ref[2] + self.min_height_m, 0.0
        vn, ve = _slope(self._pose_t, self._pose, t_ns, (_N, _E))
        return row, alt_m, (vn, ve, -climb_m_s)

    def state(self, t_s: float, *, geodetic: bool = True) -> VehicleState:
        """The truth at ``t_s`` seconds after ``t0_ns`` (as :meth:`VehicleTruth.state`)."""
        row, alt_m, vel = self._row(t_s)
        north, east = row[_N], row[_E]
        down = self._ref[2] - alt_m
        roll, pitch, yaw = row[_ROLL], row[_PITCH], row[_YAW]
        R_nb = body_to_ned(roll, pitch, yaw)
        # Kinematic acceleration from the specific force: a = R f + g (NED, g down).
        accel = R_nb @ np.asarray(row[_FORCE]) + np.array([0.0, 0.0, GRAVITY_M_S2])
        lat, lon = lat_lon_at(self._ref, north, east) if geodetic else (math.nan, math.nan)
        return VehicleState(
            t_s=float(t_s),
            position_ned_m=(north, east, down),
            velocity_ned_m_s=vel,
            accel_ned_m_s2=(float(accel[0]), float(accel[1]), float(accel[2])),
            roll_rad=roll,
            pitch_rad=pitch,
            yaw_rad=math.remainder(yaw, 2.0 * math.pi),
            R_nb=R_nb,
            body_rate_rad_s=(row[5], row[6], row[7]),
            lat_deg=lat,
            lon_deg=lon,
            alt_m=alt_m,
        )

    def sample(self, t_s: ArrayLike) -> VehicleSamples:
        """The truth at n times (shape (n,)), as arrays; yaw is unwrapped (continuous)."""
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        states = [self.state(float(x), geodetic=False) for x in t]

        def stack(get: Callable[[VehicleState], Any], width: int) -> NDArray[np.float64]:
            return np.array([get(s) for s in states], dtype=float).reshape(-1, width)

        euler = stack(lambda s: (s.roll_rad, s.pitch_rad, s.yaw_rad), 3)
        if len(euler):
            euler[:, 2] = np.unwrap(euler[:, 2])
        return VehicleSamples(
            t_s=t,
            position_ned_m=stack(lambda s: s.position_ned_m, 3),
            velocity_ned_m_s=stack(lambda s: s.velocity_ned_m_s, 3),
            accel_ned_m_s2=stack(lambda s: s.accel_ned_m_s2, 3),
            euler_rad=euler,
            R_nb=np.stack([s.R_nb for s in states]) if states else np.empty((0, 3, 3)),
            body_rate_rad_s=stack(lambda s: s.body_rate_rad_s, 3),
        )

    def geodetic(self, north_m: ArrayLike, east_m: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Latitude and longitude (deg) of north/east offsets from landmark 0, arrays of one shape."""
        return lat_lon_arrays(self._ref, north_m, east_m)

    def stats(self) -> FcTruthStats:
        times = self._pose_t
        first = (times[0] - self.t0_ns) / NS_PER_S if times else None
        last = (times[-1] - self.t0_ns) / NS_PER_S if times else None
        rate = (
            (len(times) - 1) / ((times[-1] - times[0]) / NS_PER_S) if len(times) > 1 and times[-1] > times[0] else None
        )
        return FcTruthStats(
            simstate=self.counts["SIMSTATE"],
            sim_state=self.counts["SIM_STATE"],
            altitude_samples=sum(len(v) for v in self._alt_t.values()),
            first_t_s=first,
            last_t_s=last,
            rate_hz=rate,
            altitude_source=self.altitude_source(),
            hil_state_quaternion=self.counts["HIL_STATE_QUATERNION"],
        )

    def report(self) -> dict[str, Any]:
        """The ``fc_truth`` object of the sim report (medians: where the FC's vehicle was)."""
        s = self.stats()
        ranges = [math.hypot(r[_N], r[_E]) for r in self._pose]
        heights = [self._alt_at(t)[0] - self._ref[2] for t in self._pose_t]
        return {
            "median_range_m": float(np.median(ranges)) if ranges else None,
            "median_height_m": float(np.median(heights)) if heights else None,
            "simstate": s.simstate,
            "sim_state": s.sim_state,
            "hil_state_quaternion": s.hil_state_quaternion,
            "rejected": self.rejected,
            "first_sample_s": s.first_t_s,
            "last_sample_s": s.last_t_s,
            "rate_hz": s.rate_hz,
            "altitude_source": s.altitude_source,
        }


class FcTruthFeed:
    """Feeds an :class:`FcTruthSource` from the daemon's FC link and keeps the streams requested.

    It observes every message the link decodes (from the autopilot the link locked onto) and
    asks for the autopilot's truth streams at ``rate_hz`` (ArduPilot: SIMSTATE and SIM_STATE;
    PX4: HIL_STATE_QUATERNION; all three for another), again every 2 s while the pose stream is quiet
    (an FC may drop a request sent before it was ready).
    """

    def __init__(self, source: FcTruthSource, link: Any, rate_hz: float = STREAM_RATE_HZ) -> None:
        self.source = source
        self.link = link
        self.rate_hz = rate_hz
        self._task: asyncio.Task[None] | None = None
        self._tapped = False
        self._remove: Callable[[], None] | None = None

    def attach(self) -> None:
        """Observe the link's messages: call before the link starts (nothing is missed)."""
        if self._tapped:
            return

        def observe(msg: Any, t_ns: int) -> None:
            try:
                self.source.observe(msg, t_ns)
            except Exception:  # a peer's odd message is dropped, never raised into the link
                self.source.rejected += 1

        self._remove = self.link.on_message(observe)
        self._tapped = True

    async def start(self) -> None:
        self.attach()
        if self._task is None:
            self._task = asyncio.create_task(self._run(), name="sim-fc-truth-feed")

    async def stop(self) -> None:
        """Stop requesting and observing."""
        if self._remove is not None:
            self._remove()
            self._remove = None
            self._tapped = False
        task, self._task = self._task, None
        await cancel_and_await(task)

    async def wait_first_sample(self, endpoint: str, timeout_s: float) -> None:
        """Until the first pose sample; InputError (a usage problem: not a simulator) on timeout."""
        deadline_ns = clock.monotonic_ns() + round(timeout_s * NS_PER_S)
        while not self.source.has_samples:
            if clock.monotonic_ns() > deadline_ns:
                raise InputError(
                    f"--truth-from-fc: no SIMSTATE, SIM_STATE or HIL_STATE_QUATERNION from {endpoint} within {timeout_s:.0f} s "
                    "(it needs a simulated FC: ArduPilot SITL, PX4 SIH)"
                )
            await asyncio.sleep(0.05)

    def _request(self, msg_id: int) -> None:
        msg = mavlink2.MAVLink_command_long_message(
            self.link.target_system,
            self.link.target_component,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            float(msg_id),
            1e6 / self.rate_hz,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self.link.send(msg)

    def _stream_ids(self) -> tuple[int, ...]:
        """The truth streams this autopilot has (ArduPilot answers a STATUSTEXT for an unknown one)."""
        autopilot = getattr(getattr(self.link, "autopilot", None), "value", "unknown")
        if autopilot == "px4":
            return (HIL_STATE_QUATERNION_ID,)
        if autopilot == "ardupilot":
            return (SIMSTATE_ID, SIM_STATE_ID)
        return (SIMSTATE_ID, SIM_STATE_ID, HIL_STATE_QUATERNION_ID)

    async def _run(self) -> None:
        warned = False
        started_ns = clock.monotonic_ns()
        last_request_ns: int | None = None
        while True:
            now = clock.monotonic_ns()
            src = self.source
            quiet = not src._pose_t or now - src._pose_t[-1] > SOURCE_FRESH_NS
            due = last_request_ns is None or now - last_request_ns >= REQUEST_PERIOD_S * NS_PER_S
            if quiet and due and self.link.target_system and self.link.state == LinkState.UP:
                for msg_id in self._stream_ids():
                    self._request(msg_id)
                last_request_ns = now
            if not warned and not src._pose_t and now - started_ns > 10 * NS_PER_S:
                _LOGGER.warning(
                    "--truth-from-fc: no SIMSTATE, SIM_STATE or HIL_STATE_QUATERNION from the FC yet (is it a simulator?)"
                )
                warned = True
            await asyncio.sleep(POLL_S)


__all__ = ["EXTRAPOLATE_MAX_S", "FcTruthFeed", "FcTruthSource", "FcTruthStats"]
