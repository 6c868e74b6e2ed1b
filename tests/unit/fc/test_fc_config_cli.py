from __future__ import annotations

import pytest
from pydantic import ValidationError

from pbvs_companion.config.fc import FcConfig
from pbvs_companion.errors import InputError
from pbvs_companion.fc.transport import Endpoint, parse_endpoint


@pytest.mark.parametrize(
    ("text", "want"),
    [
        ("serial:/dev/ttyAMA0:921600", Endpoint("serial", device="/dev/ttyAMA0", baud=921600)),
        ("serial:/dev/ttyACM0", Endpoint("serial", device="/dev/ttyACM0", baud=57600)),
        ("udpin:0.0.0.0:14550", Endpoint("udpin", host="0.0.0.0", port=14550)),
        ("udpout:10.0.0.2:14555", Endpoint("udpout", host="10.0.0.2", port=14555)),
        ("tcp:127.0.0.1:5760", Endpoint("tcp", host="127.0.0.1", port=5760)),
    ],
)
def test_parse_endpoint(text, want):
    assert parse_endpoint(text) == want
    assert FcConfig(endpoint=text).endpoint == text


@pytest.mark.parametrize("text", ["udp:1.2.3.4:5", "tcp:host", "tcp:host:99999", "serial:"])
def test_bad_endpoint(text):
    with pytest.raises(InputError):
        parse_endpoint(text)
    with pytest.raises(ValidationError):
        FcConfig(endpoint=text)
