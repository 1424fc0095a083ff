"""The fly driver's MAVLink pieces against the real emulator over loopback UDP.

Handshake helper, mission upload (plain, under 20 % datagram loss), commands
(ACCEPTED, UNSUPPORTED), a parameter set, garbage counted without dying.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import pytest

from mavsearch.fly import commands, mission_protocol
from mavsearch.fly.autopilots import Px4, dialect_for
from mavsearch.fly.craft import Craft
from mavsearch.fly.handshake import Expectations, HandshakeTimeout, request
from mavsearch.fly.link import VehicleLink, mavlink, parse_url

HOME = (47.397742, 8.545594)


async def _connect(port: int) -> tuple[VehicleLink, Expectations]:
    link = VehicleLink(parse_url(f"udpin:127.0.0.1:{port}"))
    exp = Expectations()
    link.listeners.append(exp.feed)
    link.open()
    assert await link.wait_heartbeat(10.0), "no heartbeat"
    return link, exp


async def _download(link: VehicleLink, exp: Expectations) -> list[Any]:
    """A download client written with the same helper: proves it serves any handshake."""
    target = link.sysid or 0
    count = await request(
        exp, lambda _n: link.send(link.mav.mission_request_list_encode(target, 1, 0)),
        "MISSION_COUNT", timeout_s=0.5, retries=6)
    items = []
    for seq in range(count.count):
        items.append(await request(
            exp, lambda _n, s=seq: link.send(link.mav.mission_request_int_encode(target, 1, s, 0)),
            "MISSION_ITEM_INT", {"seq": seq}, timeout_s=0.5, retries=6))
    link.send(link.mav.mission_ack_encode(target, 1, mavlink.MAV_MISSION_ACCEPTED, 0))
    return items


def _plan(n: int) -> list[mission_protocol.MissionItem]:
    items = []
    for i in range(n):
        items.append(mission_protocol.change_speed(15.0 + i))
        items.append(mission_protocol.waypoint(HOME[0] + 0.001 * i, HOME[1] + 0.002 * i, 50.0 + i))
    return items


def test_upload_round_trip_commands_and_params(emulator_factory: Any) -> None:
    emu = emulator_factory(vehicles=1, speed=20.0)

    async def main() -> None:
        link, exp = await _connect(emu.gcs_ports[0])
        try:
            hb = link.heartbeat
            assert link.sysid == 1
            assert isinstance(dialect_for(hb.autopilot, hb.type), Px4)
            items = _plan(4)
            res = await mission_protocol.upload_mission(link, items)
            assert res.items == 8
            back = await _download(link, exp)
            assert [m.command for m in back] == [i.command for i in items]
            wps = [m for m in back if m.command == mavlink.MAV_CMD_NAV_WAYPOINT]
            assert [m.x for m in wps] == [round(i.lat * 1e7) for i in items[1::2]]
            assert [m.z for m in wps] == pytest.approx([i.alt for i in items[1::2]])
            await mission_protocol.set_current(link, exp, 2)
            assert await commands.command_long(link, exp, *Px4().arm()) == \
                mavlink.MAV_RESULT_ACCEPTED
            # A command nobody implements: the result comes back, and check= raises it.
            unsupported = 31999
            got = await commands.command_long(link, exp, unsupported, check=False)
            assert got == mavlink.MAV_RESULT_UNSUPPORTED
            with pytest.raises(commands.CommandFailed, match="UNSUPPORTED"):
                await commands.command_long(link, exp, unsupported)
            value = await commands.param_set(link, exp, "NAV_LOITER_RAD", 33.0)
            assert value == pytest.approx(33.0)
        finally:
            link.close()

    asyncio.run(main())


def test_upload_survives_loss_and_garbage_is_counted(emulator_factory: Any, control: Any) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=1, speed=20.0)
    assert control(emu, cmd="loss", vehicle=1, rate=0.2)["ok"]

    async def main() -> None:
        link, exp = await _connect(emu.gcs_ports[0])
        try:
            for _ in range(3):
                res = await mission_protocol.upload_mission(link, _plan(6), timeout_s=0.2,
                                                            retries=8)
                assert res.items == 12
            back = await _download(link, exp)
            assert len(back) == 12
            # Corrupted datagrams from the vehicle: counted as garbage, the link lives on.
            assert control(emu, cmd="restore", vehicle=1)["ok"]
            assert control(emu, cmd="corrupt", vehicle=1, rate=1.0, direction="up")["ok"]
            await asyncio.sleep(1.0)
            assert link.counters.garbage > 0
            assert control(emu, cmd="restore", vehicle=1)["ok"]
            seen = link.counters.received
            await asyncio.sleep(0.5)
            assert link.counters.received > seen
        finally:
            link.close()

    asyncio.run(main())


def test_handshake_times_out_and_craft_reads_telemetry(emulator_factory: Any) -> None:
    emu = emulator_factory(vehicles=1, speed=20.0)

    async def main() -> None:
        link, exp = await _connect(emu.gcs_ports[0])
        try:
            with pytest.raises(HandshakeTimeout):
                await request(exp, None, "MISSION_ACK", {"type": 99}, timeout_s=0.05, retries=1)
            from mavsearch.core.agent import Agent
            from mavsearch.scenario import load_scenario

            sc = load_scenario("missions/demo.toml")
            craft = Craft(0, link, Agent(0, sc), dialect=Px4())
            craft.attach()
            await asyncio.wait_for(craft.got_position.wait(), 5.0)
            pos = craft.position
            assert pos is not None and math.isfinite(pos.lat)
            assert abs(pos.lat - HOME[0]) < 0.1 and abs(pos.lon - HOME[1]) < 0.1
            await asyncio.sleep(1.2)  # one heartbeat at 1 Hz of vehicle time is enough
            assert craft.mode.startswith("AUTO.") or craft.mode in ("MANUAL", "POSCTL")
            # ATTITUDE, VFR_HUD ... are read off the socket but never decoded.
            assert link.counters.skipped > link.counters.received > 0
        finally:
            link.close()

    asyncio.run(main())


def test_unused_telemetry_is_recognised_from_the_raw_datagram() -> None:
    from mavsearch.fly.link import unused_telemetry

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    attitude = mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    heartbeat = mavlink.MAVLink_heartbeat_message(1, 12, 0, 0, 3, 3).pack(mav)
    assert unused_telemetry(attitude)
    assert not unused_telemetry(heartbeat)
    assert not unused_telemetry(attitude + heartbeat)  # two frames: parsed as they are
    assert not unused_telemetry(attitude[:-1])  # truncated: the parser counts it
    assert not unused_telemetry(b"")
    mav.signing.secret_key = bytes(32)
    mav.signing.sign_outgoing = True
    signed = mavlink.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(mav)
    assert len(signed) == len(attitude) + 13 and unused_telemetry(signed)


def test_a_nudge_repeats_the_asked_item_and_pushes_the_next() -> None:
    up = mission_protocol.Upload(_plan(2), (1, 1), (255, 190))
    assert [m.get_type() for m in up.nudge()] == ["MISSION_COUNT"]  # nothing asked yet
    req = mavlink.MAVLink_mission_request_int_message(255, 190, 0, 0)
    up.handle(req)
    assert [m.seq for m in up.nudge()] == [0, 1]  # item 0 again, and item 1 unasked
    for seq in (2, 3):
        r = mavlink.MAVLink_mission_request_int_message(255, 190, seq, 0)
        up.handle(r)
    assert [m.seq for m in up.nudge()] == [3]  # the last: its MISSION_ACK was lost
    up.handle(mavlink.MAVLink_mission_ack_message(255, 190, mavlink.MAV_MISSION_ACCEPTED, 0))
    assert up.outcome == mission_protocol.ACCEPTED  # item 1 went out pushed, not asked


def test_uploads_in_vehicle_time_through_thirty_percent_loss_each_way(
        emulator_factory: Any, control: Any) -> None:
    """The search's uploads (vehicle-time patience, nudges): each confirmed, and what the
    vehicle holds is the last mission sent."""
    emu = emulator_factory("--control-port", "0", vehicles=1, speed=20.0)
    assert control(emu, cmd="loss", vehicle=1, rate=0.3)["ok"]

    async def main() -> None:
        link, exp = await _connect(emu.gcs_ports[0])
        try:
            resent = 0
            for n in (3, 4, 5, 6):
                res = await mission_protocol.upload_mission(link, _plan(n), vehicle_s=3.0,
                                                            nudge_s=0.1)
                assert res.items == 2 * n
                resent += res.resent
            assert resent > 0  # the loss was paid for in nudges, not restarts
            assert control(emu, cmd="restore", vehicle=1)["ok"]
            back = await _download(link, exp)
            assert len(back) == 12 and back[-1].x == round(_plan(6)[-1].lat * 1e7)
        finally:
            link.close()

    asyncio.run(main())
