"""Cost of the emulator's links: Link.send / Link.receive per message, and the radio.

    python benchmarks/bench_links.py [--n 20000] [--markdown]

Prints a table of CPU microseconds per message (process time; one core, no I/O): the pure
sans-IO cost that every datagram pays on top of the socket, with and without
signing, with faults active, and the radio's relay to k receivers.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere, uninstalled

from tables import markdown

from mavsearch.geo import GridGeo
from mavsearch.protocol import RADIO_TX
from sim_autopilot.links import Link, Window
from sim_autopilot.radio import Radio
from sim_autopilot.tunnel import tunnel
from sim_autopilot.vehicle import Vehicle, VehicleConfig

KEY = bytes(range(32))


def per_call_us(fn: Callable[[int], Any], n: int) -> float:
    """CPU microseconds per call (process time: the machine's load is not in it)."""
    fn(min(n, 200))  # warm up
    t = time.process_time()
    fn(n)
    return (time.process_time() - t) / n * 1e6


def position() -> M.MAVLink_message:
    return M.MAVLink_global_position_int_message(1000, 473977420, 85455940, 588000, 100000,
                                                 100, -200, 0, 9000)


def bench_send(key: bytes | None, faulty: bool) -> Callable[[int], Any]:
    link = Link(1, signing_key=key)
    if faulty:
        link.faults.set("up", loss=0.1, corrupt=0.05, latency_s=0.05, jitter_s=0.01)
        link.faults.add_window(Window(1e9, None, cut=True), "up")
    msg = position()

    def run(n: int) -> None:
        for i in range(n):
            link.send(msg, i * 0.001)

    return run


def bench_receive(key: bytes | None) -> Callable[[int], Any]:
    gcs = M.MAVLink(None, 245, 190)
    if key is not None:
        gcs.signing.secret_key = key
        gcs.signing.sign_outgoing = True
        gcs.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    frames = []
    for _ in range(1000):
        frames.append(gcs.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0).pack(gcs))
        gcs.seq = (gcs.seq + 1) % 256
    link = Link(1, signing_key=key)

    def run(n: int) -> None:
        # Replays are rejected as stale once the 1000 fresh frames are used,
        # which costs the same checks; count only the first pass as "fresh".
        for i in range(n):
            link.receive(frames[i % 1000], i * 0.001)

    return run


def bench_radio(k: int) -> Callable[[int], Any]:
    geo = GridGeo(47.397742, 8.545594, 100.0)
    vehicles = {
        i + 1: Vehicle(VehicleConfig(i + 1, *geo.metres_to_latlon(100.0 * i, 0.0), 488.0, geo=geo),
                       0.0)
        for i in range(k + 1)
    }
    links = {i: Link(i) for i in vehicles}
    radio = Radio(vehicles, lambda s, m, t: len(links[s].send(m, t)), default_range_m=1e9)
    radio.install()
    msg = tunnel(RADIO_TX, bytes(120))

    def run(n: int) -> None:
        for i in range(n):
            vehicles[1].tunnel_hook(msg, i * 0.001)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=20000)
    parser.add_argument("--markdown", action="store_true")
    args = parser.parse_args()
    n = args.n
    rows = [
        ("send, unsigned", per_call_us(bench_send(None, False), n)),
        ("send, signed", per_call_us(bench_send(KEY, False), n)),
        ("send, loss+corrupt+latency+cut window", per_call_us(bench_send(None, True), n)),
        ("receive COMMAND_LONG, unsigned", per_call_us(bench_receive(None), n)),
        ("receive COMMAND_LONG, signed", per_call_us(bench_receive(KEY), n)),
        ("radio relay to 3 receivers (per TX)", per_call_us(bench_radio(3), n // 4)),
        ("radio relay to 19 receivers (per TX)", per_call_us(bench_radio(19), n // 20)),
    ]
    if args.markdown:
        print(markdown(("operation", "µs per call"), [(name, f"{us:.1f}") for name, us in rows],
                       left=1))
    else:
        width = max(len(r[0]) for r in rows)
        for name, us in rows:
            print(f"{name:<{width}}  {us:8.1f} us")


if __name__ == "__main__":
    main()
