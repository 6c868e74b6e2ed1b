"""``gimbal-emulator`` as a separate process: endpoint on stdout, SIGKILL/restart, SIGTERM, bad input."""

from __future__ import annotations

import asyncio
import signal
import sys
import time
from pathlib import Path

import pytest

from pbvs_companion.config.gimbal import Stm32Config
from pbvs_companion.gimbal.link import GimbalLink, LinkState

pytestmark = pytest.mark.integration

CMD = [sys.executable, "-m", "pbvs_companion.cli.gimbal_emulator"]


async def _spawn(*args: str) -> tuple[asyncio.subprocess.Process, str]:
    proc = await asyncio.create_subprocess_exec(*CMD, *args, stdout=asyncio.subprocess.PIPE)
    assert proc.stdout is not None
    line = await asyncio.wait_for(proc.stdout.readline(), timeout=20.0)
    return proc, line.decode().strip()


async def test_process_killed_link_down_within_half_second_and_recovers(tmp_path: Path) -> None:
    link_path = tmp_path / "gimbal"
    proc, endpoint = await _spawn("--pty", "--link", str(link_path))
    assert endpoint == str(link_path)
    link = GimbalLink(Stm32Config(serial_url=endpoint, reconnect_backoff_max_s=0.5))
    await link.start()
    try:
        assert await link.wait_for_state(LinkState.UP, timeout_s=10.0)
        proc.kill()
        t0 = time.monotonic()
        assert await link.wait_for_state(LinkState.DOWN, LinkState.STALE, LinkState.CONNECTING, timeout_s=2.0)
        assert time.monotonic() - t0 < 0.5
        await proc.wait()
        # SIGKILL leaves the symlink behind, dangling; the restarted emulator replaces it.
        proc, endpoint = await _spawn("--pty", "--link", str(link_path))
        assert await link.wait_for_state(LinkState.UP, timeout_s=5.0)
        assert link.health().connects >= 2
    finally:
        await link.stop()
        if proc.returncode is None:
            proc.send_signal(signal.SIGTERM)
            assert await asyncio.wait_for(proc.wait(), timeout=10.0) == 0
    assert not link_path.is_symlink()


async def test_tcp_endpoint_and_sigint() -> None:
    proc, endpoint = await _spawn("--tcp", "0")
    assert endpoint.startswith("socket://127.0.0.1:")
    proc.send_signal(signal.SIGINT)
    assert await asyncio.wait_for(proc.wait(), timeout=10.0) == 0


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--tcp", "70000"], "0..65535"),
        (["--tcp", "0", "--link", "/tmp/x"], "--link"),
        (["--config", "/nonexistent.toml"], "no such file"),
        (["--pty", "--tcp", "1"], "not allowed"),
    ],
)
async def test_bad_input_exits_2_with_one_line(args: list[str], message: str) -> None:
    proc = await asyncio.create_subprocess_exec(
        *CMD, *args, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE
    )
    _, err = await asyncio.wait_for(proc.communicate(), timeout=20.0)
    assert proc.returncode == 2
    lines = err.decode().strip().splitlines()
    assert len(lines) == 1
    assert message in lines[0]
