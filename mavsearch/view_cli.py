"""``mavsearch view DIR``: replay a finished run in the browser, with a time slider.

DIR is a ``simulate``, ``fly`` or ``demo`` output directory; the page is the
live map's (mavsearch/web), fed every step at once: from a flight, its
flight.jsonl (positions, headings, plans, detections, exchanges, links, the
uncertainty and target-probability maps, failures, as the live page showed
them; a killed flight too); from ``simulate``, tracks.csv and timeline.csv
(:mod:`mavsearch.web.replay`).  Serves until Ctrl-C.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
from pathlib import Path

from mavsearch.fly.cli import add_web

EXAMPLES = """\
examples:
  mavsearch simulate demo --out out/demo && mavsearch view out/demo   # http://127.0.0.1:8765/
  mavsearch view out/fly --web 0.0.0.0:8080                           # for other machines too
"""

DEFAULT_ADDRESS = "127.0.0.1:8765"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", type=Path,
                        help="a simulate/fly/demo output directory")
    add_web(parser, DEFAULT_ADDRESS, f"where to serve the page (default {DEFAULT_ADDRESS}, "
                                     "loopback only; 0.0.0.0:PORT listens on every interface)")


async def _serve(args: argparse.Namespace) -> None:
    from mavsearch.web.frames import setup_of
    from mavsearch.web.replay import replay_of
    from mavsearch.web.server import make_app, parse_address, serving

    host, port = parse_address(args.web)
    scenario, frames = replay_of(args.dir)
    app = make_app(setup_of(scenario, "replay", args.tiles), replay=frames)
    async with serving(app, host, port) as url:
        print(f"replay of {args.dir}: {url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        await asyncio.Event().wait()


def run(args: argparse.Namespace) -> int:
    from mavsearch.web.server import aiohttp_web, parse_address

    parse_address(args.web)
    aiohttp_web()
    with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C is how a replay ends
        asyncio.run(_serve(args))
    return 0
