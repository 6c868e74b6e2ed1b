"""The SIYI backend's URL forms: udp://host:port and serial:///dev/ttyX?baud=N, and clear errors."""

from __future__ import annotations

import pytest

from pbvs_companion.config.gimbal import SiyiConfig
from pbvs_companion.errors import InputError
from pbvs_companion.gimbal.siyi_link import SiyiEndpoint, SiyiGimbal, parse_url


def test_the_shipped_default_is_the_gimbals_factory_address() -> None:
    assert parse_url(SiyiConfig().url) == SiyiEndpoint("udp", host="192.168.144.25", port=37260)


def test_forms() -> None:
    assert parse_url("udp://10.0.0.7") == SiyiEndpoint("udp", host="10.0.0.7", port=37260)
    assert parse_url("serial:///dev/ttyUSB0?baud=115200") == SiyiEndpoint("serial", path="/dev/ttyUSB0", baud=115200)
    assert parse_url("serial:///dev/ttyAMA1") == SiyiEndpoint("serial", path="/dev/ttyAMA1", baud=115200)


@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("tcp://192.168.144.25:37260", "expected udp://"),
        ("udp://:37260", "no host"),
        ("udp://host:99999", "port"),
        ("serial://?baud=115200", "no device"),
        ("serial:///dev/ttyUSB0?baud=fast", "baud is not a number"),
        ("serial:///dev/ttyUSB0?baud=10", "outside"),
        ("serial:///dev/ttyUSB0?parity=N", "unknown option"),
    ],
)
def test_bad_urls_say_what_is_wrong(url: str, says: str) -> None:
    with pytest.raises(InputError, match=says):
        parse_url(url)
    with pytest.raises(InputError, match=says):
        SiyiGimbal(SiyiConfig(url=url))
