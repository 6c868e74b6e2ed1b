"""What the daemon needs of any gimbal: samples in, rate commands out, a link state and its health.

The STM32 board (:mod:`pbvs_companion.gimbal.link`) delivers raw IMU, barometer and joint
samples; off-the-shelf gimbals (SIYI, MAVLink Gimbal Protocol v2) deliver
:class:`~pbvs_companion.messages.GimbalAttitude`. Adding a backend: docs/gimbals.md.
"""

from __future__ import annotations

from typing import Protocol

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


class GimbalBackend(Protocol):
    """A supervised gimbal link. ``start`` returns at once and the link (re)connects in the
    background with :class:`~pbvs_companion.reconnect.ReconnectLogic`; samples go to the
    ``on_message`` callback given at construction, synchronously in the event loop."""

    async def start(self) -> None: ...

    async def stop(self) -> None: ...

    @property
    def state(self) -> LinkState: ...

    def send(self, command: GimbalCommand) -> bool:
        """Queue a command; False (and counted) when it cannot be sent now. Never raises."""
        ...

    def health(self) -> LinkHealth: ...
