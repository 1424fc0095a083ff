"""fly's link and signing on a real UDP socket: what the vehicle signs, and how, is counted;
``require_signed`` drops what is unsigned or signed with another key."""

from __future__ import annotations

import asyncio
import socket
import time

import pytest
from emulator_harness import free_port_base

from mavsearch.fly.link import VehicleLink, mavlink, parse_url

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _heartbeat(key: bytes | None) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
    return bytes(mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3).pack(mav))


def _seen(link: VehicleLink) -> int:
    c = link.counters
    return c.signed + c.bad_signature + c.unsigned + c.signed_unchecked


async def _send_and_wait(link: VehicleLink, port: int, frames: list[bytes]) -> None:
    target = _seen(link) + len(frames)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for f in frames:
            s.sendto(f, ("127.0.0.1", port))
    deadline = time.monotonic() + 30
    while _seen(link) < target:
        assert time.monotonic() < deadline, "the datagrams never arrived"
        await asyncio.sleep(0.01)


@pytest.mark.parametrize("require", [False, True])
def test_signing_is_counted_and_required_signing_drops_the_rest(require: bool) -> None:
    async def main() -> None:
        port = free_port_base(1)
        link = VehicleLink(parse_url(f"udpin:127.0.0.1:{port}"), signing_key=KEY,
                           require_signed=require)
        link.open()
        try:
            await _send_and_wait(link, port, [_heartbeat(None), _heartbeat(OTHER)])
            assert (link.counters.unsigned, link.counters.bad_signature) == (1, 1)
            assert (link.heartbeat is None) == require
            assert link.signing_problem is not None and "another key" in link.signing_problem
            await _send_and_wait(link, port, [_heartbeat(KEY)])
            assert link.counters.signed == 1 and link.heartbeat is not None
            assert link.signing_problem is None  # it does sign with our key
        finally:
            link.close()

    asyncio.run(main())


def test_without_a_key_a_signing_vehicle_is_named() -> None:
    async def main() -> None:
        port = free_port_base(1)
        link = VehicleLink(parse_url(f"udpin:127.0.0.1:{port}"))
        link.open()
        try:
            await _send_and_wait(link, port, [_heartbeat(KEY)])
            assert link.counters.signed_unchecked == 1 and link.heartbeat is not None
            assert link.signing_problem is not None
            assert "fly has no key" in link.signing_problem
        finally:
            link.close()

    asyncio.run(main())
