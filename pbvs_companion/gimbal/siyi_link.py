"""The SIYI gimbal backend: the SIYI SDK codec (gimbal/siyi.py) over UDP or a serial port, under
:class:`~pbvs_companion.reconnect.ReconnectLogic` (docs/gimbals-siyi.md, docs/links.md).

Per session: ask the hardware id and firmware version, set the motion mode, ask for the attitude
stream (0x25) where the model has it and poll 0x0D until the stream is confirmed (or for good),
deliver :class:`~pbvs_companion.messages.GimbalAttitude` in the project's conventions, send rate
commands as saturated 0x07 scalars. A peer's garbage is counted and logged at a rate limit.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field

import serial_asyncio_fast

from pbvs_companion import clock
from pbvs_companion.config.gimbal import SiyiConfig
from pbvs_companion.errors import InputError, LinkError
from pbvs_companion.gimbal import siyi
from pbvs_companion.gimbal.backend import GimbalBackendHealth
from pbvs_companion.messages import AngleCommand, GimbalAttitude, RateCommand
from pbvs_companion.ratelog import ExceptionLog, ReasonLog
from pbvs_companion.reconnect import Backoff, LinkProtocol, LinkState, RateWindow, SupervisedLink

_LOG = logging.getLogger(__name__)

DEFAULT_UDP_PORT = 37260
DEFAULT_BAUD = 115200
# The SIYI protocol carries no sample time: an attitude is stamped at its arrival minus its time on
# the wire (serial: the frame's bytes at the baud rate; UDP on the gimbal's Ethernet: ~0) minus this
# assumed delay inside the gimbal between sampling and sending (not published by SIYI; a guess
# within the 0.1-deg resolution at the rates the servo commands).
GIMBAL_DELAY_NS = 1_000_000
MIN_POLL_RATE_HZ = 20.0
# Identification: ask again this often until the gimbal answers; after ID_GIVE_UP_S without a
# hardware id the link carries on with the conservative defaults of siyi.UNKNOWN_MODEL.
_ID_RETRY_S = 0.5
_ID_GIVE_UP_S = 2.0
_STREAM_RETRY_S = 1.0
_STREAM_ATTEMPTS = 3
# A SIYI gimbal keeps turning at the last 0x07 rate until told otherwise: without a new rate
# command for this long the link sends a stop.
COMMAND_TIMEOUT_S = 0.5
_MIN_REOPEN_S = 3.0
_OPEN_TIMEOUT_S = 5.0
_ATTITUDE_FRAME_LEN = siyi.HEADER_LEN + 12 + siyi.CRC_LEN
# The attitude's angles come in 0.1-deg steps; refined within them by the rates for at most this
# long between frames (a longer gap: the reported angle again).
ANGLE_STEP_DEG = 0.1
_REFINE_MAX_GAP_S = 0.2


def periodic_stamp(arrival_ns: int, last_ns: int | None, period_ns: int) -> int:
    """A periodic stream's sample time from its arrival: the arrival, or whole periods (1 % slack
    for the gimbal's clock) after the last sample's time when that is earlier. A frame the host
    read up to 3/4 of a period late is stamped when it was sent; none later than it arrived."""
    if last_ns is None or period_ns <= 0:
        return arrival_ns
    periods = max(1, (arrival_ns - last_ns + period_ns // 4) // period_ns)
    return min(arrival_ns, last_ns + periods * (period_ns + period_ns // 100))


@dataclass(frozen=True, slots=True)
class SiyiEndpoint:
    """``udp://host:port`` or ``serial:///dev/ttyX?baud=N`` (docs/gimbals-siyi.md)."""

    kind: str  # "udp" | "serial"
    host: str = ""
    port: int = DEFAULT_UDP_PORT
    path: str = ""
    baud: int = DEFAULT_BAUD


def parse_url(url: str) -> SiyiEndpoint:
    """The endpoint of ``url``; InputError naming what is wrong."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme == "udp":
        try:
            port = parts.port or DEFAULT_UDP_PORT
        except ValueError:
            raise InputError(f"gimbal.siyi.url {url!r}: the port is not a number in 0..65535") from None
        if not parts.hostname:
            raise InputError(f"gimbal.siyi.url {url!r}: no host (udp://192.168.144.25:37260)")
        return SiyiEndpoint("udp", host=parts.hostname, port=port)
    if parts.scheme == "serial":
        if not parts.path:
            raise InputError(f"gimbal.siyi.url {url!r}: no device (serial:///dev/ttyUSB0?baud=115200)")
        query = urllib.parse.parse_qs(parts.query)
        unknown = sorted(set(query) - {"baud"})
        if unknown:
            raise InputError(f"gimbal.siyi.url {url!r}: unknown option {unknown[0]!r} (only baud=N)")
        try:
            baud = int(query.get("baud", [str(DEFAULT_BAUD)])[-1])
        except ValueError:
            raise InputError(f"gimbal.siyi.url {url!r}: baud is not a number") from None
        if not 1200 <= baud <= 4_000_000:
            raise InputError(f"gimbal.siyi.url {url!r}: baud {baud} outside 1200..4000000")
        return SiyiEndpoint("serial", path=parts.path, baud=baud)
    raise InputError(f"gimbal.siyi.url {url!r}: expected udp://host:port or serial:///dev/ttyX?baud=N")


@dataclass(frozen=True, slots=True)
class SiyiHealth(GimbalBackendHealth):
    """A snapshot of the SIYI link; ``last_attitude_age_s`` is inf before the first attitude."""

    model: str | None  # None until identified; "unknown" for a hardware id not in the table
    hardware_id: str | None
    firmware: str | None  # "camera 0.3.1, gimbal 0.2.8"
    attitude_source: str | None  # "stream", "poll", or None before the first attitude
    max_rate_deg_s: float
    rx_rate_hz: float
    attitude_rate_hz: float
    last_attitude_age_s: float
    counters: siyi.SiyiCounters
    tx_frames: int
    tx_dropped: int
    rate_commands_saturated: int
    command_timeouts: int
    unexpected_frames: int


@dataclass(slots=True)
class _Session:
    """What one connection has learnt of the gimbal; reset when it goes silent."""

    opened_ns: int
    counts_at_open: tuple[int, int, int] = (0, 0, 0)  # frames_ok, crc_errors, garbage_bytes
    hardware_id: siyi.HardwareId | None = None
    model: siyi.SiyiModel | None = None
    id_requests: int = 0
    next_id_ns: int = 0
    mode_sent: bool = False
    stream: str = "off"  # off | requested | on | refused
    stream_attempts: int = 0
    next_stream_ns: int = 0
    next_poll_ns: int = 0


@dataclass(slots=True)
class _Stats:
    tx_frames: int = 0
    tx_dropped: int = 0
    saturated: int = 0
    command_timeouts: int = 0
    unexpected: int = 0
    closed_counters: siyi.SiyiCounters = field(default_factory=siyi.SiyiCounters)


class SiyiGimbal(SupervisedLink):
    """A SIYI gimbal as a :class:`~pbvs_companion.gimbal.backend.GimbalBackend`."""

    def __init__(
        self,
        config: SiyiConfig,
        *,
        on_message: Callable[[GimbalAttitude], None] | None = None,
        clock_ns: Callable[[], int] = clock.monotonic_ns,
    ) -> None:
        self.config = config
        self.endpoint = parse_url(config.url)
        self._on_message = on_message
        self._clock_ns = clock_ns
        self._supervise(
            "siyi-gimbal", _LOG, Backoff(config.reconnect_backoff_min_s, config.reconnect_backoff_max_s), clock_ns
        )
        self._protocol: LinkProtocol | None = None
        self._transport: asyncio.BaseTransport | None = None
        self._decoder = siyi.Decoder()
        self._encoder = siyi.Encoder()
        self._session: _Session | None = None
        self._stats = _Stats()
        self._bad_log = ReasonLog(_LOG, "siyi gimbal: bad frame(s)")
        self._error_log = ExceptionLog(_LOG)
        self._rx_rate = RateWindow()
        self._attitude_rate = RateWindow()
        self._last_rx_ns: int | None = None
        self._last_attitude_ns: int | None = None
        self._last_t_ns: int | None = None
        self._last_command_ns: int | None = None  # a non-zero rate is running since then
        self._rounding = [0.0, 0.0]  # (yaw, pitch) 0x07 scalar rounding carried to the next command
        self._refined_deg: tuple[float, float, float] | None = None
        self._refined_t_ns: int | None = None
        self._refined_rates_deg_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._model: siyi.SiyiModel | None = None
        self._hardware_id: str | None = None
        self._firmware: siyi.FirmwareVersion | None = None
        self._attitude_source: str | None = None
        wire_ns = 0 if self.endpoint.kind == "udp" else _ATTITUDE_FRAME_LEN * 10 * 1_000_000_000 // self.endpoint.baud
        self._latency_ns = GIMBAL_DELAY_NS + wire_ns

    # --- lifecycle (start, stop, state, wait_for_state: SupervisedLink) ---------------------
    @property
    def model(self) -> siyi.SiyiModel | None:
        return self._model

    @property
    def max_rate_deg_s(self) -> float:
        if self.config.max_rate_deg_s is not None:
            return self.config.max_rate_deg_s
        return (self._model or siyi.UNKNOWN_MODEL).max_rate_deg_s

    # --- the session ReconnectLogic drives -------------------------------------------------
    async def _open_session(self) -> None:
        loop = asyncio.get_running_loop()
        ep = self.endpoint
        protocol = LinkProtocol(self._on_data)
        self._decoder.reset()
        try:
            async with asyncio.timeout(_OPEN_TIMEOUT_S):
                if ep.kind == "udp":
                    transport, _ = await loop.create_datagram_endpoint(lambda: protocol, remote_addr=(ep.host, ep.port))
                else:
                    transport, _ = await serial_asyncio_fast.create_serial_connection(
                        loop, lambda: protocol, ep.path, baudrate=ep.baud
                    )
        except Exception as exc:
            raise LinkError(f"{self.config.url}: {exc}") from exc
        self._transport, self._protocol = transport, protocol
        self._session = self._new_session(self._clock_ns())
        self._link.set_state(LinkState.WAITING)

    async def _serve_session(self) -> None:
        protocol = self._protocol
        assert protocol is not None
        # Half the poll period: a late tick delays a poll by less than a period, never drops it.
        tick_s = min(0.05, 0.5 / max(self.config.attitude_rate_hz, MIN_POLL_RATE_HZ))
        while True:
            done, _ = await asyncio.wait({protocol.lost}, timeout=tick_s)
            if done:
                exc = protocol.lost.result()
                self._link.note_error(f"connection lost: {exc}" if exc else "connection closed")
                return
            now = self._clock_ns()
            self._bad_log.flush(now)
            if not self._watch(now):
                return
            assert self._session is not None
            self._drive(self._session, now)

    def _watch(self, now: int) -> bool:
        """The link state from the attitude's age; False when the transport should be reopened."""
        session = self._session
        assert session is not None
        timeout_ns = int(self.config.link_timeout_s * 1e9)
        reopen_ns = int(max(_MIN_REOPEN_S, 3.0 * self.config.link_timeout_s) * 1e9)
        last_att = self._last_attitude_ns
        fresh = last_att is not None and last_att >= session.opened_ns
        if fresh and now - last_att > timeout_ns and self._link.state is LinkState.UP:  # type: ignore[operator]
            self._link.set_state(LinkState.STALE)
            self._link.note_error(f"no attitude for {self.config.link_timeout_s:g} s; identifying again")
            # A restarted (or another) gimbal forgot the stream and may be another model.
            self._session = session = self._new_session(now)
            fresh = False
        if not fresh and now - session.opened_ns > timeout_ns:
            self._link.note_error(self._silence_reason(session))
        heard = self._last_rx_ns if self._last_rx_ns is not None and self._last_rx_ns >= session.opened_ns else None
        if now - (heard if heard is not None else session.opened_ns) > reopen_ns:
            bad = self._decoder.counters.bad_frames
            detail = f" ({bad} bad frames this session)" if bad else ""
            self._link.note_error(f"no valid frame for {reopen_ns / 1e9:g} s{detail}; reopening")
            return False
        return True

    def _new_session(self, now: int) -> _Session:
        c = self._decoder.counters
        return _Session(opened_ns=now, counts_at_open=(c.frames_ok, c.crc_errors, c.garbage_bytes))

    def _silence_reason(self, session: _Session) -> str:
        c = self._decoder.counters
        ok0, crc0, garbage0 = session.counts_at_open
        ok, crc, garbage = c.frames_ok - ok0, c.crc_errors - crc0, c.garbage_bytes - garbage0
        if ok == 0 and crc == 0 and garbage == 0:
            return f"no answer from {self.config.url}"
        if ok == 0:
            return f"no valid frame from {self.config.url}: {crc} CRC errors, {garbage} garbage bytes"
        return f"no attitude reply from {self.config.url} (other frames arrive)"

    def _drive(self, session: _Session, now: int) -> None:
        """Identification, motion mode, stream request, polling and the command watchdog."""
        if session.hardware_id is None and now >= session.next_id_ns:
            session.id_requests += 1
            session.next_id_ns = now + int(_ID_RETRY_S * 1e9)
            self._write(siyi.RequestHardwareId())
            if self._firmware is None or session.id_requests == 1:
                self._write(siyi.RequestFirmwareVersion())
            if session.model is None and now - session.opened_ns >= int(_ID_GIVE_UP_S * 1e9):
                self._link.note_error(
                    f"no hardware id reply in {_ID_GIVE_UP_S:g} s; conservative defaults "
                    f"({siyi.UNKNOWN_MODEL.max_rate_deg_s:g} deg/s at 100, polled attitude)"
                )
                self._identified(session, siyi.UNKNOWN_MODEL)
        model = session.model
        wants_stream = model is not None and model.attitude_stream and session.stream in ("off", "requested")
        if wants_stream and now >= session.next_stream_ns:
            if session.stream_attempts >= _STREAM_ATTEMPTS:
                session.stream = "refused"
                self._link.note_error("the gimbal did not ack the attitude stream (0x25); polling 0x0D")
            else:
                session.stream_attempts += 1
                session.stream = "requested"
                session.next_stream_ns = now + int(_STREAM_RETRY_S * 1e9)
                code = siyi.stream_code_for(self.config.attitude_rate_hz)
                self._write(siyi.RequestStream(siyi.StreamType.ATTITUDE, code))
        if session.stream != "on" and now >= session.next_poll_ns:
            period_ns = int(1e9 / max(self.config.attitude_rate_hz, MIN_POLL_RATE_HZ))
            session.next_poll_ns = max(session.next_poll_ns + period_ns, now)
            self._write(siyi.RequestAttitude())
        started = self._last_command_ns
        if started is not None and now - started > int(COMMAND_TIMEOUT_S * 1e9):
            self._last_command_ns = None
            self._stats.command_timeouts += 1
            self._write(siyi.Rotate(0, 0))

    def _identified(self, session: _Session, model: siyi.SiyiModel) -> None:
        session.model = model
        self._model = model
        if not session.mode_sent:
            session.mode_sent = True
            func = siyi.PhotoFunction.LOCK_MODE if self.config.motion_mode == "lock" else siyi.PhotoFunction.FOLLOW_MODE
            self._write(siyi.SetPhotoFunction(func))

    async def _close_session(self) -> None:
        transport, self._transport = self._transport, None
        protocol, self._protocol = self._protocol, None
        self._stats.closed_counters = self._stats.closed_counters + self._decoder.counters
        self._decoder = siyi.Decoder()
        self._session = None
        if transport is None or protocol is None:
            return
        if not transport.is_closing():
            with contextlib.suppress(Exception):
                # Never leave the gimbal turning at the last commanded rate.
                self._send_on(transport, self._encoder.encode(siyi.Rotate(0, 0)))
            transport.abort()  # type: ignore[attr-defined]
        self._last_command_ns = None
        await protocol.wait_lost()

    # --- receive ---------------------------------------------------------------------------
    def _on_data(self, data: bytes) -> None:
        now = self._clock_ns()
        for event in self._decoder.feed(data):
            if isinstance(event, siyi.BadFrame):
                self._bad_log.add(event.reason.value, now)
                continue
            self._last_rx_ns = now
            self._rx_rate.note(now)
            if isinstance(event, siyi.Attitude):
                self._on_attitude(event, now)
            elif isinstance(event, siyi.HardwareId):
                self._on_hardware_id(event)
            elif isinstance(event, siyi.FirmwareVersion):
                self._firmware = event
            elif isinstance(event, siyi.StreamAck):
                session = self._session
                if session is not None and event.data_type == siyi.StreamType.ATTITUDE:
                    session.stream = "on"
            elif not isinstance(event, siyi.RotateAck):
                # A request coming back (a looped-back port, another host) is no telemetry.
                self._stats.unexpected += 1
                self._bad_log.add("unexpected_request", now)

    def _on_hardware_id(self, event: siyi.HardwareId) -> None:
        session = self._session
        if session is None:
            return
        self._hardware_id = event.raw.rstrip(b"\x00").decode("ascii", "replace")
        first = session.hardware_id is None
        session.hardware_id = event
        if not first:
            return
        model = siyi.model_for(event)
        if model is None:
            self._link.note_error(
                f"hardware id {self._hardware_id!r} is not a SIYI model in the table; conservative defaults "
                f"({siyi.UNKNOWN_MODEL.max_rate_deg_s:g} deg/s at 100, polled attitude, no vehicle attitude)"
            )
            model = siyi.UNKNOWN_MODEL
        elif session.model is None or session.model is siyi.UNKNOWN_MODEL:
            _LOG.info("siyi gimbal: %s (hardware id %s)", model.name, self._hardware_id)
        session.model = None  # a late answer replaces the give-up defaults
        self._identified(session, model)

    def _on_attitude(self, event: siyi.Attitude, now: int) -> None:
        t_ns = now - self._latency_ns
        session = self._session
        if session is not None and session.stream == "on":
            period_ns = round(1e9 / siyi.STREAM_RATES_HZ[siyi.stream_code_for(self.config.attitude_rate_hz)])
            t_ns = periodic_stamp(t_ns, self._last_t_ns, period_ns)
        if self._last_t_ns is not None and t_ns <= self._last_t_ns:
            t_ns = self._last_t_ns + 1
        self._last_t_ns = t_ns
        self._last_attitude_ns = now
        self._attitude_rate.note(now)
        self._attitude_source = "stream" if session is not None and session.stream == "on" else "poll"
        if self._link.state in (LinkState.WAITING, LinkState.STALE):
            self._link.set_state(LinkState.UP)
        yaw_deg, pitch_deg, roll_deg = self._refined(event, t_ns)
        # SIYI: yaw positive to the left of the nose (ArduPilot negates it), pitch positive up,
        # roll positive right side down; pitch and roll from the horizon, yaw from the vehicle.
        msg = GimbalAttitude(
            t_ns=t_ns,
            roll_rad=math.radians(roll_deg),
            pitch_rad=math.radians(pitch_deg),
            yaw_rad=-math.radians(yaw_deg),
            tilt_frame="horizon",
            yaw_frame="vehicle",
            yaw_rate_rad_s=-math.radians(event.yaw_rate_deg_s),
            pitch_rate_rad_s=math.radians(event.pitch_rate_deg_s),
        )
        if self._on_message is not None:
            try:
                self._on_message(msg)
            except Exception as exc:
                self._error_log.exception("siyi gimbal: on_message callback", exc, now)

    def _refined(self, event: siyi.Attitude, t_ns: int) -> tuple[float, float, float]:
        """(yaw, pitch, roll) in SIYI's degrees, within the 0.1-deg step each was rounded to: the last
        ones moved on by the reported rates, kept inside the step. Rounded, a still gimbal's angle
        jumps a whole step (3 px at the simulator's focal length) when it drifts across a step's
        edge, and the servo's derivative turned each jump into a 2-4 deg/s kick.

        The turn between two frames is the mean of their two rates times the time between them
        (exact for a rate that changes evenly): the newer rate alone overstates the turn by half
        the rate's change while the gimbal speeds up or brakes, as it does when the servo brings
        the landmark back, and then the clamp to the step holds the angle at a step's edge."""
        reported = (event.yaw_deg, event.pitch_deg, event.roll_deg)
        rates = (event.yaw_rate_deg_s, event.pitch_rate_deg_s, event.roll_rate_deg_s)
        last, last_t_ns, last_rates = self._refined_deg, self._refined_t_ns, self._refined_rates_deg_s
        self._refined_t_ns = t_ns
        self._refined_rates_deg_s = rates
        dt_s = 0.0 if last_t_ns is None else (t_ns - last_t_ns) * 1e-9
        if last is None or not 0.0 < dt_s <= _REFINE_MAX_GAP_S:
            self._refined_deg = reported
            return reported
        half = ANGLE_STEP_DEG / 2
        refined = tuple(
            min(max(prev + 0.5 * (rate_before + rate) * dt_s, angle - half), angle + half)
            for prev, rate_before, rate, angle in zip(last, last_rates, rates, reported, strict=True)
        )
        self._refined_deg = (refined[0], refined[1], refined[2])
        return self._refined_deg

    # --- transmit --------------------------------------------------------------------------
    def send(self, command: RateCommand | AngleCommand) -> bool:
        """Send a rate command as 0x07 (yaw, pitch; SIYI has no roll rate); False (counted) when
        the transport is not open or the command is an angle (not supported). Never raises."""
        if not isinstance(command, RateCommand):
            self._stats.tx_dropped += 1
            return False
        max_rate = self.max_rate_deg_s
        rates = (math.degrees(command.yaw_rate_rad_s), math.degrees(command.pitch_rate_rad_s))
        # SIYI's 0x07 yaw is positive to the right (as ArduPilot sends it), pitch positive up:
        # the project's joint signs.
        yaw, pitch = (self._dithered(axis, r, max_rate) for axis, r in enumerate(rates))
        if any(abs(r) > max_rate for r in rates if math.isfinite(r)) or not all(map(math.isfinite, rates)):
            self._stats.saturated += 1
        if not self._write(siyi.Rotate(yaw, pitch)):
            return False
        self._last_command_ns = self._clock_ns() if (yaw or pitch) else None
        return True

    def _dithered(self, axis: int, rate_deg_s: float, max_rate_deg_s: float) -> int:
        """The 0x07 scalar for ``rate_deg_s`` with the last command's rounding carried into it, so
        the scalars' mean is the rate asked (one step is 1.8 deg/s at 180 deg/s: 3 px/s at the
        simulator's focal length); a stop, a saturated or an invalid rate starts afresh."""
        scalar = siyi.rate_to_scalar(rate_deg_s, max_rate_deg_s)
        if rate_deg_s == 0.0 or abs(scalar) == siyi.ROTATION_LIMIT or not math.isfinite(rate_deg_s * max_rate_deg_s):
            self._rounding[axis] = 0.0
            return scalar
        scaled = rate_deg_s / max_rate_deg_s * siyi.ROTATION_LIMIT + self._rounding[axis]
        scalar = siyi.rate_to_scalar(scaled / siyi.ROTATION_LIMIT * max_rate_deg_s, max_rate_deg_s)
        self._rounding[axis] = 0.0 if abs(scalar) == siyi.ROTATION_LIMIT else scaled - scalar
        return scalar

    def send_vehicle_attitude(
        self,
        time_boot_ms: int,
        roll_rad: float,
        pitch_rad: float,
        yaw_rad: float,
        rates_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> bool:
        """Forward the FC's attitude (0x22) where the config asks and the model accepts it."""
        model = self._model
        if not self.config.send_vehicle_attitude or model is None or not model.vehicle_attitude:
            return False
        values = (roll_rad, pitch_rad, yaw_rad, *rates_rad_s)
        if not all(map(math.isfinite, values)):
            self._stats.tx_dropped += 1
            return False
        return self._write(siyi.VehicleAttitude(time_boot_ms & 0xFFFFFFFF, *values))

    def _write(self, message: siyi.Message) -> bool:
        transport = self._transport
        if transport is None or transport.is_closing():
            self._stats.tx_dropped += 1
            return False
        try:
            self._send_on(transport, self._encoder.encode(message))
        except OSError as exc:
            self._stats.tx_dropped += 1
            self._link.note_error(f"write: {exc}")
            return False
        self._stats.tx_frames += 1
        return True

    def _send_on(self, transport: asyncio.BaseTransport, data: bytes) -> None:
        if self.endpoint.kind == "udp":
            transport.sendto(data)  # type: ignore[attr-defined]
        else:
            transport.write(data)  # type: ignore[attr-defined]
            clock.note_pty_write()

    # --- health ----------------------------------------------------------------------------
    def health(self) -> SiyiHealth:
        now = self._clock_ns()
        fw = self._firmware
        firmware = None
        if fw is not None:
            firmware = f"camera {'.'.join(map(str, fw.camera))}, gimbal {'.'.join(map(str, fw.gimbal))}"
            if fw.zoom is not None:
                firmware += f", zoom {'.'.join(map(str, fw.zoom))}"
        last = self._last_attitude_ns
        counters = self._stats.closed_counters + self._decoder.counters
        return SiyiHealth(
            **self._link.link_fields(),
            url=self.config.url,
            crc_errors=counters.crc_errors,
            bad_frames=counters.bad_frames,
            refused=(),
            model=None if self._model is None else self._model.name,
            hardware_id=self._hardware_id,
            firmware=firmware,
            attitude_source=self._attitude_source,
            max_rate_deg_s=self.max_rate_deg_s,
            rx_rate_hz=self._rx_rate.rate_hz(now),
            attitude_rate_hz=self._attitude_rate.rate_hz(now),
            last_attitude_age_s=math.inf if last is None else (now - last) * 1e-9,
            counters=counters,
            tx_frames=self._stats.tx_frames,
            tx_dropped=self._stats.tx_dropped,
            rate_commands_saturated=self._stats.saturated,
            command_timeouts=self._stats.command_timeouts,
            unexpected_frames=self._stats.unexpected,
        )
