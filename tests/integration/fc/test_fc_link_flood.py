"""A flood of valid frames from the FC over TCP must not hold the event loop (where the gimbal's
IMU is read at 200 Hz): stream reads are parsed in bounded chunks (fc/transport.py)."""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest
from fc_link_helpers import fast_config, wait_for

from pbvs_companion.fc import FcLink, LinkState
from pbvs_companion.fc.codec import MavCodec, mavlink2

pytestmark = pytest.mark.integration

FLOOD_BYTES = 1_000_000
# The loop may be late by this much at most: a 4 kB chunk of frames is a few milliseconds of
# parsing; a 256 kB TCP read parsed at once was a quarter of a second and more.
MAX_LATENESS_S = 0.1


async def test_a_tcp_flood_of_valid_frames_keeps_the_loop_responsive():
    codec = MavCodec(1, 1)
    heartbeat = codec.encode(
        mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3
        )
    )
    frame = codec.encode(mavlink2.MAVLink_attitude_message(0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0))
    flood = frame * (FLOOD_BYTES // len(frame))
    flooded = asyncio.Event()

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        writer.write(heartbeat)
        await writer.drain()
        await asyncio.sleep(0.3)
        writer.write(flood)
        await writer.drain()
        flooded.set()
        with contextlib.suppress(ConnectionError):
            await reader.read()  # hold the connection until the link closes it
        writer.close()

    server = await asyncio.start_server(serve, "127.0.0.1", 0)
    port = server.sockets[0].getsockname()[1]
    link = FcLink(fast_config(f"tcp:127.0.0.1:{port}"))
    lateness: list[float] = []

    async def imu_like() -> None:
        while True:
            t = time.monotonic()
            await asyncio.sleep(0.005)
            lateness.append(time.monotonic() - t - 0.005)

    ticker = asyncio.create_task(imu_like())
    try:
        await link.start()
        await wait_for(lambda: link.state == LinkState.UP, what="link up")
        lateness.clear()
        await asyncio.wait_for(flooded.wait(), 60.0)
        n = link.health().rx_messages
        await wait_for(lambda: link.health().rx_messages >= n + 40_000, timeout_s=30.0, what="the flood parsed")
        assert link.attitude is not None
        print(f"max loop lateness during the flood {max(lateness) * 1000:.0f} ms over {len(lateness)} ticks")
        assert max(lateness) <= MAX_LATENESS_S
    finally:
        ticker.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await ticker
        await link.stop()
        server.close()
        await server.wait_closed()
