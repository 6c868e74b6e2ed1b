"""The flight-controller link: MAVLink 2 over an asyncio transport, decoding, GNSS monitoring.

Tasks ``fc-link`` (heartbeat, reconnect, retries, GNSS timeout) and ``fc-output``
(:class:`~pbvs_companion.fc.output.FcOutput` at ``output.rate_hz``). Messages are stamped with
their host arrival time and dispatched by type (:meth:`FcLink._message_handlers`); see
docs/flight-controller.md.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import enum
import logging
import math
from collections.abc import Callable, Collection
from dataclasses import asdict, dataclass
from typing import Any

from pbvs_companion import clock
from pbvs_companion.clock import NS_PER_S
from pbvs_companion.clocksync import ClockSync
from pbvs_companion.config.fc import FcConfig
from pbvs_companion.fc import encoders as enc
from pbvs_companion.fc.announce import EventText, PacedTexts
from pbvs_companion.fc.codec import MavCodec, load_signing_key, mavlink2, signing_timestamp
from pbvs_companion.fc.gnss_state import HandoverState
from pbvs_companion.fc.gpstime import FcClock
from pbvs_companion.fc.inbound import InboundValidator
from pbvs_companion.fc.integrity import IntegrityGuard
from pbvs_companion.fc.monitor import GnssMonitor, GnssTransition, HeldShadow, ShadowStats
from pbvs_companion.fc.output import Budget, CommandRetries, FcOutput
from pbvs_companion.fc.transport import ByteTransport, parse_endpoint
from pbvs_companion.messages import BaroSample, GnssReport, PositionEstimate, VehicleAttitude, VehicleQuaternion
from pbvs_companion.ratelog import ExceptionLog, ReasonLog
from pbvs_companion.reconnect import Backoff, LinkHealth, LinkState, ReconnectLogic, cancel_and_await

log = logging.getLogger("pbvs_companion.fc")

HEARTBEAT_PERIOD_NS = NS_PER_S
_GNSS_TIMEOUT_NEEDS_FC_HEARD_WITHIN_NS = 1_500_000_000
TICK_S = 0.05
_RECONNECT_BACKOFF_MIN_S = 0.25
STREAM_CHECK_NS = 5 * NS_PER_S
UINT16_MAX = 0xFFFF
UINT32_MAX = 0xFFFFFFFF
# The journal gets the FC's STATUSTEXT at this rate at most; TIMESYNC requests are answered so often.
STATUSTEXT_PER_S = 10.0
# Engage/release STATUSTEXT no closer than this (a jammer switched on and off must not flood the GCS).
TRANSITION_TEXT_GAP_NS = 2 * NS_PER_S
NO_PBVS_FIX_SUFFIX = "; no PBVS fix yet"
TIMESYNC_REPLIES_PER_S = 20.0

MessageObserver = Callable[[Any, int], None]
"""Called with ``(msg, t_ns)`` for every decoded message from the locked autopilot system."""

# Heartbeat types that are never the autopilot we should lock onto.
_NOT_AUTOPILOT_TYPES = frozenset(
    {
        mavlink2.MAV_TYPE_GCS,
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_TYPE_GIMBAL,
        mavlink2.MAV_TYPE_ADSB,
        mavlink2.MAV_TYPE_CAMERA,
    }
)


class Autopilot(enum.Enum):
    UNKNOWN = "unknown"
    ARDUPILOT = "ardupilot"
    PX4 = "px4"
    OTHER = "other"


def _is_autopilot(heartbeat: Any) -> bool:
    return heartbeat.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and heartbeat.type not in _NOT_AUTOPILOT_TYPES


def autopilot_from_heartbeat(autopilot_field: int) -> Autopilot:
    if autopilot_field == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return Autopilot.ARDUPILOT
    if autopilot_field == mavlink2.MAV_AUTOPILOT_PX4:
        return Autopilot.PX4
    return Autopilot.OTHER


def gnss_report_from_gps_raw_int(msg: mavlink2.MAVLink_gps_raw_int_message, t_ns: int) -> GnssReport:
    """GnssReport from GPS_RAW_INT: HDOP = eph/100, h_acc mm -> m; unknown (UINT16_MAX, 0) -> NaN."""
    eph = msg.eph
    h_acc = getattr(msg, "h_acc", 0)
    sats = msg.satellites_visible
    return GnssReport(
        t_ns=t_ns,
        fix_type=msg.fix_type,
        hdop=math.nan if eph == UINT16_MAX else eph / 100.0,
        # h_acc is a MAVLink 2 extension; 0 means "not filled", never a perfect fix.
        h_acc_m=math.nan if h_acc in (0, UINT32_MAX) else h_acc / 1000.0,
        satellites=-1 if sats == 255 else sats,
        lat_deg=msg.lat * 1e-7,
        lon_deg=msg.lon * 1e-7,
        alt_m=msg.alt / 1000.0,
    )


@dataclass(frozen=True, slots=True)
class FcHealth(LinkHealth):
    """A snapshot of the link for the status file and logs."""

    autopilot: str
    target_system: int
    engaged: bool
    handover: str
    heartbeat_age_s: float
    rx_age_s: float
    # The codec's counters (fc.codec.CodecCounters), by their names.
    rx_messages: int
    rx_bad_events: int
    rx_bad_bytes: int
    rx_signature_rejected: int
    rx_ignored: int
    tx_messages: int
    tx_errors: int
    tx_suppressed_stale: int
    outputs_sent: int
    handler_errors: int
    origin_known: bool
    fc_time_valid: bool
    ekf_flags: int
    # Messages from the autopilot refused at the boundary (fc/inbound.py), by reason.
    rx_refused: tuple[tuple[str, int], ...] = ()
    rx_foreign_datagrams: int = 0
    gnss_passthrough: bool = False
    passthrough_sent: int = 0
    # Why no PBVS fix goes to the FC now ("" while one does), e.g. the newest fix is too old.
    output_held: str = ""


@dataclass(frozen=True, slots=True)
class _EkfPosition:
    t_ns: int
    lat_deg: float
    lon_deg: float


def _geo_origin(msg: Any) -> enc.GeoOrigin:
    """HOME_POSITION's or GPS_GLOBAL_ORIGIN's position (degE7, mm)."""
    return enc.GeoOrigin(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude / 1000.0)


class FcLink:
    """The daemon's MAVLink side. ``start()``/``stop()``; ``submit()`` position estimates."""

    def __init__(
        self,
        config: FcConfig,
        *,
        on_gnss: Callable[[GnssReport], None] | None = None,
        on_attitude: Callable[[VehicleAttitude], None] | None = None,
        on_transition: Callable[[GnssTransition], None] | None = None,
        on_output: Callable[[PositionEstimate, int], None] | None = None,
        on_vehicle_sample: Callable[[VehicleQuaternion | BaroSample], None] | None = None,
        signing_key: bytes | None = None,
        max_fix_age_s: float | None = None,
        pbvs_error_correlation_s: float | None = None,
        clock_ns: Callable[[], int] = clock.monotonic_ns,
        wall_clock_ns: Callable[[], int] = clock.wall_ns,
    ) -> None:
        """``max_fix_age_s`` (``estimation.filter.max_fix_age_s``): no PBVS fix older than it is sent;
        ``pbvs_error_correlation_s`` (``estimation.filter.error_correlation_s``): the integrity test's
        count of independent PBVS positions (fc/integrity.py).

        With ``on_vehicle_sample`` the link also asks for ATTITUDE_QUATERNION and SCALED_PRESSURE
        (the ``joints_fc`` attitude and the FC's barometer) and hands them on, stamped on the host
        clock through :attr:`boot_clock`.
        """
        self.config = config
        self.endpoint = parse_endpoint(config.endpoint)
        self._on_gnss = on_gnss
        self._on_attitude = on_attitude
        self._on_transition = on_transition
        self._signing_key = signing_key
        self._clock = clock_ns
        self._wall_clock = wall_clock_ns
        self.codec = MavCodec(config.source_system, config.source_component)
        self.monitor = GnssMonitor(config.gnss)
        self.shadow = ShadowStats()
        # GNSS integrity (docs/integrity.md): GPS1 (GPS_RAW_INT) and, where the FC sends it, GPS2 (GPS2_RAW).
        self.integrity = IntegrityGuard(config.gnss, pbvs_error_correlation_s)
        self.integrity2 = IntegrityGuard(config.gnss, pbvs_error_correlation_s)
        self._shadow_held = HeldShadow(self.shadow)  # the integrity test can take comparisons back
        self._event_texts = PacedTexts(TRANSITION_TEXT_GAP_NS)
        self.fc_clock = FcClock()
        # time_boot_ms -> host ns: one least-delay fit for every stream the FC stamps so (the
        # MAVLink gimbal backend's attitude status too).
        self.boot_clock = ClockSync()
        self._on_vehicle_sample = on_vehicle_sample
        self.compass_variance = 0.0
        self._link = ReconnectLogic(
            "fc-link",
            log,
            Backoff(_RECONNECT_BACKOFF_MIN_S, max(_RECONNECT_BACKOFF_MIN_S, config.reconnect_backoff_max_s)),
            open=self._open,
            serve=self._serve,
            close=self._close,
            clock_ns=clock_ns,
        )
        self.autopilot = Autopilot.UNKNOWN
        self.target_system = config.target_system
        self.target_component = 1
        self.gnss: GnssReport | None = None
        self.attitude: VehicleAttitude | None = None
        self.home: enc.GeoOrigin | None = None
        self.origin: enc.GeoOrigin | None = None
        self.ekf_flags = 0
        self.fc_armed = False  # the autopilot HEARTBEAT's MAV_MODE_FLAG_SAFETY_ARMED
        # The newest engage/release transitions only: a daemon runs for months.
        self.transitions: collections.deque[GnssTransition] = collections.deque(maxlen=256)
        self._ekf_pos: _EkfPosition | None = None
        self.gps_raw: Any = None  # the newest GPS_RAW_INT that carried a new sample
        self._transport: ByteTransport | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._last_hb_rx_ns: int | None = None
        self._last_rx_ns: int | None = None  # any valid frame from the locked autopilot: liveness
        self._observers: list[MessageObserver] = []
        self._delegated_acks: set[int] = set()  # commands whose refusals a handler reports (add_handler)
        self._last_rx_by_type: dict[str, int] = {}
        self.retries = CommandRetries(self.send, clock_ns)
        self._origin_sent = False
        self._rx_ignored = 0
        self._tx_messages = 0
        self._tx_errors = 0
        self._handler_errors = 0
        self._lost_event = asyncio.Event()
        self.inbound = InboundValidator()
        self._refused: collections.Counter[str] = collections.Counter()
        self._refused_log = ReasonLog(log, "FC messages refused")
        self._error_log = ExceptionLog(log)
        self._statustext_budget = Budget(STATUSTEXT_PER_S)
        self._timesync_budget = Budget(TIMESYNC_REPLIES_PER_S)
        self.output = FcOutput(self, on_output=on_output, max_fix_age_s=max_fix_age_s)
        self._handlers = self._message_handlers()
        # The operator's side (fc/telemetry.py, fc/commands.py): the HEARTBEAT's system_status, and
        # the handler of COMMAND_LONG/COMMAND_INT from any system (True: it was the handler's).
        self.system_status = mavlink2.MAV_STATE_ACTIVE
        self.command_handler: Callable[[Any, int], bool] | None = None

    # ----------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        """Load the signing key (ConfigError if unreadable) and start the link and output tasks.

        RuntimeError if already started, as for every link (reconnect.py)."""
        if self._link.started:
            raise RuntimeError("fc-link already started")
        if self._signing_key is None and self.config.signing_key_file is not None:
            self._signing_key = load_signing_key(self.config.signing_key_file)
        if self._signing_key is not None:
            self.codec.enable_signing(
                self._signing_key, self.config.signing_link_id, signing_timestamp(self._wall_clock())
            )
        await self._link.start()
        assert self._link.task is not None
        self._tasks = [self._link.task, asyncio.create_task(self._output_loop(), name="fc-output")]

    async def stop(self) -> None:
        """Stop both tasks and close the transport; idempotent."""
        output = self._tasks[1:]
        self._tasks = []
        await cancel_and_await(output)
        await self._link.stop()

    @property
    def started(self) -> bool:
        return self._link.started

    @property
    def state(self) -> LinkState:
        return self._link.state

    @state.setter
    def state(self, state: LinkState) -> None:
        # Every transition goes through the supervisor, which logs it.
        self._link.set_state(state)

    # ----------------------------------------------------------------- public API
    def submit(self, estimate: PositionEstimate) -> None:
        """Hand the newest position estimate to the output scheduler (never blocks)."""
        self.output.estimate = estimate
        self.integrity.remember(estimate)
        self.integrity2.remember(estimate)

    def on_message(self, observer: MessageObserver) -> Callable[[], None]:
        """Call ``observer(msg, t_ns)`` for each decoded message from the locked autopilot; returns its remover.

        Observers run in the event loop after the link has handled the message (a HEARTBEAT that
        locks the autopilot is seen too); an observer's exception is logged and counted in
        ``handler_errors``, never raised into the link.
        """
        self._observers.append(observer)

        def remove() -> None:
            with contextlib.suppress(ValueError):
                self._observers.remove(observer)

        return remove

    def add_handler(
        self, types: Collection[str], handler: MessageObserver, *, acks_for: Collection[int] = ()
    ) -> Callable[[], None]:
        """Call ``handler(msg, t_ns)`` for each message of ``types`` from the locked autopilot's
        system (any component: a MAVLink gimbal is one) and each COMMAND_ACK of a command in
        ``acks_for``; returns its remover. The link no longer warns of those commands' refusals:
        the handler that sent them reports them. For a component sharing this connection (the
        MAVLink gimbal backend), which sends through :meth:`send`.
        """
        wanted, commands = frozenset(types), frozenset(acks_for)

        def observer(msg: Any, t_ns: int) -> None:
            mtype = msg.get_type()
            if mtype in wanted or (mtype == "COMMAND_ACK" and msg.command in commands):
                handler(msg, t_ns)

        self._delegated_acks.update(commands)
        return self.on_message(observer)

    @property
    def engaged(self) -> bool:
        return self.monitor.engaged

    def health(self) -> FcHealth:
        now = self._clock()
        return FcHealth(
            **self._link.link_fields(),
            autopilot=self.autopilot.value,
            target_system=self.target_system,
            engaged=self.monitor.engaged,
            handover=self.output.handover.state.value,
            heartbeat_age_s=math.nan if self._last_hb_rx_ns is None else (now - self._last_hb_rx_ns) / NS_PER_S,
            rx_age_s=math.nan if self._last_rx_ns is None else (now - self._last_rx_ns) / NS_PER_S,
            **asdict(self.codec.counters),
            rx_ignored=self._rx_ignored,
            tx_messages=self._tx_messages,
            tx_errors=self._tx_errors + (self._transport.tx_errors if self._transport else 0),
            tx_suppressed_stale=self.output.tx_suppressed_stale,
            outputs_sent=self.output.outputs_sent,
            handler_errors=self._handler_errors,
            origin_known=self.origin is not None,
            fc_time_valid=self.fc_clock.valid,
            ekf_flags=self.ekf_flags,
            rx_refused=tuple(sorted(self._refused.items())),
            rx_foreign_datagrams=self._transport.rx_foreign if self._transport else 0,
            gnss_passthrough=self.output.passthrough,
            passthrough_sent=self.output.passthrough_sent,
            output_held=self.output.held,
        )

    def send(self, msg: object) -> bool:
        """Encode and send one message now; False if the transport is down."""
        transport = self._transport
        if transport is None:
            self._tx_errors += 1
            return False
        ok = transport.write(self.codec.encode(msg))  # type: ignore[arg-type]
        if ok:
            self._tx_messages += 1
        return ok

    def send_statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_NOTICE) -> None:
        self.send(mavlink2.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0))

    def send_command_long(self, command: int, *params: float, retry_key: object | None = None) -> None:
        """COMMAND_LONG to the FC, resent up to 3 times until its COMMAND_ACK arrives."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        msg = mavlink2.MAVLink_command_long_message(self.target_system, self.target_component, command, 0, *p)
        self.retries.send(retry_key if retry_key is not None else ("cmd", command), msg)

    # ----------------------------------------------------------------- internals
    def _retry_pending(self, now: int) -> None:
        self.retries.tick(now)

    def _stream_table(self) -> list[tuple[str, int, float]]:
        s = self.config.streams
        table = [
            ("GPS_RAW_INT", mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT, s.gps_raw_int_hz),
            ("SYSTEM_TIME", mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME, s.system_time_hz),
            ("ATTITUDE", mavlink2.MAVLINK_MSG_ID_ATTITUDE, s.attitude_hz),
            ("GLOBAL_POSITION_INT", mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, s.global_position_int_hz),
            ("HOME_POSITION", mavlink2.MAVLINK_MSG_ID_HOME_POSITION, s.home_position_hz),
            ("GPS_GLOBAL_ORIGIN", mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, s.gps_global_origin_hz),
            ("EKF_STATUS_REPORT", mavlink2.MAVLINK_MSG_ID_EKF_STATUS_REPORT, s.ekf_status_report_hz),
        ]
        if self._on_vehicle_sample is not None:
            table += [
                ("ATTITUDE_QUATERNION", mavlink2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, s.attitude_quaternion_hz),
                ("SCALED_PRESSURE", mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE, s.scaled_pressure_hz),
            ]
        return table

    def _request_stream(self, msg_id: int, rate_hz: float) -> None:
        msg = mavlink2.MAVLink_command_long_message(
            self.target_system,
            self.target_component,
            mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            float(msg_id),
            1e6 / rate_hz,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        )
        self.send(msg)

    def _request_streams(self) -> None:
        for _name, msg_id, rate_hz in self._stream_table():
            self._request_stream(msg_id, rate_hz)

    def _check_streams(self, now: int) -> None:
        """Re-request any stream that has gone quiet (the FC may have dropped the request)."""
        for name, msg_id, rate_hz in self._stream_table():
            if name == "GPS_GLOBAL_ORIGIN" and self.origin is not None:
                continue
            last = self._last_rx_by_type.get(name)
            if last is None or now - last > max(3.0 / rate_hz, 3.0) * NS_PER_S:
                self._request_stream(msg_id, rate_hz)

    def _heartbeat(self) -> None:
        self.send(
            mavlink2.MAVLink_heartbeat_message(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
                mavlink2.MAV_AUTOPILOT_INVALID,
                0,
                0,
                self.system_status,
                3,
            )
        )

    async def _open(self) -> None:
        transport = ByteTransport(self.endpoint, self._on_bytes, self._on_transport_lost, self._accept_peer)
        await transport.open()
        self._transport = transport
        self._link.set_state(LinkState.WAITING)
        log.info("FC endpoint %s open, waiting for the autopilot heartbeat", self.endpoint)

    def _on_transport_lost(self, exc: Exception | None) -> None:
        self._link.note_error(f"{self.endpoint} lost: {exc or 'closed by peer'}")
        self._transport = None
        self._link.set_state(LinkState.DOWN)
        self._lost_event.set()

    async def _close(self) -> None:
        transport, self._transport = self._transport, None
        if transport is not None:
            transport.close()

    async def _serve(self) -> None:
        """Heartbeat, link-loss, retries, GNSS timeout and shadow log until the transport is gone."""
        next_hb_ns = self._clock()
        next_stream_check_ns = self._clock() + STREAM_CHECK_NS
        next_shadow_log_ns = self._clock() + round(self.config.gnss.shadow_log_interval_s * NS_PER_S)
        while self._transport is not None:
            try:
                next_hb_ns, next_stream_check_ns, next_shadow_log_ns = self._link_step(
                    next_hb_ns, next_stream_check_ns, next_shadow_log_ns
                )
            except Exception as exc:
                self._handler_errors += 1
                self._error_log.exception("FC link step", exc, self._clock())
            self._lost_event.clear()
            # asyncio.timeout, not wait_for: 3.11's wait_for loses a stop()'s cancel that arrives
            # as the transport is lost, and the supervisor would never stop.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(TICK_S):
                    await self._lost_event.wait()

    def _link_step(self, next_hb_ns: int, next_stream_check_ns: int, next_shadow_log_ns: int) -> tuple[int, int, int]:
        """One pass of the link loop: heartbeat, link-loss, retries, GNSS timeout, shadow log."""
        now = self._clock()
        if now >= next_hb_ns:
            self._heartbeat()
            next_hb_ns = max(next_hb_ns + HEARTBEAT_PERIOD_NS, now)
        if (
            self.state == LinkState.UP
            and self._last_rx_ns is not None
            and now - self._last_rx_ns > self.config.link_timeout_s * NS_PER_S
        ):
            self._link.note_error(f"FC silent for over {self.config.link_timeout_s:g} s")
            self._link.set_state(LinkState.WAITING)
            if self.endpoint.kind == "tcp" and self._transport is not None:
                self._transport.close()
                self._transport = None
                return next_hb_ns, next_stream_check_ns, next_shadow_log_ns
        if self.state == LinkState.UP:
            self._retry_pending(now)
            if now >= next_stream_check_ns:
                self._check_streams(now)
                next_stream_check_ns = now + STREAM_CHECK_NS
            # Silence from GPS_RAW_INT means "GNSS lost" only while the FC itself is heard: a
            # silent FC is a lost link, and engaging on it would hand a gone FC stale data.
            rx_age_ns = now - self._last_rx_ns if self._last_rx_ns is not None else None
            if rx_age_ns is not None and rx_age_ns <= _GNSS_TIMEOUT_NEEDS_FC_HEARD_WITHIN_NS:
                transition = self.monitor.tick(now)
                if transition is not None:
                    self._transition(transition)
        self._send_event_text(self._event_texts.due(now))
        if now >= next_shadow_log_ns:
            summary = self.shadow.summary()
            if summary.count:
                log.info("PBVS %s", summary.text())
            next_shadow_log_ns = now + round(self.config.gnss.shadow_log_interval_s * NS_PER_S)
        return next_hb_ns, next_stream_check_ns, next_shadow_log_ns

    # ----------------------------------------------------------------- receive
    def _on_bytes(self, data: bytes) -> None:
        t_ns = self._clock()
        for msg in self.codec.feed(data):
            from_autopilot = bool(self.target_system) and msg.get_srcSystem() == self.target_system
            if from_autopilot or msg.get_type() == "HEARTBEAT":
                reason = self.inbound.check(msg)
                if reason is not None:
                    self._refused[reason] += 1
                    self._refused_log.add(reason, t_ns)
                    continue
            try:
                self._handle(msg, t_ns)
            except Exception as exc:  # a peer's odd message must never kill the link
                self._handler_errors += 1
                self._error_log.exception(f"handling {msg.get_type()} from the FC", exc, t_ns)
            if self._observers and self.target_system and msg.get_srcSystem() == self.target_system:
                for observer in tuple(self._observers):
                    try:
                        observer(msg, t_ns)
                    except Exception as exc:
                        self._handler_errors += 1
                        self._error_log.exception(f"FC message observer on {msg.get_type()}", exc, t_ns)

    def _handle(self, msg: mavlink2.MAVLink_message, t_ns: int) -> None:
        mtype = msg.get_type()
        sysid = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            self._handle_heartbeat(msg, t_ns)
            return
        if (
            mtype in ("COMMAND_LONG", "COMMAND_INT")
            and self.command_handler is not None
            and self.command_handler(msg, t_ns)
        ):
            return
        if sysid != self.target_system or self.target_system == 0:
            self._rx_ignored += 1
            return
        if isinstance(msg, mavlink2.MAVLink_unknown):
            # No CRC_EXTRA for an unknown id: its checksum proves nothing (line noise decodes
            # as one every few hundred bytes), so it is no proof of life. (pymavlink also leaves
            # its source system 0, which the check above already ignores.)
            self._rx_ignored += 1
            return
        self._last_rx_by_type[mtype] = t_ns
        if msg.get_srcComponent() == self.target_component:
            self._alive(t_ns)
        handler = self._handlers.get(mtype)
        if handler is not None:
            handler(msg, t_ns)

    def _message_handlers(self) -> dict[str, Callable[[Any, int], None]]:
        """What each message type from the locked autopilot does (HEARTBEAT is :meth:`_handle_heartbeat`)."""
        return {
            "GPS_RAW_INT": self._rx_gps_raw_int,
            "GPS2_RAW": self._rx_gps2_raw,
            "GNSS_INTEGRITY": self._rx_gnss_integrity,
            "ATTITUDE": self._rx_attitude,
            "ATTITUDE_QUATERNION": self._rx_attitude_quaternion,
            "SCALED_PRESSURE": self._rx_scaled_pressure,
            "SYSTEM_TIME": lambda msg, t_ns: self.fc_clock.observe(msg.time_unix_usec, t_ns),
            "GLOBAL_POSITION_INT": self._rx_global_position_int,
            "HOME_POSITION": self._rx_home_position,
            "GPS_GLOBAL_ORIGIN": self._rx_gps_global_origin,
            "EKF_STATUS_REPORT": self._rx_ekf_status_report,
            "COMMAND_ACK": self._rx_command_ack,
            "PARAM_VALUE": lambda msg, _t_ns: self.retries.acknowledge(("param", msg.param_id)),
            "STATUSTEXT": self._rx_statustext,
            "TIMESYNC": self._rx_timesync,
        }

    def _rx_gps_raw_int(self, msg: Any, t_ns: int) -> None:
        if self._repeated_fix(msg):
            return  # no new sample: not fresh GNSS, whatever its fix type says
        self.gps_raw = msg
        self._handle_gnss(gnss_report_from_gps_raw_int(msg, t_ns))

    def _rx_gps2_raw(self, msg: Any, t_ns: int) -> None:
        out = self.config.output
        if out.mode == "gps_input" and out.gps_input.gps_id == 1:
            return  # GPS2 is the PBVS input itself: testing it against PBVS proves nothing
        self.integrity2.check(gnss_report_from_gps_raw_int(msg, t_ns), msg)

    def _rx_gnss_integrity(self, msg: Any, t_ns: int) -> None:
        guard = self.integrity2 if getattr(msg, "id", 0) == 1 else self.integrity
        guard.external(t_ns, int(getattr(msg, "spoofing_state", 0)), int(getattr(msg, "jamming_state", 0)))

    @property
    def gnss_trusted_for_learning(self) -> bool:
        """Whether anything may learn from the FC's GNSS now: below the integrity watch level, no alarm held."""
        return self.integrity.trusted_for_learning and self.integrity2.trusted_for_learning

    def _integrity_reason(self, t_ns: int) -> str | None:
        reason = self.integrity.engage_reason(t_ns)
        reason2 = self.integrity2.engage_reason(t_ns)
        return reason if reason is not None else (None if reason2 is None else f"GPS2 {reason2}")

    def _rx_attitude(self, msg: Any, t_ns: int) -> None:
        self.attitude = VehicleAttitude(t_ns=t_ns, roll_rad=msg.roll, pitch_rad=msg.pitch, yaw_rad=msg.yaw)
        if self._on_attitude is not None:
            self._on_attitude(self.attitude)

    def _boot_time_ns(self, msg: Any, t_ns: int) -> int:
        return self.boot_clock.observe((int(msg.time_boot_ms) * 1000) % (1 << 32), t_ns)

    def _rx_attitude_quaternion(self, msg: Any, t_ns: int) -> None:
        if self._on_vehicle_sample is None:
            return
        q = (float(msg.q1), float(msg.q2), float(msg.q3), float(msg.q4))
        norm = math.sqrt(sum(v * v for v in q))
        self._on_vehicle_sample(
            VehicleQuaternion(
                self._boot_time_ns(msg, t_ns),
                (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm),
                (float(msg.rollspeed), float(msg.pitchspeed), float(msg.yawspeed)),
                self.compass_variance,
            )
        )

    def _rx_scaled_pressure(self, msg: Any, t_ns: int) -> None:
        if self._on_vehicle_sample is not None:
            self._on_vehicle_sample(
                BaroSample(self._boot_time_ns(msg, t_ns), float(msg.press_abs) * 100.0, msg.temperature / 100.0)
            )

    def _rx_global_position_int(self, msg: Any, t_ns: int) -> None:
        if msg.lat != 0 or msg.lon != 0:
            self._ekf_pos = _EkfPosition(t_ns, msg.lat * 1e-7, msg.lon * 1e-7)

    def _rx_home_position(self, msg: Any, _t_ns: int) -> None:
        self.home = _geo_origin(msg)

    def _rx_ekf_status_report(self, msg: Any, _t_ns: int) -> None:
        self.ekf_flags = msg.flags
        self.compass_variance = float(msg.compass_variance)

    def _rx_gps_global_origin(self, msg: Any, _t_ns: int) -> None:
        origin = _geo_origin(msg)
        if origin != self.origin:
            log.info("EKF origin %.7f %.7f %.2f m", origin.lat_deg, origin.lon_deg, origin.alt_m)
        self.origin = origin

    def _rx_command_ack(self, msg: Any, _t_ns: int) -> None:
        self.retries.acknowledge(("cmd", msg.command))
        delegated = msg.command in self._delegated_acks
        if (
            msg.result != mavlink2.MAV_RESULT_ACCEPTED
            and msg.command != mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
            and not delegated
        ):
            log.warning("FC refused command %d: result %d", msg.command, msg.result)

    def _rx_statustext(self, msg: Any, t_ns: int) -> None:
        if self._statustext_budget.take(t_ns):
            # Printable only: the FC's text must not forge journal lines.
            log.info("FC: %s", "".join(c if c.isprintable() else "?" for c in str(msg.text)))
        else:
            self._refused_log.add("STATUSTEXT: rate", t_ns)

    def _rx_timesync(self, msg: Any, t_ns: int) -> None:
        # PX4 maps our VPE/GPS timestamps onto its clock with TIMESYNC; answer in host ns, but
        # never faster than PX4 asks (1 Hz, 10 Hz while converging): no flood amplifier.
        if msg.tc1 == 0 and self._timesync_budget.take(t_ns):
            self.send(mavlink2.MAVLink_timesync_message(self._clock(), msg.ts1))

    def _accept_peer(self, data: bytes, addr: tuple[str, int]) -> bool:
        """udpin: may the sender of ``data`` become the peer? Only while the link has no live
        autopilot (none yet, or silent for ``link_timeout_s``), and only for a datagram that by
        itself holds a valid (with signing: signed) heartbeat from an autopilot of the locked system."""
        if self.state == LinkState.UP:
            return False
        for msg in self.codec.isolated_messages(data):
            if msg.get_type() != "HEARTBEAT" or not _is_autopilot(msg):
                continue
            if self.target_system in (0, msg.get_srcSystem()):
                log.info("FC udpin peer: %s:%d (system %d)", *addr, msg.get_srcSystem())
                return True
        return False

    def _handle_heartbeat(self, msg: mavlink2.MAVLink_message, t_ns: int) -> None:
        sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
        if not _is_autopilot(msg):
            return
        if self.target_system == 0:
            self.target_system = sysid
            log.info("locked onto autopilot system %d", sysid)
        if sysid != self.target_system:
            self._rx_ignored += 1
            return
        if self.state == LinkState.UP and compid != self.target_component:
            # Another component of the autopilot's system claiming to be it: the link stays on the
            # one it locked; a new one is taken only after the link was lost.
            self._rx_ignored += 1
            return
        if compid != self.target_component or self.state != LinkState.UP:
            self.inbound.reset()
        self.target_component = compid
        self.fc_armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
        self._last_hb_rx_ns = t_ns
        self._last_rx_by_type["HEARTBEAT"] = t_ns
        autopilot = autopilot_from_heartbeat(msg.autopilot)
        if autopilot != self.autopilot:
            log.info("autopilot is %s (system %d component %d)", autopilot.value, sysid, compid)
            self.autopilot = autopilot
        self._alive(t_ns)

    def _alive(self, t_ns: int) -> None:
        """A valid frame from the locked autopilot: the link is up (once a heartbeat identified it)."""
        self._last_rx_ns = t_ns
        if self._last_hb_rx_ns is None:
            return
        if self.state != LinkState.UP:
            self.state = LinkState.UP  # counts the connect: the FC link never goes STALE
            if self._link.connects > 1:
                # The FC may have rebooted: its origin is gone and stream requests are forgotten.
                self.origin = None
                self._origin_sent = False
                self.output.resend_switch()
            log.info("FC link up (connect #%d); requesting streams", self._link.connects)
            self._request_streams()

    def _repeated_fix(self, msg: mavlink2.MAVLink_gps_raw_int_message) -> bool:
        """A 3D fix whose ``time_usec`` has not advanced: the FC re-sending its last fix.

        ArduPilot streams GPS_RAW_INT at the requested rate whatever its receiver does, and keeps
        reporting the last 3D fix for 4 s after the receiver goes silent. Such a repeat is no new
        sample: the monitor then sees no report and engages after ``gnss_timeout_s``.
        """
        last = self.gps_raw
        return (
            last is not None
            and msg.fix_type >= enc.GPS_FIX_TYPE_3D
            and msg.time_usec != 0
            and msg.time_usec == last.time_usec
        )

    def _handle_gnss(self, report: GnssReport) -> None:
        self.gnss = report
        if self._on_gnss is not None:
            self._on_gnss(report)
        self.integrity.check(report, self.gps_raw)
        self.monitor.integrity_reason = self._integrity_reason(report.t_ns)
        transition = self.monitor.update(report)
        if transition is not None:
            self._transition(transition)
        if self.output.passthrough:
            self.output.refresh_passthrough(report.t_ns)  # stops on the very report judged bad
        self._shadow_add(report)

    def _shadow_add(self, report: GnssReport) -> None:
        """Shadow statistics learn from GNSS: held back until the integrity test has judged them."""
        trusted = self.gnss_trusted_for_learning
        self._shadow_held.judge(report.t_ns, trusted, self.integrity.drift_start_ns)
        est = self.output.estimate
        if est is None or self.monitor.engaged or report.fix_type < enc.GPS_FIX_TYPE_3D or not enc.fix_is_usable(est):
            return
        if not trusted:
            return
        dt_ns = report.t_ns - est.t_ns
        if abs(dt_ns) > self.config.gnss.shadow_pair_window_ms * 1e6:
            return
        # Propagate the fix to the GNSS sample time with its own velocity before comparing.
        vn, ve, _ = est.vel_ned_m_s
        dt_s = dt_ns / NS_PER_S
        n, e, _ = enc.ned_from_origin(est.lat_deg, est.lon_deg, 0.0, enc.GeoOrigin(report.lat_deg, report.lon_deg, 0.0))
        self._shadow_held.add(report.t_ns, n + vn * dt_s, e + ve * dt_s)

    @property
    def fc_velocity_trusted(self) -> bool:
        """The FC's EKF velocity may be fused: false while a GNSS under suspicion (integrity watch or
        alarm) still drives the FC's EKF, which fuses that GNSS's velocity too (a spoofer's drift is in
        it). Once the handover has the FC on PBVS, its velocity is PBVS's and the IMU's again."""
        if self.gnss_trusted_for_learning:
            return True
        return self.switch_method() != "none" and self.output.handover.state is HandoverState.ENGAGED

    # ----------------------------------------------------------------- engagement / handover
    def operator_request(self, engaged: bool, *, hold: bool, t_ns: int, reason: str) -> GnssTransition | None:
        """The operator's input (fc/commands.py): the monitor switches to ``engaged`` now and holds it
        (or, ``hold`` False, decides again); a switch is logged and announced as the monitor's own are."""
        transition = self.monitor.operator_set(engaged, hold=hold, t_ns=t_ns, reason=reason)
        if transition is not None:
            self._transition(transition)
        return transition

    def _transition(self, transition: GnssTransition) -> None:
        self.transitions.append(transition)
        text = transition.text()
        if transition.engaged and not self.output.pbvs_fix_offered(self._clock()):
            # Engaged on GNSS gone bad (at boot: never good) with no PBVS fix to give yet: the FC
            # stays on its own GNSS until one comes; "engaged" alone reads as PBVS navigating.
            text = f"{text[: 50 - len(NO_PBVS_FIX_SUFFIX)]}{NO_PBVS_FIX_SUFFIX}"
        if transition.engaged:
            if self.gnss_trusted_for_learning:  # engaged on DOP: what was held back is honest
                self._shadow_held.commit()
            summary = self.shadow.summary()
            log.warning("%s (shadow before engagement: %s)", text, summary.text() if summary.count else "no data")
            self.announce_event("transition", text, mavlink2.MAV_SEVERITY_WARNING)
        else:
            log.warning("%s", text)
            self.announce_event("transition", text, mavlink2.MAV_SEVERITY_NOTICE)
            self.shadow.reset()
            self._shadow_held.clear()
        if self._on_transition is not None:
            self._on_transition(transition)

    def announce_event(self, kind: str, text: str, severity: int) -> None:
        """An engage/release, handover or health text for the GCS, paced (fc/announce.py): at most one
        per TRANSITION_TEXT_GAP_NS, a later one waits, per kind the newest wins."""
        # Paced on the time it is sent, not the event's: a transition stamped with the GNSS
        # report that caused it would let the next text out early.
        self._send_event_text(self._event_texts.put(EventText(kind, text, severity), self._clock()))

    def _send_event_text(self, event: EventText | None) -> None:
        if event is not None:
            self.send_statustext(event.text, event.severity)

    def switch_method(self) -> str:
        """The handover switch in use: none, gps_primary or source_set (``auto`` resolved)."""
        ho = self.config.output.handover
        if ho.switch != "auto":
            return ho.switch
        if self.autopilot != Autopilot.ARDUPILOT:
            return "none"
        mode = self.config.output.mode
        if mode == "gps_input":
            gps_id = self.config.output.gps_input.gps_id
            return "gps_primary" if gps_id != ho.primary_gnss_instance else "none"
        if mode == "vision_position":
            return "source_set"
        return "none"

    # ----------------------------------------------------------------- GNSS passthrough
    def passthrough_applies(self) -> bool:
        """True where the GNSS passthrough is configured and meaningful (:meth:`FcOutput.passthrough_applies`)."""
        return self.output.passthrough_applies()

    # ----------------------------------------------------------------- output
    async def _output_loop(self) -> None:
        await clock.run_every(1.0 / self.config.output.rate_hz, self._output_tick)

    def _output_tick(self) -> None:
        if self.state != LinkState.UP:
            return
        try:
            self.output.tick(self._clock())
        except Exception as exc:
            self._handler_errors += 1
            self._error_log.exception("FC output tick", exc, self._clock())

    def ensure_origin(self, est: PositionEstimate) -> enc.GeoOrigin | None:
        """The EKF origin; if the FC has none, set it (home, else GNSS, else this fix) once."""
        if self.origin is not None:
            return self.origin
        if not self.config.set_origin_if_missing or self._origin_sent:
            return self.origin
        if self.home is not None:
            origin = self.home
        elif self.gnss is not None and self.gnss.fix_type >= enc.GPS_FIX_TYPE_3D:
            origin = enc.GeoOrigin(self.gnss.lat_deg, self.gnss.lon_deg, self.gnss.alt_m)
        elif enc.fix_is_usable(est):
            origin = enc.GeoOrigin(est.lat_deg, est.lon_deg, est.alt_m)
        else:
            return None
        self.send(
            mavlink2.MAVLink_set_gps_global_origin_message(
                self.target_system,
                enc.deg_e7(origin.lat_deg),
                enc.deg_e7(origin.lon_deg),
                round(origin.alt_m * 1000.0),
                0,
            )
        )
        log.info("FC has no EKF origin: set it to %.7f %.7f %.2f m", origin.lat_deg, origin.lon_deg, origin.alt_m)
        self._origin_sent = True
        self.origin = origin
        return origin
