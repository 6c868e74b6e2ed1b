"""Every link starts and stops the same way (docs/links.md): start() twice is a RuntimeError,
stop() is idempotent and leaves the link STOPPED, and a stopped link starts again."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from pbvs_companion.config.fc import FcConfig
from pbvs_companion.config.gimbal import Stm32Config
from pbvs_companion.daemon.frames import VideoCaptureSource
from pbvs_companion.fc.link import FcLink
from pbvs_companion.gimbal.link import GimbalLink
from pbvs_companion.reconnect import LinkState

pytestmark = pytest.mark.integration


def _links(tmp_path: Path) -> dict[str, GimbalLink | FcLink | VideoCaptureSource]:
    return {
        "gimbal": GimbalLink(Stm32Config(serial_url=str(tmp_path / "no-gimbal"))),
        # Nothing listens on the discard port of loopback: the link keeps reconnecting.
        "fc": FcLink(FcConfig.model_validate({"endpoint": "tcp:127.0.0.1:9"})),
        "camera": VideoCaptureSource(str(tmp_path / "no-camera.avi"), latency_ms=0.0, backoff_max_s=0.2),
    }


@pytest.mark.parametrize("kind", ["gimbal", "fc", "camera"])
async def test_start_twice_raises_and_stop_is_idempotent(tmp_path: Path, kind: str) -> None:
    link = _links(tmp_path)[kind]
    await link.start()
    try:
        with pytest.raises(RuntimeError, match="already started"):
            await link.start()
        await asyncio.sleep(0.3)  # a failed open or two, retried, never raised
        health = link.health()
        assert health.state in (LinkState.CONNECTING, LinkState.DOWN)
        assert health.connects == 0
        assert health.last_error is not None
    finally:
        await link.stop()
    await link.stop()
    assert link.health().state is LinkState.STOPPED
    await link.start()
    await link.stop()
    assert link.health().state is LinkState.STOPPED
