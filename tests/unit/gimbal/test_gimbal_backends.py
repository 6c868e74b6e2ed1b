"""The gimbal backend interface: the STM32 link is one backend, and one factory builds the configured one."""

from __future__ import annotations

import dataclasses
import inspect

import pytest

from pbvs_companion.config.gimbal import GimbalConfig, Stm32Config
from pbvs_companion.errors import ConfigError
from pbvs_companion.gimbal import backends
from pbvs_companion.gimbal.backend import GimbalBackend, GimbalBackendHealth
from pbvs_companion.gimbal.link import GimbalHealth, GimbalLink
from pbvs_companion.reconnect import LinkHealth, LinkState

_MEMBERS = ("start", "stop", "state", "send", "health")


def _link(tmp_path) -> GimbalLink:
    return GimbalLink(Stm32Config(serial_url=str(tmp_path / "no-gimbal")), on_message=lambda _: None)


def test_the_stm32_link_conforms_to_the_backend_protocol(tmp_path):
    link = _link(tmp_path)
    assert isinstance(link, GimbalBackend)
    for name in _MEMBERS:
        wanted = inspect.getattr_static(GimbalBackend, name)
        have = inspect.getattr_static(GimbalLink, name)
        assert isinstance(have, property) == isinstance(wanted, property), name
        if isinstance(wanted, property):
            continue
        assert inspect.iscoroutinefunction(have) == inspect.iscoroutinefunction(wanted), name
        assert list(inspect.signature(have).parameters) == list(inspect.signature(wanted).parameters), name


def test_an_object_missing_a_member_is_no_backend(tmp_path):
    class NoHealth:
        async def start(self) -> None: ...

        async def stop(self) -> None: ...

        state = LinkState.STOPPED

        def send(self, command) -> bool:
            return False

    assert not isinstance(NoHealth(), GimbalBackend)


def test_the_stm32_health_extends_the_backend_health_and_link_health(tmp_path):
    link = _link(tmp_path)
    health = link.health()
    assert isinstance(health, GimbalHealth)
    assert isinstance(health, GimbalBackendHealth)
    assert isinstance(health, LinkHealth)
    assert health.state is LinkState.STOPPED
    assert health.url == str(tmp_path / "no-gimbal")
    # The backend-wide counters are the decoder's, not a second count.
    assert (health.crc_errors, health.bad_frames) == (health.counters.crc_errors, health.counters.bad_frames)
    assert health.refused == ()
    names = {f.name for f in dataclasses.fields(GimbalBackendHealth)}
    assert {"state", "url", "crc_errors", "bad_frames", "refused"} <= names


def test_the_factory_builds_the_stm32_link_from_its_own_section(tmp_path):
    url = str(tmp_path / "gimbal0")
    seen = []
    backend = backends.make_gimbal_backend(
        GimbalConfig(stm32=Stm32Config(serial_url=url, baud_rate=115200)), on_message=seen.append
    )
    assert isinstance(backend, GimbalLink)
    assert backend.config.serial_url == url
    assert backend.config.baud_rate == 115200
    assert backend.health().url == url


def test_the_factory_builds_siyi_and_mavlink_from_their_sections():
    from pbvs_companion.config.fc import FcConfig
    from pbvs_companion.config.gimbal import MavlinkGimbalConfig, SiyiConfig
    from pbvs_companion.fc.link import FcLink
    from pbvs_companion.gimbal.mavlink_link import MavlinkGimbal
    from pbvs_companion.gimbal.siyi_link import SiyiGimbal

    siyi = backends.make_gimbal_backend(
        GimbalConfig(backend="siyi", siyi=SiyiConfig(url="udp://127.0.0.1:37261")), on_message=lambda _: None
    )
    assert isinstance(siyi, SiyiGimbal)
    assert siyi.config.url == "udp://127.0.0.1:37261"
    fc = FcLink(FcConfig.model_validate({"endpoint": "udpout:127.0.0.1:9"}))
    config = GimbalConfig(backend="mavlink", mavlink=MavlinkGimbalConfig(attitude_rate_hz=40.0))
    mav = backends.make_gimbal_backend(config, on_message=lambda _: None, fc=fc)
    assert isinstance(mav, MavlinkGimbal)
    assert mav.fc is fc
    assert mav.client.clock is fc.boot_clock  # one time_boot_ms fit for the FC's clock
    with pytest.raises(ConfigError, match="FC link"):
        backends.make_gimbal_backend(config, on_message=lambda _: None)


@pytest.mark.parametrize("name", ["stm32", "siyi", "mavlink"])
def test_every_backend_name_is_built(name):
    assert backends.backend_problems(GimbalConfig(backend=name)) == []


def test_the_stm32_backend_is_available():
    assert backends.backend_problems(GimbalConfig()) == []
