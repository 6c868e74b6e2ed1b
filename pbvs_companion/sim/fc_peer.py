"""The autopilot test double: MAVLink 2 as ArduPilot or PX4 over loopback UDP or TCP.

What it sends, answers and records: docs/simulator.md, "Emulators". A test double, not SITL.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import random
import struct
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pbvs_companion import clock
from pbvs_companion.clock import NS_PER_S
from pbvs_companion.errors import InputError, LinkError
from pbvs_companion.fc.codec import MavCodec, mavlink2, signing_timestamp
from pbvs_companion.fc.encoders import GeoOrigin, deg_e7
from pbvs_companion.model.atmosphere import altitude_pressure_pa
from pbvs_companion.reconnect import cancel_and_await
from pbvs_companion.sim.loopback import ReplyUdp

log = logging.getLogger(__name__)

TICK_S = 0.01
# Default stream rates (Hz) before any SET_MESSAGE_INTERVAL.
DEFAULT_RATES_HZ: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: 10.0,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.5,
    mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
}
# Streamed only when asked for (as SITL's truth is), at this rate for an interval of 0.
ON_REQUEST_RATES_HZ: dict[int, float] = {
    mavlink2.MAVLINK_MSG_ID_SIMSTATE: 10.0,
    mavlink2.MAVLINK_MSG_ID_SIM_STATE: 10.0,
}
_GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True, slots=True)
class GnssPoint:
    """The GNSS state from ``t_s`` (seconds since the peer started) until the next point."""

    t_s: float
    fix_type: int = 3
    hdop: float = 0.8
    h_acc_m: float = 0.6
    satellites: int = 14


@dataclass(frozen=True, slots=True)
class GnssProfile:
    """Piecewise-constant GNSS profile, plus optional uniform HDOP noise (``±hdop_noise``)."""

    points: tuple[GnssPoint, ...] = (GnssPoint(0.0),)
    hdop_noise: float = 0.0
    seed: int = 1

    def at(self, t_s: float, rng: random.Random | None = None) -> GnssPoint:
        current = self.points[0]
        for point in self.points:
            if point.t_s <= t_s:
                current = point
            else:
                break
        if self.hdop_noise > 0.0 and rng is not None and math.isfinite(current.hdop):
            noisy = max(0.01, current.hdop + rng.uniform(-self.hdop_noise, self.hdop_noise))
            current = GnssPoint(current.t_s, current.fix_type, noisy, current.h_acc_m, current.satellites)
        return current


def profile_from_dict(data: dict[str, Any]) -> GnssProfile:
    """``{"points": [{"t_s": 0, "hdop": 0.8, ...}, ...], "hdop_noise": 0.0, "seed": 1}``."""
    try:
        points = tuple(sorted((GnssPoint(**dict(p.items())) for p in data["points"]), key=lambda p: p.t_s))
        if not points:
            raise ValueError("no points")
        return GnssProfile(points, float(data.get("hdop_noise", 0.0)), int(data.get("seed", 1)))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad GNSS profile: {exc}") from None


def load_profile(path: str | Path) -> GnssProfile:
    """Read a GNSS profile from a .toml or .json file (same schema as :func:`profile_from_dict`)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
        data = tomllib.loads(text) if path.suffix == ".toml" else json.loads(text)
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read GNSS profile {path}: {exc}") from None
    return profile_from_dict(data)


@dataclass(frozen=True, slots=True)
class Received:
    """One decoded message the peer received, with its host monotonic arrival time."""

    t_ns: int
    msg: Any

    @property
    def type(self) -> str:
        return self.msg.get_type()


@dataclass(slots=True)
class _Truth:
    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_m: float = 584.0
    vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ekf_vel_ned_m_s: tuple[float, float, float] | None = None
    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    yaw_rad: float = 0.0
    body_rate_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    specific_force_b_m_s2: tuple[float, float, float] = (0.0, 0.0, -_GRAVITY_M_S2)


class AutopilotPeer:
    """The fake autopilot. ``listen`` is ``udp:HOST:PORT`` or ``tcp:HOST:PORT`` (port 0 = any)."""

    def __init__(
        self,
        listen: str = "udp:127.0.0.1:0",
        autopilot: Literal["ardupilot", "px4"] = "ardupilot",
        profile: GnssProfile | None = None,
        *,
        system_id: int = 1,
        component_id: int = 1,
        signing_key: bytes | None = None,
        origin: GeoOrigin | None = None,
        home: GeoOrigin | None = None,
        on_message: Callable[[Received], None] | None = None,
        clock_ns: Callable[[], int] = clock.monotonic_ns,
        wall_clock_ns: Callable[[], int] = clock.wall_ns,
    ) -> None:
        kind, _, rest = listen.partition(":")
        host, _, port = rest.rpartition(":")
        if kind not in ("udp", "tcp") or not host or not port.isdigit():
            raise InputError(f"bad listen address {listen!r}: expected udp:HOST:PORT or tcp:HOST:PORT")
        self.kind, self.host, self._port = kind, host, int(port)
        self.autopilot = autopilot
        self.profile = profile or GnssProfile()
        self.system_id, self.component_id = system_id, component_id
        self.codec = MavCodec(system_id, component_id)
        self._signing_key = signing_key
        self.origin, self.home = origin, home  # GPS_GLOBAL_ORIGIN and HOME_POSITION, when set
        self._on_message = on_message
        self._clock, self._wall_clock = clock_ns, wall_clock_ns
        self._truth = _Truth()
        self._rng = random.Random(self.profile.seed)
        self.received: list[Received] = []
        self.intervals_us: dict[int, float] = {}
        self.params: dict[str, float] = {"GPS_PRIMARY": 0.0}
        self.ekf_source_set = 1  # ArduPilot's MAV_CMD_SET_EKF_SOURCE_SET: the one the EKF uses now
        # MAV_PARAM_TYPE per name (REAL32 if absent); PX4 sends integer types bytewise.
        self.param_types: dict[str, int] = {}
        self._gnss_frozen_usec: int | None = None
        self.ekf_flags = 0x3FF if autopilot == "ardupilot" else 0x1FF
        self.armed = False  # HEARTBEAT's MAV_MODE_FLAG_SAFETY_ARMED
        self.tx_errors = 0
        self.gps_raw_sent: list[tuple[int, GnssPoint]] = []
        self._rates_hz = dict(DEFAULT_RATES_HZ)
        self._next_due: dict[int, int] = {}
        self._udp = ReplyUdp(self._on_bytes, self._count_tx_error)
        self._server: asyncio.Server | None = None
        self._writers: list[asyncio.StreamWriter] = []
        self._client_tasks: set[asyncio.Task[None]] = set()
        self._task: asyncio.Task[None] | None = None
        self._t0_ns = 0  # the GNSS profile's clock (restarted by set_profile)
        self._boot_ns = 0  # time_boot_ms counts from here: it never steps back, as an FC's does not
        self._paused = False
        # Plug-ins (sim/gimbal_manager_peer.py): a responder returns True for a message it answered
        # (the peer then sends no ACK of its own); extra streams are built by id, at the asked rate.
        self.responders: list[Callable[[Any], bool]] = []
        self.extra_streams: dict[int, Callable[[int], Any]] = {}
        # What ATTITUDE_QUATERNION and SCALED_PRESSURE report at the send time (host ns): the
        # simulator's EKF attitude (truth and a heading error) and barometer. None: the held truth.
        self.attitude_source: Callable[[int], tuple[float, float, float]] | None = None
        # ATTITUDE_QUATERNION's body rates at the send time (None: set_body_motion's).
        self.body_rate_source: Callable[[int], tuple[float, float, float]] | None = None
        self.pressure_source: Callable[[int], float] | None = None

    # ----------------------------------------------------------------- lifecycle
    @property
    def port(self) -> int:
        return self._port

    @property
    def address(self) -> str:
        return f"{self.kind}:{self.host}:{self._port}"

    async def start(self) -> None:
        if self._signing_key is not None:
            self.codec.enable_signing(self._signing_key, 0, signing_timestamp(self._wall_clock()))
        try:
            if self.kind == "udp":
                self._port = await self._udp.open(self.host, self._port)
            else:
                self._server = await asyncio.start_server(self._serve_client, self.host, self._port)
                self._port = self._server.sockets[0].getsockname()[1]
        except OSError as exc:
            raise LinkError(f"test peer cannot listen on {self.kind}:{self.host}:{self._port}: {exc}") from exc
        self._t0_ns = self._boot_ns = self._clock()
        self._task = asyncio.create_task(self._run(), name=f"fc-peer-{self.autopilot}")

    async def stop(self) -> None:
        task, self._task = self._task, None
        await cancel_and_await(task)
        self._udp.close()
        for writer in self._writers:
            writer.close()
        self._writers.clear()
        for client in list(self._client_tasks):
            client.cancel()
        for client in list(self._client_tasks):
            with contextlib.suppress(asyncio.CancelledError):
                await client
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None

    async def _serve_client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        if task is not None:
            self._client_tasks.add(task)
        self._writers.append(writer)
        try:
            while data := await reader.read(4096):
                self._on_bytes(data)
        except (ConnectionError, asyncio.CancelledError):
            pass
        finally:
            if writer in self._writers:
                self._writers.remove(writer)
            writer.close()
            if task is not None:
                self._client_tasks.discard(task)

    # ----------------------------------------------------------------- simulator hooks
    def set_truth(
        self, lat_deg: float, lon_deg: float, alt_m: float, vel_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> None:
        """The vehicle's true position (GPS_RAW_INT and GLOBAL_POSITION_INT report it)."""
        self._truth.lat_deg, self._truth.lon_deg, self._truth.alt_m = lat_deg, lon_deg, alt_m
        self._truth.vel_ned_m_s = vel_ned_m_s

    def set_ekf_velocity(self, vel_ned_m_s: tuple[float, float, float] | None) -> None:
        """The velocity GLOBAL_POSITION_INT reports (an EKF's, inertial); None: the GNSS velocity."""
        self._truth.ekf_vel_ned_m_s = vel_ned_m_s

    def set_attitude(self, roll_rad: float, pitch_rad: float, yaw_rad: float) -> None:
        """The vehicle's true attitude (ATTITUDE reports it)."""
        self._truth.roll_rad, self._truth.pitch_rad, self._truth.yaw_rad = roll_rad, pitch_rad, yaw_rad

    def set_body_motion(
        self, body_rate_rad_s: tuple[float, float, float], specific_force_b_m_s2: tuple[float, float, float]
    ) -> None:
        """Body rates and accelerometer reading (body axes; (0, 0, -g) at rest) for SIMSTATE/SIM_STATE."""
        self._truth.body_rate_rad_s = body_rate_rad_s
        self._truth.specific_force_b_m_s2 = specific_force_b_m_s2

    def set_profile(self, profile: GnssProfile, restart_clock: bool = True) -> None:
        self.profile = profile
        self._rng = random.Random(profile.seed)
        if restart_clock:
            self._t0_ns = self._clock()

    def align_profile_clock(self, t0_ns: int) -> None:
        """Run the GNSS profile's clock from ``t0_ns`` (host monotonic): the simulator's scenario time."""
        self._t0_ns = t0_ns

    def connect_to(self, host: str, port: int) -> None:
        """Send to ``host:port`` before anything arrives from there (an FC whose MAVLink port is
        set to send to a companion's ``udpin`` address)."""
        self._udp.peer = (host, port)

    def freeze_gnss(self, frozen: bool = True) -> None:
        """Keep re-sending the last GPS_RAW_INT sample (same time_usec), as ArduPilot does for 4 s
        after its receiver goes silent."""
        self._gnss_frozen_usec = self._wall_clock() // 1000 if frozen else None

    def pause(self, paused: bool = True) -> None:
        """Stop (or resume) sending anything, as if the FC went silent."""
        self._paused = paused

    # ----------------------------------------------------------------- recording
    def messages(self, mtype: str) -> list[Received]:
        return [r for r in self.received if r.type == mtype]

    def navigates_on_own_gnss(self) -> bool:
        """The EKF fuses GPS1: GPS_PRIMARY not switched to another instance, and no EKF source set
        other than 1 asked for (ArduPilot's switches, docs/flight-controller.md)."""
        if self.params.get("GPS_PRIMARY", 0.0) != 0.0:
            return False
        return self.ekf_source_set == 1

    def commands(self, command: int) -> list[Received]:
        return [r for r in self.received if r.type in ("COMMAND_LONG", "COMMAND_INT") and r.msg.command == command]

    def clear(self) -> None:
        self.received.clear()

    # ----------------------------------------------------------------- I/O
    def send(self, msg: Any) -> None:
        self.send_raw(self.codec.encode(msg))

    def send_raw(self, data: bytes) -> None:
        """Send bytes as they are (for malformed-input tests); nothing while paused."""
        if self._paused:
            return
        self._udp.send(data)
        for writer in self._writers:
            writer.write(data)

    def _count_tx_error(self, _exc: Exception) -> None:
        self.tx_errors += 1

    def _on_bytes(self, data: bytes) -> None:
        t_ns = self._clock()
        for msg in self.codec.feed(data):
            rec = Received(t_ns, msg)
            self.received.append(rec)
            try:
                self._respond(msg)
            except Exception:
                log.exception("test peer failed to answer %s", msg.get_type())
            if self._on_message is not None:
                self._on_message(rec)

    def _ack(self, command: int, result: int = mavlink2.MAV_RESULT_ACCEPTED) -> None:
        self.send(mavlink2.MAVLink_command_ack_message(command, result, 0, 0, 0, 0))

    def _respond(self, msg: Any) -> None:
        if any(responder(msg) for responder in self.responders):
            return
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if mtype == "COMMAND_LONG" and msg.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
                msg_id, interval = int(msg.param1), msg.param2
                self.intervals_us[msg_id] = interval
                if interval < 0:
                    self._rates_hz[msg_id] = 0.0
                elif interval == 0:
                    self._rates_hz[msg_id] = DEFAULT_RATES_HZ.get(msg_id, ON_REQUEST_RATES_HZ.get(msg_id, 1.0))
                else:
                    self._rates_hz[msg_id] = 1e6 / interval
                self._next_due.pop(msg_id, None)
            elif msg.command == mavlink2.MAV_CMD_SET_EKF_SOURCE_SET:
                self.ekf_source_set = int(msg.param1)
            self._ack(msg.command)
        elif mtype == "PARAM_SET":
            name = msg.param_id
            self.params[name] = msg.param_value
            self.send(
                mavlink2.MAVLink_param_value_message(
                    name.encode(), msg.param_value, msg.param_type, len(self.params), 0
                )
            )
        elif mtype == "PARAM_REQUEST_READ" and msg.param_id in self.params:
            self._send_param(msg.param_id)
        elif mtype == "SET_GPS_GLOBAL_ORIGIN":
            self.origin = GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)
            self._send_origin()

    def _send_param(self, name: str) -> None:
        value = self.params[name]
        ptype = self.param_types.get(name, mavlink2.MAV_PARAM_TYPE_REAL32)
        if self.autopilot == "px4" and ptype == mavlink2.MAV_PARAM_TYPE_INT32:
            # PX4's bytewise encoding: the int32's bytes in the float field.
            value = struct.unpack("<f", struct.pack("<i", round(value)))[0]
        index = sorted(self.params).index(name)
        self.send(mavlink2.MAVLink_param_value_message(name.encode(), value, ptype, len(self.params), index))

    # ----------------------------------------------------------------- streams
    async def _run(self) -> None:
        while True:
            now = self._clock()
            if not self._paused:
                for msg_id, rate_hz in self._rates_hz.items():
                    if rate_hz <= 0.0:
                        continue
                    due = self._next_due.get(msg_id, now)
                    if now >= due:
                        self._send_stream(msg_id, now)
                        self._next_due[msg_id] = max(due + round(NS_PER_S / rate_hz), now)
            await asyncio.sleep(TICK_S)

    def _send_origin(self) -> None:
        if self.origin is not None:
            o = self.origin
            self.send(
                mavlink2.MAVLink_gps_global_origin_message(
                    deg_e7(o.lat_deg), deg_e7(o.lon_deg), round(o.alt_m * 1000), 0
                )
            )

    def _send_stream(self, msg_id: int, now: int) -> None:
        if msg_id == mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN:
            self._send_origin()
            return
        extra = self.extra_streams.get(msg_id)
        if extra is not None:
            msg = extra(now)
        else:
            build = _STREAM_BUILDERS.get(msg_id)
            msg = None if build is None else build(self, self._truth, now)
        if msg is not None:
            self.send(msg)

    def _boot_ms(self, now: int) -> int:
        return ((now - self._boot_ns) // 1_000_000) % (1 << 32)

    def _heartbeat(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        ap = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA if self.autopilot == "ardupilot" else mavlink2.MAV_AUTOPILOT_PX4
        return mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR,
            ap,
            mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0,
            0,
            mavlink2.MAV_STATE_ACTIVE if self.armed else mavlink2.MAV_STATE_STANDBY,
            3,
        )

    def _gps_raw_int(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        point = self.profile.at((now - self._t0_ns) / NS_PER_S, self._rng)
        self.gps_raw_sent.append((now, point))
        vn, ve, _ = t.vel_ned_m_s
        return mavlink2.MAVLink_gps_raw_int_message(
            time_usec=self._gnss_frozen_usec or self._wall_clock() // 1000,
            fix_type=point.fix_type,
            lat=deg_e7(t.lat_deg),
            lon=deg_e7(t.lon_deg),
            alt=round(t.alt_m * 1000),
            eph=65535 if not math.isfinite(point.hdop) else min(65534, round(point.hdop * 100)),
            epv=65535,
            vel=round(math.hypot(vn, ve) * 100),
            cog=round(math.degrees(math.atan2(ve, vn)) % 360 * 100),
            satellites_visible=point.satellites,
            alt_ellipsoid=0,
            h_acc=0 if not math.isfinite(point.h_acc_m) else round(point.h_acc_m * 1000),
            v_acc=0,
            vel_acc=0,
            hdg_acc=0,
            yaw=0,
        )

    def _system_time(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_system_time_message(self._wall_clock() // 1000, self._boot_ms(now))

    def _attitude(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_attitude_message(self._boot_ms(now), t.roll_rad, t.pitch_rad, t.yaw_rad, 0.0, 0.0, 0.0)

    def _attitude_quaternion(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        source = self.attitude_source
        roll, pitch, yaw = source(now) if source is not None else (t.roll_rad, t.pitch_rad, t.yaw_rad)
        rates = t.body_rate_rad_s if self.body_rate_source is None else self.body_rate_source(now)
        return mavlink2.MAVLink_attitude_quaternion_message(
            self._boot_ms(now), *_quaternion(roll, pitch, yaw), *rates, [0.0, 0.0, 0.0, 0.0]
        )

    def _scaled_pressure(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        pressure_pa = self.pressure_source(now) if self.pressure_source is not None else altitude_pressure_pa(t.alt_m)
        return mavlink2.MAVLink_scaled_pressure_message(self._boot_ms(now), pressure_pa / 100.0, 0.0, 2500, 0)

    def _global_position_int(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        vn, ve, vd = t.ekf_vel_ned_m_s if t.ekf_vel_ned_m_s is not None else t.vel_ned_m_s
        rel_mm = round((t.alt_m - (self.home.alt_m if self.home else t.alt_m)) * 1000)
        return mavlink2.MAVLink_global_position_int_message(
            self._boot_ms(now), deg_e7(t.lat_deg), deg_e7(t.lon_deg), round(t.alt_m * 1000), rel_mm,
            round(vn * 100), round(ve * 100), round(vd * 100), round(math.degrees(t.yaw_rad) % 360 * 100),
        )  # fmt: skip

    def _home_position(self, t: _Truth, now: int) -> mavlink2.MAVLink_message | None:
        h = self.home
        if h is None:
            return None
        no_offset = (0.0, 0.0, 0.0)
        return mavlink2.MAVLink_home_position_message(
            deg_e7(h.lat_deg), deg_e7(h.lon_deg), round(h.alt_m * 1000), *no_offset, [1.0, 0.0, 0.0, 0.0], *no_offset, 0
        )

    def _ekf_status_report(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_ekf_status_report_message(self.ekf_flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0)

    def _simstate(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        return mavlink2.MAVLink_simstate_message(
            t.roll_rad, t.pitch_rad, t.yaw_rad, *t.specific_force_b_m_s2, *t.body_rate_rad_s,
            deg_e7(t.lat_deg), deg_e7(t.lon_deg),
        )  # fmt: skip

    def _sim_state(self, t: _Truth, now: int) -> mavlink2.MAVLink_message:
        q = _quaternion(t.roll_rad, t.pitch_rad, t.yaw_rad)
        return mavlink2.MAVLink_sim_state_message(
            *q, t.roll_rad, t.pitch_rad, t.yaw_rad, *t.specific_force_b_m_s2, *t.body_rate_rad_s,
            t.lat_deg, t.lon_deg, t.alt_m, 0.0, 0.0, *t.vel_ned_m_s, deg_e7(t.lat_deg), deg_e7(t.lon_deg),
        )  # fmt: skip


# The streamed messages the peer builds, by id (GPS_GLOBAL_ORIGIN goes through _send_origin).
_STREAM_BUILDERS: dict[int, Callable[[AutopilotPeer, _Truth, int], mavlink2.MAVLink_message | None]] = {
    mavlink2.MAVLINK_MSG_ID_HEARTBEAT: AutopilotPeer._heartbeat,
    mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT: AutopilotPeer._gps_raw_int,
    mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME: AutopilotPeer._system_time,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE: AutopilotPeer._attitude,
    mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: AutopilotPeer._attitude_quaternion,
    mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE: AutopilotPeer._scaled_pressure,
    mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: AutopilotPeer._global_position_int,
    mavlink2.MAVLINK_MSG_ID_HOME_POSITION: AutopilotPeer._home_position,
    mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT: AutopilotPeer._ekf_status_report,
    mavlink2.MAVLINK_MSG_ID_SIMSTATE: AutopilotPeer._simstate,
    mavlink2.MAVLINK_MSG_ID_SIM_STATE: AutopilotPeer._sim_state,
}


def _quaternion(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX Euler angles as the (w, x, y, z) quaternion SIM_STATE carries."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def record_line(rec: Received) -> str:
    """One received message as a JSON line: ``{"t_ns": ..., "msg": "GPS_INPUT", fields...}``."""
    fields = {k: v for k, v in rec.msg.to_dict().items() if k != "mavpackettype"}
    out = {
        "t_ns": rec.t_ns,
        "msg": rec.type,
        "src_system": rec.msg.get_srcSystem(),
        "src_component": rec.msg.get_srcComponent(),
    }
    out.update({k: v for k, v in fields.items() if k not in out})
    return json.dumps(out, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else str(v))


@dataclass(slots=True)
class PeerRunOptions:
    """What ``pbvs-companion fc-peer`` runs."""

    listen: str
    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    profile: GnssProfile = field(default_factory=GnssProfile)
    signing_key: bytes | None = None
    origin: GeoOrigin | None = None
    home: GeoOrigin | None = None
    lat_deg: float = -35.363261
    lon_deg: float = 149.165230
    alt_m: float = 584.0
    duration_s: float | None = None
    record: Path | None = None


async def run_peer(opts: PeerRunOptions, ready: Callable[[AutopilotPeer], None] | None = None) -> AutopilotPeer:
    """Run a peer until cancelled or ``duration_s`` elapses; stream received messages as JSON lines."""
    record_file = opts.record.open("w", encoding="utf-8") if opts.record else None

    def on_message(rec: Received) -> None:
        if record_file is not None:
            record_file.write(record_line(rec) + "\n")
            record_file.flush()

    peer = AutopilotPeer(
        opts.listen,
        opts.autopilot,
        opts.profile,
        signing_key=opts.signing_key,
        origin=opts.origin,
        home=opts.home,
        on_message=on_message,
    )
    peer.set_truth(opts.lat_deg, opts.lon_deg, opts.alt_m)
    await peer.start()
    try:
        if ready is not None:
            ready(peer)
        if opts.duration_s is None:
            await asyncio.Event().wait()
        else:
            await asyncio.sleep(opts.duration_s)
    finally:
        await peer.stop()
        if record_file is not None:
            record_file.close()
    return peer
