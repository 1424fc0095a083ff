"""``fly``/``demo --web``: the page, fed a few frames a second from the runner's state."""

from __future__ import annotations

import asyncio
import contextlib
import sys
from collections.abc import AsyncIterator
from typing import Any

from mavsearch.web.frames import live_frame, setup_of
from mavsearch.web.server import Broadcaster, make_app, parse_address, serving

FRAMES_PER_S = 3.0  # whatever the speed-up: the browser needs no more


@contextlib.asynccontextmanager
async def live_map(runner: Any, address: str, tiles: str | None = None) -> AsyncIterator[str]:
    """Serve the live map while the block runs (the flight); yields the URL."""
    host, port = parse_address(address)
    hub = Broadcaster()
    app = make_app(setup_of(runner.scenario, "live", tiles), hub)
    async with serving(app, host, port) as url:
        print(f"live map: {url}", file=sys.stderr, flush=True)

        async def publish() -> None:
            failed = False
            while True:
                if hub.clients:
                    try:
                        hub.publish(live_frame(runner))
                    except Exception as exc:  # the map must never stop the flight
                        if not failed:
                            print(f"live map: frame failed ({exc!r})", file=sys.stderr)
                        failed = True
                await asyncio.sleep(1.0 / FRAMES_PER_S)

        task = asyncio.create_task(publish())
        try:
            yield url
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            if hub.clients:
                with contextlib.suppress(Exception):
                    hub.publish(live_frame(runner))  # the end state, for whoever watches
