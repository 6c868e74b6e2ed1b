"""The MAVLink gimbal backend: a gimbal behind the flight controller's gimbal manager (MAVLink
Gimbal Protocol v2), over the daemon's one FC connection (docs/gimbals-mavlink.md).

:class:`MavlinkGimbal` runs :class:`~pbvs_companion.gimbal.mavlink_gimbal.GimbalManagerClient`
under :class:`~pbvs_companion.reconnect.ReconnectLogic`; its session follows the FC link (DOWN
while that is not up). Messages arrive through the FC link's handler hook and go out through its
``send``. The FC link is passed in (anything with :class:`FcConnection`'s shape): ``gimbal/``
never imports ``fc/``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable, Collection
from dataclasses import dataclass
from typing import Any, Protocol

from pbvs_companion import clock
from pbvs_companion.config.gimbal import MavlinkGimbalConfig
from pbvs_companion.gimbal.backend import GimbalBackendHealth
from pbvs_companion.gimbal.mavlink_gimbal import (
    ACKED_COMMANDS,
    MESSAGE_TYPES,
    GimbalManagerClient,
    ManagerCounters,
    ManagerState,
    Output,
)
from pbvs_companion.messages import AngleCommand, GimbalAttitude, RateCommand
from pbvs_companion.ratelog import ExceptionLog
from pbvs_companion.reconnect import Backoff, LinkState, SupervisedLink

_LOG = logging.getLogger(__name__)

TICK_S = 0.02
# stop(): how long the release of primary control may take before the link stops anyway.
RELEASE_TIMEOUT_S = 1.5
# A session ends only on a bug (ReconnectLogic logs it); it is started again this soon (the
# manager's own retries use the config's backoff).
_SESSION_BACKOFF_S = (0.1, 1.0)


class FcConnection(Protocol):
    """What the backend needs of the FC link (``fc.link.FcLink`` has it)."""

    @property
    def state(self) -> LinkState: ...

    target_system: int
    target_component: int
    config: Any  # FcConfig: source_system, source_component

    def send(self, msg: object) -> bool: ...

    def add_handler(
        self, types: Collection[str], handler: Callable[[Any, int], None], *, acks_for: Collection[int] = ()
    ) -> Callable[[], None]: ...


@dataclass(frozen=True, slots=True)
class MavlinkGimbalHealth(GimbalBackendHealth):
    """A snapshot of the MAVLink gimbal; ``last_attitude_age_s`` is inf before the first attitude.

    ``url`` names the FC link it goes through; the FC link counts that link's garbage, so
    ``crc_errors`` and ``bad_frames`` stay 0 and ``refused`` is the attitudes refused, by reason.
    """

    manager_state: str
    gimbal_device_id: int | None
    manager: tuple[int, int] | None  # (sysid, compid) of the gimbal manager that answered
    control_held: bool
    primary_control: tuple[int, int] | None  # the manager's newest report; (0, 0): nobody
    yaw_frame: str | None
    attitude_rate_hz: float
    last_attitude_age_s: float
    counters: ManagerCounters
    tx_messages: int
    tx_dropped: int


class MavlinkGimbal(SupervisedLink):
    """A MAVLink Gimbal Protocol v2 gimbal as a :class:`~pbvs_companion.gimbal.backend.GimbalBackend`."""

    def __init__(
        self,
        config: MavlinkGimbalConfig,
        fc_link: FcConnection,
        *,
        on_message: Callable[[GimbalAttitude], None] | None = None,
        clock_ns: Callable[[], int] = clock.monotonic_ns,
    ) -> None:
        self.config = config
        self.fc = fc_link
        self._on_message = on_message
        self._clock_ns = clock_ns
        own = (fc_link.config.source_system, fc_link.config.source_component)
        self.client = GimbalManagerClient(config, own, boot_clock=getattr(fc_link, "boot_clock", None))
        self._supervise("mavlink-gimbal", _LOG, Backoff(*_SESSION_BACKOFF_S), clock_ns)
        self._remove_handler: Callable[[], None] | None = None
        self._error_log = ExceptionLog(_LOG)
        self._reported: str | None = None
        self._stopping = False
        self._tx = 0
        self._tx_dropped = 0

    # --- lifecycle (state, wait_for_state: SupervisedLink) ---------------------------------
    async def start(self) -> None:
        """Start the supervisor; returns at once. RuntimeError if already started."""
        await super().start()
        self._stopping = False

    async def stop(self) -> None:
        """Stop the gimbal (zero rate), give primary control back, then stop; idempotent."""
        self._stopping = True
        if self._link.started and self._remove_handler is not None:
            self._emit(self.client.stop(self._clock_ns()))
            # The session's ticks resend the release; its ACK (or a status) ends it.
            for _ in range(round(RELEASE_TIMEOUT_S / TICK_S)):
                if self.client.state is not ManagerState.RELEASING:
                    break
                await asyncio.sleep(TICK_S)
        await self._link.stop()

    @property
    def manager_state(self) -> ManagerState:
        return self.client.state

    # --- the session ReconnectLogic drives -------------------------------------------------
    async def _open_session(self) -> None:
        self._remove_handler = self.fc.add_handler(MESSAGE_TYPES, self._on_fc_message, acks_for=ACKED_COMMANDS)
        self._link.set_state(LinkState.WAITING)

    async def _serve_session(self) -> None:
        """Follow the FC link: the manager is discovered each time it comes up, forgotten when it
        goes; in between, the client's retries, silence watch and rate watchdog."""
        while True:
            now = self._clock_ns()
            client = self.client
            if self.fc.state is not LinkState.UP:
                if client.state not in (ManagerState.IDLE, ManagerState.RELEASED):
                    client.link_down(now)
                self._link.set_state(LinkState.DOWN)
                self._link.note_error(f"the FC link is {self.fc.state.value}")
            elif client.state is ManagerState.IDLE or (client.state is ManagerState.RELEASED and not self._stopping):
                self._emit(client.start(now, self.fc.target_system, self.fc.target_component))
                self._report(now)
            elif client.state is not ManagerState.RELEASED:  # released while stopping: stop() cancels us
                self._emit(client.tick(now))
                self._report(now)
            await asyncio.sleep(TICK_S)

    async def _close_session(self) -> None:
        remove, self._remove_handler = self._remove_handler, None
        if remove is not None:
            remove()
        self.client.link_down(self._clock_ns())

    def _report(self, now: int) -> None:
        """The link state from the manager's: UP only while we hold control and attitude arrives."""
        client = self.client
        if client.state is ManagerState.STREAMING and client.attitude_fresh(now):
            self._link.set_state(LinkState.UP)
        elif client.state is ManagerState.LOST:
            self._link.set_state(LinkState.STALE)
        elif client.state not in (ManagerState.RELEASING, ManagerState.IDLE):
            self._link.set_state(LinkState.WAITING)
        reason = client.last_reason
        if reason is not None and reason != self._reported:
            self._link.note_error(reason)
        self._reported = reason

    # --- messages in and out ---------------------------------------------------------------
    def _on_fc_message(self, msg: Any, t_ns: int) -> None:
        self._emit(self.client.receive(msg, t_ns))
        self._report(t_ns)

    def _emit(self, outputs: list[Output]) -> bool:
        ok = True
        for item in outputs:
            if isinstance(item, GimbalAttitude):
                if self._on_message is not None:
                    try:
                        self._on_message(item)
                    except Exception as exc:
                        self._error_log.exception("mavlink gimbal: on_message callback", exc, item.t_ns)
                continue
            if self.fc.send(item):
                self._tx += 1
            else:
                self._tx_dropped += 1
                ok = False
        return ok

    def send(self, command: RateCommand | AngleCommand) -> bool:
        """Send a rate command as GIMBAL_MANAGER_SET_PITCHYAW (saturated; no roll rate); False
        (counted) while primary control is not held, or for an angle (not supported). Never raises."""
        if not isinstance(command, RateCommand) or not self.client.holds_control:
            self._tx_dropped += 1
            return False
        outputs = self.client.rate_command(command.yaw_rate_rad_s, command.pitch_rate_rad_s, self._clock_ns())
        return self._emit(outputs) and bool(outputs)

    # --- health ----------------------------------------------------------------------------
    def health(self) -> MavlinkGimbalHealth:
        now = self._clock_ns()
        client = self.client
        info = client.information
        counters = client.counters()
        return MavlinkGimbalHealth(
            **self._link.link_fields(),
            url="mavlink (the FC link)",
            crc_errors=0,
            bad_frames=0,
            refused=counters.attitudes_refused,
            manager_state=client.state.value,
            gimbal_device_id=client.device_id,
            manager=None if info is None else (info.get_srcSystem(), info.get_srcComponent()),
            control_held=client.holds_control,
            primary_control=client.primary,
            yaw_frame=client.yaw_frame,
            attitude_rate_hz=client.attitude_rate_hz(now),
            last_attitude_age_s=client.last_attitude_age_s(now),
            counters=counters,
            tx_messages=self._tx,
            tx_dropped=self._tx_dropped,
        )
