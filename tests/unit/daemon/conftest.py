"""Shared fixtures of the daemon's unit tests."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from pbvs_companion.config import PbvsConfig, load_config
from pbvs_companion.daemon import app
from pbvs_companion.daemon.app import Daemon

SHIPPED_CONFIG = Path(__file__).resolve().parents[3] / "config" / "pbvs.toml"


async def _nothing() -> None:
    return None


@pytest.fixture
def daemon_without_devices(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Callable[..., Daemon]:
    """A factory of daemons (the shipped config, or ``config``) whose gimbal, FC and camera neither
    start nor stop and whose tasks are not spawned: what ``start()``/``stop()`` do to the process."""

    def make(config: PbvsConfig | None = None) -> Daemon:
        daemon = Daemon(config or load_config(SHIPPED_CONFIG), status_path=tmp_path / "status.json")
        for device in (daemon.gimbal, daemon.fc, daemon.frames):
            monkeypatch.setattr(device, "start", _nothing)
            monkeypatch.setattr(device, "stop", _nothing)
        monkeypatch.setattr(daemon, "_spawn", lambda name, body: None)
        monkeypatch.setattr(app, "freeze_startup_heap", lambda: None)
        return daemon

    return make
