"""The page's server: aiohttp, the static page, ``/api/setup``, ``/api/replay`` and ``/ws``.

Live frames go through :class:`Broadcaster`: each browser has a queue of at
most :data:`QUEUE_FRAMES` frames, and a new frame pushes the oldest out, so a
slow or vanished browser costs one dropped frame and never holds up whoever
publishes (the planner's event loop).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from mavsearch.errors import UsageError

STATIC = Path(__file__).resolve().parent / "static"
QUEUE_FRAMES = 2
DEFAULT_HOST = "127.0.0.1"


def aiohttp_web() -> Any:
    try:
        from aiohttp import web
    except ImportError:
        raise UsageError("the web map needs aiohttp: pip install 'mavsearch[web]'") from None
    return web


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host defaults to loopback only."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        raise UsageError(f"--web {text}: expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765") from None
    if not 0 <= number <= 65535:
        raise UsageError(f"--web {text}: port must be 0..65535")
    return host, number


class Broadcaster:
    """Frames to every connected browser, newest first, never waiting for one."""

    def __init__(self) -> None:
        self.clients: set[asyncio.Queue[str]] = set()
        self.dropped = 0
        self.sent = 0
        self.last: str | None = None

    def publish(self, frame: dict[str, Any]) -> None:
        text = json.dumps(frame, separators=(",", ":"), allow_nan=False)
        self.last = text
        for q in self.clients:
            if q.full():
                q.get_nowait()
                self.dropped += 1
            q.put_nowait(text)

    def subscribe(self) -> asyncio.Queue[str]:
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=QUEUE_FRAMES)
        if self.last is not None:
            q.put_nowait(self.last)
        self.clients.add(q)
        return q


def make_app(setup: dict[str, Any], hub: Broadcaster | None = None,
             replay: list[dict[str, Any]] | None = None) -> Any:
    web = aiohttp_web()

    async def index(_request: Any) -> Any:
        return web.FileResponse(STATIC / "index.html")

    async def get_setup(_request: Any) -> Any:
        return web.json_response(setup)

    async def get_replay(_request: Any) -> Any:
        return web.json_response(replay or [])

    async def socket(request: Any) -> Any:
        ws = web.WebSocketResponse(heartbeat=10.0)
        await ws.prepare(request)
        if hub is None:
            await ws.close()
            return ws
        q = hub.subscribe()
        try:
            while not ws.closed:
                await ws.send_str(await q.get())
                hub.sent += 1
        except (ConnectionError, RuntimeError):
            pass  # the browser went away
        finally:
            hub.clients.discard(q)
        return ws

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/api/setup", get_setup)
    app.router.add_get("/api/replay", get_replay)
    app.router.add_get("/ws", socket)
    app.router.add_static("/static/", STATIC)
    return app


@contextlib.asynccontextmanager
async def serving(app: Any, host: str, port: int) -> AsyncIterator[str]:
    """Serve ``app`` on host:port while the block runs; yields the page's URL."""
    web = aiohttp_web()
    runner = web.AppRunner(app, handle_signals=False)
    await runner.setup()
    site = web.TCPSite(runner, host, port)
    try:
        await site.start()
    except OSError as exc:
        await runner.cleanup()
        raise UsageError(f"--web {host}:{port}: cannot listen ({exc.strerror or exc})") from None
    bound = runner.addresses[0][1] if port == 0 and runner.addresses else port
    try:
        yield f"http://{host}:{bound}/"
    finally:
        with contextlib.suppress(Exception):
            await asyncio.wait_for(runner.cleanup(), 5.0)
