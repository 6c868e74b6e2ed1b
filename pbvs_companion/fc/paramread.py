"""Read named parameters from a live autopilot over MAVLink (``fc-check``, the SITL harness).

A thin asyncio client on the project's own transport and codec: it waits for the autopilot's
HEARTBEAT, asks for each name with PARAM_REQUEST_READ (a few rounds, a name at a time, as the FC's
request queue is short) and collects the PARAM_VALUE answers. ArduPilot does not answer for a name
it does not have, so a name still unanswered after the last round is reported missing. PX4 sends
integer parameters bytewise (the int32's bytes in the float field); they are decoded here.
"""

from __future__ import annotations

import asyncio
import contextlib
import struct
import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from pbvs_companion import clock
from pbvs_companion.errors import LinkError
from pbvs_companion.fc.codec import MavCodec, mavlink2, signing_timestamp
from pbvs_companion.fc.link import _NOT_AUTOPILOT_TYPES, Autopilot, autopilot_from_heartbeat
from pbvs_companion.fc.transport import ByteTransport, parse_endpoint

REQUEST_SPACING_S = 0.01
ROUNDS = 3
ROUND_WAIT_S = 1.0
_PX4_INT_TYPES = frozenset(
    {
        mavlink2.MAV_PARAM_TYPE_INT8,
        mavlink2.MAV_PARAM_TYPE_UINT8,
        mavlink2.MAV_PARAM_TYPE_INT16,
        mavlink2.MAV_PARAM_TYPE_UINT16,
        mavlink2.MAV_PARAM_TYPE_INT32,
        mavlink2.MAV_PARAM_TYPE_UINT32,
    }
)


@dataclass(slots=True)
class FcParams:
    """What was read: the autopilot (ardupilot, px4, other), its system id and the values by name."""

    autopilot: str
    system: int
    values: dict[str, float] = field(default_factory=dict)


def param_value(msg: mavlink2.MAVLink_param_value_message, autopilot: str) -> float:
    """PARAM_VALUE's value: PX4 integers are bytewise, ArduPilot's are cast to float."""
    if autopilot == Autopilot.PX4.value and msg.param_type in _PX4_INT_TYPES:
        (raw,) = struct.unpack("<i", struct.pack("<f", msg.param_value))
        if msg.param_type == mavlink2.MAV_PARAM_TYPE_UINT32:
            raw &= 0xFFFFFFFF
        return float(raw)
    return float(msg.param_value)


class _Client:
    def __init__(self, endpoint: str, source_system: int, source_component: int, signing_key: bytes | None) -> None:
        self.codec = MavCodec(source_system, source_component)
        if signing_key is not None:
            self.codec.enable_signing(signing_key, 0, signing_timestamp(clock.wall_ns()))
        self.transport = ByteTransport(parse_endpoint(endpoint), self._on_bytes)
        self.result: FcParams | None = None
        self.component = 1
        self.heard = asyncio.Event()

    def _on_bytes(self, data: bytes) -> None:
        for msg in self.codec.feed(data):
            mtype = msg.get_type()
            if mtype == "HEARTBEAT" and self.result is None:
                if msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID and msg.type not in _NOT_AUTOPILOT_TYPES:
                    ap = autopilot_from_heartbeat(msg.autopilot).value
                    self.result = FcParams(ap, msg.get_srcSystem())
                    self.component = msg.get_srcComponent()
                    self.heard.set()
            elif mtype == "PARAM_VALUE" and self.result is not None and msg.get_srcSystem() == self.result.system:
                self.result.values[msg.param_id] = param_value(msg, self.result.autopilot)

    def send(self, msg: object) -> None:
        self.transport.write(self.codec.encode(msg))  # type: ignore[arg-type]

    async def heartbeats(self) -> None:
        while True:
            self.send(
                mavlink2.MAVLink_heartbeat_message(
                    mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
                )
            )
            await asyncio.sleep(1.0)


async def read_fc_params(
    endpoint: str,
    names: Iterable[str],
    *,
    source_system: int = 1,
    source_component: int = mavlink2.MAV_COMP_ID_ONBOARD_COMPUTER2,
    signing_key: bytes | None = None,
    timeout_s: float = 10.0,
) -> FcParams:
    """The named parameters of the first autopilot heard on ``endpoint``; absent names are missing.

    LinkError if the endpoint cannot be opened or no autopilot HEARTBEAT arrives within ``timeout_s``.
    """
    wanted = list(dict.fromkeys(names))
    client = _Client(endpoint, source_system, source_component, signing_key)
    await client.transport.open()
    beat = asyncio.create_task(client.heartbeats(), name="fc-check-heartbeat")
    try:
        try:
            await asyncio.wait_for(client.heard.wait(), timeout_s)
        except TimeoutError:
            raise LinkError(f"no autopilot HEARTBEAT on {endpoint} within {timeout_s:g} s") from None
        result = client.result
        assert result is not None
        deadline = time.monotonic() + timeout_s
        for _ in range(ROUNDS):
            todo = [n for n in wanted if n not in result.values]
            if not todo or time.monotonic() > deadline:
                break
            for name in todo:
                client.send(
                    mavlink2.MAVLink_param_request_read_message(result.system, client.component, name.encode(), -1)
                )
                await asyncio.sleep(REQUEST_SPACING_S)
            waited = 0.0
            while waited < ROUND_WAIT_S and any(n not in result.values for n in todo):
                await asyncio.sleep(0.05)
                waited += 0.05
        return result
    finally:
        beat.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await beat
        client.transport.close()


__all__ = ["FcParams", "param_value", "read_fc_params"]
