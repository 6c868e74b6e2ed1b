"""The operator page's server over loopback with a stand-in source: what a browser may ask, and
what it may not (bad input refused, counted, nothing else affected)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

import aiohttp
import pytest

from pbvs_companion.config.ui import UiConfig
from pbvs_companion.ui.server import MAX_REQUEST_BYTES, WebUi

pytestmark = pytest.mark.integration


class Source:
    """The PageSource protocol, recording the commands it is given."""

    def __init__(self, record_dir: Path | None) -> None:
        self.record_dir = record_dir
        self.commands: list[tuple[str, str]] = []
        self.images = 0

    def state(self) -> dict[str, Any]:
        return {"t_unix_s": time.time(), "mode": "TRACK", "horiz_accuracy_m": float("nan")}

    def site(self) -> dict[str, Any]:
        return {"landmarks": []}

    def track(self) -> dict[str, Any]:
        return {"pbvs": [], "gnss": []}

    def image_job(self):
        self.images += 1
        return lambda: b"\xff\xd8jpeg" + bytes([self.images])

    def execute(self, action: str, source: str) -> dict[str, Any]:
        self.commands.append((action, source))
        return {"accepted": action == "engage", "action": action, "text": "ok"}


@contextlib.asynccontextmanager
async def served(source: Source, token: str | None = None, **config: Any) -> AsyncIterator[tuple[WebUi, str]]:
    ui = WebUi(source, UiConfig(listen="127.0.0.1:0", state_rate_hz=10.0, image_rate_hz=5.0, **config), token=token)
    await ui.start()
    try:
        # unsafe: keep cookies from an IP address, as a browser does.
        async with aiohttp.ClientSession(cookie_jar=aiohttp.CookieJar(unsafe=True)) as session:
            ui.session = session  # type: ignore[attr-defined]
            yield ui, f"http://127.0.0.1:{ui.port}"
    finally:
        await ui.stop()


async def test_page_assets_state_and_commands_over_the_websocket(tmp_path):
    source = Source(tmp_path)
    async with served(source) as (ui, base):
        s = ui.session  # type: ignore[attr-defined]
        async with s.get(base + "/") as r:
            assert r.status == 200
            assert "static/app.js" in await r.text()
            assert "default-src 'self'" in r.headers["Content-Security-Policy"]
            assert "frame-ancestors 'self'" in r.headers["Content-Security-Policy"]  # no clickjacking
        for name in ("app.js", "style.css"):
            async with s.get(f"{base}/static/{name}") as r:
                assert r.status == 200
        async with s.get(base + "/api/state") as r:
            state = await r.json()
            assert state["mode"] == "TRACK"
            assert state["horiz_accuracy_m"] is None  # NaN is no JSON
        async with s.ws_connect(base + "/ws") as ws:
            first = json.loads((await ws.receive(timeout=2.0)).data)
            assert first["type"] == "state"
            t0 = time.monotonic()
            pushes = []
            while time.monotonic() - t0 < 1.0:
                msg = json.loads((await ws.receive(timeout=2.0)).data)
                pushes.append(msg)
            assert len(pushes) >= 5  # 10 Hz asked; at least the 2 Hz under any load
            await ws.send_str(json.dumps({"type": "command", "action": "engage", "id": 7}))
            while (msg := json.loads((await ws.receive(timeout=2.0)).data))["type"] != "ack":
                pass
            assert msg == {"type": "ack", "id": 7, "accepted": True, "action": "engage", "text": "ok"}
            await asyncio.sleep(0.5)
            async with s.get(base + "/api/image.jpg") as r:
                assert r.status == 200
                assert (await r.read()).startswith(b"\xff\xd8")
        assert source.commands == [("engage", "web 127.0.0.1")]


async def test_bad_input_is_refused_and_the_page_carries_on(tmp_path):
    (tmp_path / "flight-1.pbvsrec").write_bytes(b"x" * 10)
    secret = tmp_path.parent / "secret.txt"
    secret.write_text("not yours")
    (tmp_path / "link.pbvsrec").symlink_to(secret)
    source = Source(tmp_path)
    async with served(source) as (ui, base):
        s = ui.session  # type: ignore[attr-defined]
        async with s.get(base + "/recordings") as r:
            names = [f["name"] for f in (await r.json())["recordings"]]
            assert "flight-1.pbvsrec" in names
        async with s.get(base + "/recordings/flight-1.pbvsrec") as r:
            assert r.status == 200
            assert await r.read() == b"x" * 10
        for path in (
            "/recordings/..%2Fsecret.txt",
            "/recordings/%2E%2E%2Fsecret.txt",
            "/recordings/link.pbvsrec",
            "/recordings/.hidden",
            "/static/..%2F..%2Fserver.py",
            "/static/server.py",
        ):
            async with s.get(base + path) as r:
                assert r.status in (400, 404), path
                assert b"not yours" not in await r.read()
        # A huge command body, a command that is not JSON, one from another origin.
        async with s.post(
            base + "/api/command", data=b"{" * (MAX_REQUEST_BYTES + 10), headers={"Content-Type": "application/json"}
        ) as r:
            assert r.status == 413
        async with s.post(base + "/api/command", data="engage", headers={"Content-Type": "text/plain"}) as r:
            assert r.status == 415
        async with s.post(
            base + "/api/command", json={"action": "engage"}, headers={"Origin": "http://evil.example"}
        ) as r:
            assert r.status == 403
        with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
            await s.ws_connect(base + "/ws", headers={"Origin": "http://evil.example"})
        assert refused.value.status == 403
        assert ui.refused.total >= 10
        async with s.get(base + "/api/state") as r:
            assert r.status == 200
    assert source.commands == []


async def test_malformed_websocket_messages_are_answered_and_counted(tmp_path):
    source = Source(None)
    async with served(source) as (ui, base):
        s = ui.session  # type: ignore[attr-defined]
        async with s.ws_connect(base + "/ws") as ws:
            for bad in ("not json", "[1, 2]", json.dumps({"type": "command"}), json.dumps({"type": "x", "action": 3})):
                await ws.send_str(bad)
            await ws.send_bytes(b"\x00\x01")
            errors = 0
            while errors < 5:
                msg = json.loads((await ws.receive(timeout=2.0)).data)
                errors += msg["type"] == "error"
            # A message over the limit closes this socket only (1009), nothing else.
            await ws.send_str("x" * 5000)
            closed = await ws.receive(timeout=2.0)
            assert closed.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.CLOSING)
        assert ws.close_code == 1009
        assert ui.refused.total >= 5
        async with s.ws_connect(base + "/ws") as ws2:
            assert json.loads((await ws2.receive(timeout=2.0)).data)["type"] == "state"
    assert source.commands == []


async def test_token_beyond_loopback_and_client_limit(tmp_path):
    source = Source(None)
    token = "t" * 24
    async with served(source, token=token, max_clients=1) as (ui, base):
        s = ui.session  # type: ignore[attr-defined]
        async with s.get(base + "/api/state") as r:
            assert r.status == 401
        async with s.get(base + "/api/state?token=wrong") as r:
            assert r.status == 401
        async with s.get(base + "/register_service") as r:
            assert r.status == 200  # BlueOS's discovery needs no token; it tells nothing private
            assert (await r.json())["name"] == "PBVS companion"
        async with s.get(f"{base}/?token={token}") as r:
            assert r.status == 200
            assert r.cookies["pbvs_token"].value == token
            assert "frame-ancestors *" in r.headers["Content-Security-Policy"]  # BlueOS frames it
        async with s.get(base + "/api/state") as r:  # the cookie from now on
            assert r.status == 200
        async with s.ws_connect(base + "/ws"):
            with pytest.raises(aiohttp.WSServerHandshakeError) as refused:
                await s.ws_connect(base + "/ws")
            assert refused.value.status == 503


async def test_stop_does_not_wait_on_a_silent_browser():
    """The daemon has 2 s from SIGTERM to exit: a page that never answers the close must not hold it."""
    ui = WebUi(Source(None), UiConfig(listen="127.0.0.1:0"))
    await ui.start()
    reader, writer = await asyncio.open_connection("127.0.0.1", ui.port)
    writer.write(
        b"GET /ws HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    await writer.drain()
    assert (await reader.readline()).startswith(b"HTTP/1.1 101")
    for _ in range(100):
        if ui.clients:
            break
        await asyncio.sleep(0.02)
    assert ui.clients == 1
    t0 = time.monotonic()
    await ui.stop()  # the raw socket reads nothing and never answers the close
    assert time.monotonic() - t0 < 2.0
    writer.close()
