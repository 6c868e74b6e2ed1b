"""The one place that builds the configured gimbal backend (``gimbal.backend``, docs/gimbals.md).

A new backend plugs in here: its builder in :data:`_BUILDERS`, and it is then available to
``run``, ``check-config`` and the simulator alike. A backend named in the config but missing
here is refused by ``check-config`` and ``run`` before anything starts.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from pbvs_companion import clock
from pbvs_companion.config.gimbal import GimbalConfig
from pbvs_companion.errors import ConfigError
from pbvs_companion.gimbal.backend import GimbalBackend, GimbalSample

OnMessage = Callable[[GimbalSample], None]
# A builder gets the [gimbal] config, the sample callback, the clock and the daemon's FC link
# (which the MAVLink backend shares: Gimbal Protocol v2 goes through the flight controller).
Builder = Callable[[GimbalConfig, OnMessage, Callable[[], int], Any], GimbalBackend]


def _stm32(config: GimbalConfig, on_message: OnMessage, clock_ns: Callable[[], int], fc: Any) -> GimbalBackend:
    from pbvs_companion.gimbal.link import GimbalLink

    return GimbalLink(config.stm32, on_message=on_message, clock_ns=clock_ns)


def _siyi(config: GimbalConfig, on_message: OnMessage, clock_ns: Callable[[], int], fc: Any) -> GimbalBackend:
    from pbvs_companion.gimbal.siyi_link import SiyiGimbal

    return SiyiGimbal(config.siyi, on_message=on_message, clock_ns=clock_ns)


def _mavlink(config: GimbalConfig, on_message: OnMessage, clock_ns: Callable[[], int], fc: Any) -> GimbalBackend:
    from pbvs_companion.gimbal.mavlink_link import MavlinkGimbal

    if fc is None:
        raise ConfigError([("gimbal.backend", '"mavlink" goes through the FC link, and none was given')])
    return MavlinkGimbal(config.mavlink, fc, on_message=on_message, clock_ns=clock_ns)


_BUILDERS: dict[str, Builder] = {"stm32": _stm32, "siyi": _siyi, "mavlink": _mavlink}


def backend_problems(config: GimbalConfig) -> list[tuple[str, str]]:
    """Why the configured backend cannot be built in this build, as ``(key.path, reason)``; [] if it can."""
    if config.backend in _BUILDERS:
        return []
    return [("gimbal.backend", f'"{config.backend}": not available in this build yet (available: {_names()})')]


def make_gimbal_backend(
    config: GimbalConfig,
    *,
    on_message: OnMessage,
    clock_ns: Callable[[], int] = clock.monotonic_ns,
    fc: Any = None,
) -> GimbalBackend:
    """The backend ``config.backend`` names, not started; ConfigError if this build has none."""
    problems = backend_problems(config)
    if problems:
        raise ConfigError(problems)
    return _BUILDERS[config.backend](config, on_message, clock_ns, fc)


def _names() -> str:
    return ", ".join(f'"{name}"' for name in _BUILDERS)


__all__ = ["backend_problems", "make_gimbal_backend"]
