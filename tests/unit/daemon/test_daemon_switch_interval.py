"""While the daemon runs, a thread running Python holds the event loop off the GIL for at most
1 ms, not CPython's default 5 ms (the IMU latency's target; daemon/app.py, docs/performance.md)."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest

from pbvs_companion.config import load_config
from pbvs_companion.daemon import app
from pbvs_companion.daemon.app import Daemon

SHIPPED = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"


async def _nothing() -> None:
    return None


def _daemon_without_devices(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Daemon:
    daemon = Daemon(load_config(SHIPPED), status_path=tmp_path / "status.json")
    for device in (daemon.gimbal, daemon.fc, daemon.frames):
        monkeypatch.setattr(device, "start", _nothing)
        monkeypatch.setattr(device, "stop", _nothing)
    monkeypatch.setattr(daemon, "_spawn", lambda name, body: None)
    monkeypatch.setattr(app, "freeze_startup_heap", lambda: None)
    return daemon


@pytest.mark.parametrize("before_s", [0.005, 0.0002])
def test_the_switch_interval_is_lowered_while_running_and_restored(tmp_path, monkeypatch, before_s):
    daemon = _daemon_without_devices(tmp_path, monkeypatch)
    saved = sys.getswitchinterval()
    sys.setswitchinterval(before_s)
    try:

        async def main() -> float:
            await daemon.start()
            running = sys.getswitchinterval()
            await daemon.stop()
            return running

        running_s = asyncio.run(main())
        after_s = sys.getswitchinterval()
    finally:
        sys.setswitchinterval(saved)
    # Lowered to the daemon's bound, never raised above an embedding program's own setting.
    assert running_s == pytest.approx(min(before_s, app._GIL_SWITCH_INTERVAL_S), abs=1e-6)  # kept in us
    assert running_s <= 0.001 + 1e-9
    assert after_s == pytest.approx(before_s, abs=1e-6)
