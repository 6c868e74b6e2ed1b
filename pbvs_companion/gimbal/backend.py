"""What the daemon needs of any gimbal: samples in, rate commands out, a link state and its health.

The STM32 board (:mod:`pbvs_companion.gimbal.link`) delivers raw IMU, barometer and joint
samples; off-the-shelf gimbals (SIYI, MAVLink Gimbal Protocol v2) deliver
:class:`~pbvs_companion.messages.GimbalAttitude`. Adding a backend: docs/gimbals.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from pbvs_companion.messages import (
    AngleCommand,
    BaroSample,
    GimbalAttitude,
    GimbalStatus,
    ImuSample,
    JointAngles,
    RateCommand,
)
from pbvs_companion.reconnect import LinkHealth, LinkState

# Everything a backend may hand the daemon; each sample's t_ns is on the host monotonic clock.
GimbalSample = ImuSample | BaroSample | JointAngles | GimbalStatus | GimbalAttitude
GimbalCommand = RateCommand | AngleCommand


@dataclass(frozen=True, slots=True)
class GimbalBackendHealth(LinkHealth):
    """What the daemon's status file reads of every backend; each backend's health extends it.

    ``url`` is where the gimbal is (a port, a socket, the FC link); ``crc_errors`` and
    ``bad_frames`` count the peer's garbage; ``refused`` the samples no gimbal can report
    (:mod:`pbvs_companion.inbound`), by reason: none of them is delivered.
    """

    url: str
    crc_errors: int
    bad_frames: int
    refused: tuple[tuple[str, int], ...]


@runtime_checkable
class GimbalBackend(Protocol):
    """A supervised gimbal link. ``start`` returns at once and the link (re)connects in the
    background with :class:`~pbvs_companion.reconnect.ReconnectLogic`; samples go to the
    ``on_message`` callback given at construction, synchronously in the event loop.
    Built from the config by :func:`pbvs_companion.gimbal.backends.make_gimbal_backend`."""

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    @property
    def state(self) -> LinkState: ...

    def send(self, command: GimbalCommand) -> bool:
        """Queue a command; False (and counted) when it cannot be sent now. Raises only
        :class:`~pbvs_companion.errors.InputError` for a command with a non-finite value (a
        caller's bug), never for the gimbal's state."""
        ...

    def health(self) -> GimbalBackendHealth: ...
