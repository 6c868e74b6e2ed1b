"""The web page's server: static assets, live state over a WebSocket, the camera image, the
recordings and the operator's commands (docs/operator.md).

aiohttp runs in the daemon's own event loop: its handlers only read snapshots the daemon already
keeps, and the one costly step, the JPEG encode, runs in a worker thread. Everything a browser
sends is bounded (request and message sizes, client count) and checked; what is refused is
answered with an error and counted in a rate-limited log line, never raised into the daemon.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import hmac
import json
import logging
import re
import time
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

from aiohttp import WSMsgType, web

from pbvs_companion.config.ui import UiConfig, split_listen
from pbvs_companion.daemon.status import json_safe
from pbvs_companion.ratelog import ReasonLog

log = logging.getLogger("pbvs_companion.ui")

MAX_REQUEST_BYTES = 16 * 1024
MAX_WS_MESSAGE_BYTES = 1024
STOP_TIMEOUT_S = 0.5
STATIC_FILES = {"index.html": "text/html", "app.js": "text/javascript", "style.css": "text/css"}
RECORDING_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,200}$")
TOKEN_COOKIE = "pbvs_token"
# No inline script, nothing from elsewhere: the page works offline and cannot be made to load more.
_CSP = "default-src 'self'; img-src 'self' blob: data:; connect-src 'self'; frame-ancestors "
_SECURITY_HEADERS = {
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


class PageSource(Protocol):
    """What the page shows and does, as the daemon (or a test) provides it."""

    record_dir: Path | None

    def state(self) -> dict[str, Any]: ...
    def site(self) -> dict[str, Any]: ...
    def track(self) -> dict[str, Any]: ...
    def image_job(self) -> Callable[[], bytes | None] | None: ...
    def execute(self, action: str, source: str) -> dict[str, Any]: ...


def _now_ns() -> int:
    return time.monotonic_ns()


class WebUi:
    """The page ``config`` asks for: ``start()`` binds its ``listen`` address (port 0: any free
    port, see :attr:`port`); ``stop()`` closes it. ``token``: what a page must present (the
    contents of ``config.token_file``)."""

    def __init__(self, source: PageSource, config: UiConfig, *, token: str | None = None) -> None:
        self.source = source
        self.host, self.port = split_listen(config.listen)
        self._token = token
        self._state_period_s = 1.0 / config.state_rate_hz
        self._image_period_s = 1.0 / config.image_rate_hz if config.image_rate_hz > 0 else 0.0
        self._max_clients = config.max_clients
        self._clients: set[web.WebSocketResponse] = set()
        self._runner: web.AppRunner | None = None
        self._tasks: list[asyncio.Task[None]] = []
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="ui-image")
        self._jpeg: bytes | None = None
        self._jpeg_seq = 0
        self.refused = ReasonLog(log, "web requests refused")
        # With a token, its SameSite cookie keeps other sites out, and BlueOS frames the page;
        # without one (loopback), no other site may frame it or drive it (Origin checks).
        self._headers = {**_SECURITY_HEADERS, "Content-Security-Policy": _CSP + ("*" if token else "'self'")}
        self.pushes = 0

    # ----------------------------------------------------------------- lifecycle
    async def start(self) -> None:
        app = web.Application(client_max_size=MAX_REQUEST_BYTES, middlewares=[self._guard])
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/state", self._state)
        app.router.add_get("/api/site", self._site)
        app.router.add_get("/api/track", self._track)
        app.router.add_get("/api/image.jpg", self._image)
        app.router.add_post("/api/command", self._command)
        app.router.add_get("/recordings", self._recordings)
        app.router.add_get("/recordings/{name}", self._recording)
        app.router.add_get("/register_service", self._register_service)
        # A stop must not wait on browsers: the daemon has 2 s from SIGTERM to exit.
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=STOP_TIMEOUT_S)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server  # the bound port, for port 0
        if server is not None and server.sockets:
            self.port = server.sockets[0].getsockname()[1]
        self._tasks = [asyncio.create_task(self._push_loop(), name="ui-push")]
        if self._image_period_s:
            self._tasks.append(asyncio.create_task(self._image_loop(), name="ui-image"))
        log.info("operator page on http://%s:%d/", self.host, self.port)

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        self._tasks = []
        for ws in list(self._clients):
            with contextlib.suppress(Exception):
                await asyncio.wait_for(ws.close(), STOP_TIMEOUT_S)
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None
        self._pool.shutdown(wait=False, cancel_futures=True)

    @property
    def clients(self) -> int:
        return len(self._clients)

    # ----------------------------------------------------------------- checks
    def _refuse(self, request: web.Request, status: int, reason: str) -> web.Response:
        self.refused.add(f"{reason} ({status})", _now_ns())
        return web.json_response({"error": reason}, status=status, headers=self._headers)

    def _authorised(self, request: web.Request) -> bool:
        if self._token is None:
            return True
        offered = request.cookies.get(TOKEN_COOKIE) or request.query.get("token", "")
        auth = request.headers.get("Authorization", "")
        if auth.startswith("Bearer "):
            offered = auth[7:]
        return hmac.compare_digest(offered.encode(), self._token.encode())

    def _same_origin(self, request: web.Request) -> bool:
        """Without a token, a browser's Origin, where it sends one, must be this page's (with a
        token, its SameSite cookie does this job)."""
        origin = request.headers.get("Origin")
        if self._token is not None or origin is None:
            return True
        # A page's own script cannot set X-Forwarded-Host (nor any header on a WebSocket): a
        # proxy in front (BlueOS's, on the vehicle's loopback) names the host the browser used.
        hosts = {request.host, request.headers.get("X-Forwarded-Host", "")}
        return origin.split("://", 1)[-1] in hosts

    @web.middleware
    async def _guard(self, request: web.Request, handler: Callable[[web.Request], Any]) -> web.StreamResponse:
        if request.path != "/register_service" and not self._authorised(request):
            return self._refuse(request, 401, "no or wrong token")
        try:
            response = await handler(request)
        except web.HTTPRequestEntityTooLarge:
            return self._refuse(request, 413, "request too large")
        except web.HTTPNotFound:
            return self._refuse(request, 404, "not found")
        except web.HTTPMethodNotAllowed:
            return self._refuse(request, 405, "method not allowed")
        if isinstance(response, web.Response | web.FileResponse):
            for key, value in self._headers.items():
                response.headers.setdefault(key, value)
            if self._token is not None and request.query.get("token"):
                response.set_cookie(TOKEN_COOKIE, self._token, httponly=True, samesite="Strict")
        return response

    # ----------------------------------------------------------------- pages and data
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return await self._static_file("index.html")

    async def _static(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            return self._refuse(request, 404, "no such asset")
        return await self._static_file(name)

    async def _static_file(self, name: str) -> web.Response:
        body = resources.files("pbvs_companion.ui").joinpath("static", name).read_bytes()
        return web.Response(body=body, content_type=STATIC_FILES[name], charset="utf-8")

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.source.state(), dumps=_dumps)

    async def _site(self, request: web.Request) -> web.Response:
        return web.json_response(self.source.site(), dumps=_dumps)

    async def _track(self, request: web.Request) -> web.Response:
        return web.json_response(self.source.track(), dumps=_dumps)

    async def _image(self, request: web.Request) -> web.Response:
        if self._jpeg is None:
            return self._refuse(request, 404, "no camera image yet")
        return web.Response(body=self._jpeg, content_type="image/jpeg")

    async def _command(self, request: web.Request) -> web.Response:
        if not self._same_origin(request):
            return self._refuse(request, 403, "command from another origin")
        if request.content_type != "application/json":
            return self._refuse(request, 415, "commands are JSON")
        try:
            body = await request.json()
        except (ValueError, UnicodeDecodeError):
            return self._refuse(request, 400, "malformed JSON")
        action = body.get("action") if isinstance(body, dict) else None
        if not isinstance(action, str):
            return self._refuse(request, 400, "no action")
        result = self.source.execute(action, f"web {request.remote}")
        return web.json_response(result, status=200 if result.get("accepted") else 409, dumps=_dumps)

    async def _recordings(self, request: web.Request) -> web.Response:
        directory = self.source.record_dir
        files = []
        if directory is not None and directory.is_dir():
            for path in sorted(directory.iterdir()):
                if path.is_file() and RECORDING_NAME.match(path.name):
                    files.append({"name": path.name, "bytes": path.stat().st_size})
        return web.json_response({"recordings": files})

    async def _recording(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        directory = self.source.record_dir
        if directory is None or not RECORDING_NAME.match(name) or ".." in name:
            return self._refuse(request, 404 if directory is None else 400, "bad recording name")
        path = directory / name
        # Resolved, the file must still be in the directory itself (no symlink out of it).
        if not path.is_file() or path.resolve().parent != directory.resolve():
            return self._refuse(request, 404, "no such recording")
        return web.FileResponse(path, headers={"Content-Disposition": f'attachment; filename="{name}"'})

    async def _register_service(self, request: web.Request) -> web.Response:
        """BlueOS's helper discovers extensions by this (docs/blueos.md)."""
        return web.json_response(
            {
                "name": "PBVS companion",
                "description": "GNSS-denied positioning from a gimbal camera kept on a surveyed landmark",
                "icon": "mdi-crosshairs-gps",
                "company": "pbvs-companion",
                "version": "0.1.0",
                "webpage": "",
                "api": "/api/state",
                "works_in_relative_paths": True,
            }
        )

    # ----------------------------------------------------------------- live state
    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if not self._same_origin(request):
            return self._refuse(request, 403, "WebSocket from another origin")
        if len(self._clients) >= self._max_clients:
            return self._refuse(request, 503, "too many pages open")
        ws = web.WebSocketResponse(max_msg_size=MAX_WS_MESSAGE_BYTES, heartbeat=10.0, timeout=STOP_TIMEOUT_S)
        await ws.prepare(request)
        self._clients.add(ws)
        try:
            await ws.send_str(_dumps({"type": "state", **self.source.state()}))
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    await self._on_ws_text(ws, msg.data, request.remote or "?")
                elif msg.type == WSMsgType.BINARY:
                    self.refused.add("binary WebSocket message", _now_ns())
                    await ws.send_str(_dumps({"type": "error", "error": "text messages only"}))
                elif msg.type == WSMsgType.ERROR:
                    self.refused.add(f"WebSocket error: {ws.exception()}", _now_ns())
        finally:
            self._clients.discard(ws)
        if ws.close_code not in (None, 1000, 1001):
            self.refused.add(f"WebSocket closed {ws.close_code}", _now_ns())
        return ws

    async def _on_ws_text(self, ws: web.WebSocketResponse, data: str, remote: str) -> None:
        try:
            message = json.loads(data)
        except ValueError:
            message = None
        if (
            not isinstance(message, dict)
            or message.get("type") != "command"
            or not isinstance(message.get("action"), str)
        ):
            self.refused.add("malformed WebSocket message", _now_ns())
            await ws.send_str(_dumps({"type": "error", "error": 'expected {"type": "command", "action": ...}'}))
            return
        request_id = message.get("id")
        result = self.source.execute(message["action"], f"web {remote}")
        await ws.send_str(_dumps({"type": "ack", "id": request_id if isinstance(request_id, int) else None, **result}))

    async def _push_loop(self) -> None:
        loop = asyncio.get_running_loop()
        next_s = loop.time()
        while True:
            # On a fixed schedule: a late push does not delay the ones after it.
            next_s = max(next_s + self._state_period_s, loop.time())
            await asyncio.sleep(next_s - loop.time())
            if not self._clients:
                continue
            text = _dumps({"type": "state", "image_seq": self._jpeg_seq, **self.source.state()})
            for ws in list(self._clients):
                if ws.closed:
                    continue
                try:
                    await ws.send_str(text)
                    self.pushes += 1
                except (ConnectionError, RuntimeError):
                    self._clients.discard(ws)

    async def _image_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await asyncio.sleep(self._image_period_s)
            if not self._clients:
                continue
            job = self.source.image_job()
            if job is None:
                continue
            try:
                jpeg = await loop.run_in_executor(self._pool, job)
            except Exception as exc:  # a bad frame costs its image, never the page
                self.refused.add(f"image encode: {exc}", _now_ns())
                continue
            if jpeg is not None:
                self._jpeg = jpeg
                self._jpeg_seq += 1


def _dumps(value: Any) -> str:
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False, default=str)
