"""The operator page: aiohttp on 127.0.0.1 (by default), the page and its vendored chart library
from ``static/``, a WebSocket that pushes the hub's frame at ``rate_hz`` (50 Hz), and, only when a
command token is configured, ``POST /api/command`` for enable, disable, reset and controller.

Commands: refused with 403 when no token is configured (the page is read-only), with 401 when the
request's ``Authorization: Bearer <token>`` is missing or wrong (compared in constant time,
``hmac.compare_digest``), so a page open in some browser cannot command the machine by itself.
Requests whose Host header names neither this server's address nor localhost are refused (a DNS
rebinding page would otherwise reach a loopback server) while the server listens on loopback.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import logging
from pathlib import Path

from aiohttp import WSMsgType, web

from daemon.net.messages import dumps
from daemon.viz.hub import Hub

STATIC = Path(__file__).with_name("static")
COMMANDS = ("enable", "disable", "reset", "controller")
LOOPBACK = ("127.0.0.1", "localhost", "::1")
log = logging.getLogger("hydrotrack.viz")


class WebServer:
    def __init__(self, hub: Hub, client, *, host: str = "127.0.0.1", port: int = 8766, token: str | None = None,
                 rate_hz: float = 50.0, foxglove_url: str | None = None) -> None:
        self.hub = hub
        self.client = client
        self.host = host
        self.port = port
        self.token = token or None
        self.period_s = 1.0 / rate_hz
        self.foxglove_url = foxglove_url
        self.last_frame: dict = {}
        self.clients: set[web.WebSocketResponse] = set()
        self._runner: web.AppRunner | None = None
        self._task: asyncio.Task | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    # -- app --------------------------------------------------------------------------------------
    def app(self) -> web.Application:
        app = web.Application(middlewares=[self._host_check])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/state", self._state)
        app.router.add_post("/api/command", self._command)
        app.router.add_static("/static/", STATIC, show_index=False)
        return app

    @web.middleware
    async def _host_check(self, request: web.Request, handler):
        host = (request.host or "").rsplit(":", 1)[0].strip("[]")
        if self.host in LOOPBACK and host not in LOOPBACK:
            return web.json_response({"ok": False, "error": f"unexpected Host {request.host!r}"}, status=421)
        return await handler(request)

    async def start(self) -> None:
        self._runner = web.AppRunner(self.app(), access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]  # the bound port when 0 was asked for
        self._task = asyncio.create_task(self._push())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        for ws in list(self.clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # -- handlers ---------------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html")

    def _hello(self) -> dict:
        return {"type": "hello", "axes": list(self.hub.axes), "commands": self.token is not None,
                "foxglove_url": self.foxglove_url, "machine": self.client.keys.machine, "rate_hz": 1.0 / self.period_s}

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response({**self._hello(), "frame": self.last_frame})

    async def _ws(self, request: web.Request) -> web.WebSocketResponse:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        await ws.send_str(json.dumps(self._hello()))
        self.clients.add(ws)
        try:
            async for msg in ws:  # the page sends nothing we act on: commands go by POST with the token
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self.clients.discard(ws)
        return ws

    async def _command(self, request: web.Request) -> web.Response:
        if self.token is None:
            return web.json_response({"ok": False, "error": "read-only: this viz has no command token "
                                                            "(start it with --token-file)"}, status=403)
        given = request.headers.get("Authorization", "")
        scheme, _, value = given.partition(" ")
        if scheme != "Bearer" or not hmac.compare_digest(value.encode(), self.token.encode()):
            return web.json_response({"ok": False, "error": "missing or wrong command token"}, status=401)
        try:
            body = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            return web.json_response({"ok": False, "error": "the body must be a JSON object"}, status=400)
        if not isinstance(body, dict) or body.get("name") not in COMMANDS:
            return web.json_response({"ok": False, "error": f"name must be one of {', '.join(COMMANDS)}"}, status=400)
        name = body["name"]
        args: dict = {}
        if body.get("axis"):
            if body["axis"] not in self.hub.axes:
                return web.json_response({"ok": False, "error": f"unknown axis {body['axis']!r}"}, status=400)
            args["axis"] = body["axis"]
        if name == "controller":
            if body.get("kind") not in ("pd", "afc"):
                return web.json_response({"ok": False, "error": "controller kind must be pd or afc"}, status=400)
            args["kind"] = body["kind"]
        log.info("command from the operator page: %s %s", name, args)
        try:
            reply = await asyncio.get_running_loop().run_in_executor(None, self.client.command, name, args or None)
        except Exception as exc:  # noqa: BLE001 - NoReply and friends: say it, do not crash the page server
            return web.json_response({"ok": False, "error": str(exc)}, status=504)
        return web.json_response(reply, status=200 if reply.get("ok") else 409)

    # -- push -------------------------------------------------------------------------------------
    async def _push(self) -> None:
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += self.period_s
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if loop.time() - next_t > 1.0:
                next_t = loop.time()  # fell far behind (suspended): do not burst
            frame = self.hub.frame()
            self.last_frame = frame
            if not self.clients:
                continue
            text = dumps(frame).decode()  # NaN/inf as null: the page parses JSON, which has neither
            for ws in list(self.clients):
                if ws.closed:
                    self.clients.discard(ws)
                    continue
                try:
                    await ws.send_str(text)
                except (ConnectionError, RuntimeError):
                    self.clients.discard(ws)

