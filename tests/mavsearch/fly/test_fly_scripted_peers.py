"""fly's protocol functions against scripted PX4- and ArduPilot-like peers over loopback UDP.

One row per behaviour real autopilots showed (docs/architecture.md, "Real
autopilots"): the peer (tests/mavsearch/fly/scripted_peer.py) plays it, fly's
own functions are driven against it, and the row checks what the peer saw.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Awaitable, Callable
from typing import Any

import pytest
from emulator_harness import free_port_base
from scripted_peer import ARDUPILOT, HOME, Behaviour, UdpPeer

from mavsearch.core.agent import Agent
from mavsearch.fly import commands, dispatch, mission_protocol
from mavsearch.fly.autopilots import FLIGHT, TAKEOFF, dialect_for
from mavsearch.fly.craft import Craft
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.launch import (
    FlyError,
    arm_when_ready,
    await_fix,
    fit_speed,
    hold_params,
    restore_params,
)
from mavsearch.fly.link import VehicleLink, mavlink, parse_url
from mavsearch.fly.readiness import Readiness
from mavsearch.geo import distance_m
from mavsearch.scenario import load_scenario

SCENARIO = load_scenario("missions/demo.toml")
M = mavlink


def _plan(n: int = 3) -> list[mission_protocol.MissionItem]:
    items = []
    for i in range(n):
        items.append(mission_protocol.change_speed(10.0))
        items.append(mission_protocol.waypoint(HOME[0] + 1e-3 * i, HOME[1], 30.0))
    return items


async def _craft(port: int) -> Craft:
    link = VehicleLink(parse_url(f"udpin:127.0.0.1:{port}"))
    craft = Craft(0, link, Agent(0, SCENARIO))
    craft.attach()
    link.open()
    assert await link.wait_heartbeat(10.0), "no heartbeat from the scripted peer"
    hb = link.heartbeat
    craft.dialect = dialect_for(hb.autopilot, hb.type)
    await asyncio.wait_for(craft.got_position.wait(), 10.0)
    return craft


async def _wait(cond: Callable[[], bool], timeout_s: float = 20.0) -> None:
    for _ in range(int(timeout_s / 0.01)):
        if cond():
            return
        await asyncio.sleep(0.01)
    raise AssertionError("condition not met")


# ------------------------------------------------------------------ the rows


async def legacy_request(c: Craft, p: UdpPeer) -> None:
    """A freshly booted PX4 asks with MISSION_REQUEST: answered with MISSION_ITEM_INT."""
    res = await mission_protocol.upload_mission(c.link, _plan())
    assert res.items == 6 and p.peer.legacy_items == 0
    assert [m.get_type() for m in p.peer.items] == ["MISSION_ITEM_INT"] * 6
    assert p.peer.items[1].frame == M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


async def home_item0(c: Craft, p: UdpPeer) -> None:
    """ArduPilot keeps home at item 0: our first item is 1, home is in AMSL."""
    await dispatch.upload(c, _plan())
    items = p.peer.items
    assert len(items) == 7 and items[0].frame == M.MAV_FRAME_GLOBAL_INT
    assert items[0].z == pytest.approx(HOME[2], abs=0.5)
    assert items[1].command == M.MAV_CMD_DO_CHANGE_SPEED
    assert c.dialect.first_waypoint_seq() == 1


async def in_progress(c: Craft, p: UdpPeer) -> None:
    """IN_PROGRESS acks (longer apart than our timeout) extend the wait, no re-send."""
    result = await commands.send_command(c.link, c.expectations, commands.takeoff(30.0),
                                         timeout_s=0.3, retries=1)
    assert result == M.MAV_RESULT_ACCEPTED
    assert sum(m.command == M.MAV_CMD_NAV_TAKEOFF for m in p.peer.commands) == 1


async def invalid_sequence(c: Craft, p: UdpPeer) -> None:
    """A duplicate request answered twice draws INVALID_SEQUENCE: keep waiting."""
    res = await mission_protocol.upload_mission(c.link, _plan())
    assert res.attempts == 1 and len(p.peer.items) == 6


async def cancelled(c: Craft, p: UdpPeer) -> None:
    """OPERATION_CANCELLED in the middle: the upload starts again and completes."""
    res = await mission_protocol.upload_mission(c.link, _plan())
    assert res.attempts == 2 and p.peer.uploads == 2 and len(p.peer.items) == 6


async def gave_up(c: Craft, p: UdpPeer) -> None:
    """PX4 gives up a transfer on its own clock without a word, and answers our nudged
    items with MAV_MISSION_ERROR ("No transfer"): that ends the try, not the upload,
    which starts again and completes (SIH airplanes, run-in upload)."""
    res = await mission_protocol.upload_mission(c.link, _plan(), vehicle_s=2.0, nudge_s=0.1)
    assert p.peer.no_transfer_errors >= 1
    assert res.attempts == 2 and p.peer.uploads == 2 and len(p.peer.items) == 6


async def stale_ack(c: Craft, p: UdpPeer) -> None:
    """A MISSION_ACK ACCEPTED before any item went out is a previous upload's."""
    res = await mission_protocol.upload_mission(c.link, _plan())
    assert res.items == 6 and len(p.peer.items) == 6
    assert sorted(p.peer.item_answers) == list(range(6))


async def duplicate_requests(c: Craft, p: UdpPeer) -> None:
    """Every request is answered, repeated ones too; counted as re-sent."""
    res = await mission_protocol.upload_mission(c.link, _plan())
    # The second answer of the last item may still be on its way when the ACK is in.
    await _wait(lambda: len(p.peer.item_answers) == 6 and
                all(n >= 2 for n in p.peer.item_answers.values()))
    assert res.resent >= 6


async def foreign_requests(c: Craft, p: UdpPeer) -> None:
    """Requests addressed to another ground station (254) are not ours to answer."""
    await mission_protocol.upload_mission(c.link, _plan())
    # Each item goes out when asked for and once pushed with the request before it
    # (mission_protocol: a round trip saved per item); the foreign ask for item 5
    # adds no answer of ours.
    answers = p.peer.item_answers
    assert answers[5] <= max(answers[s] for s in range(1, 5)) <= 2, answers


async def nan_crash(c: Craft, p: UdpPeer) -> None:
    """ArduPilot SITL dies on NaN: every command fly builds for it carries none."""
    link, exp, d = c.link, c.expectations, c.dialect
    for cmd in [*d.before_arm(), d.arm(), d.takeoff(HOME[2], 30.0), commands.change_speed(5.0),
                commands.message_interval(33, 5.0), *[x for alt in d.start_mission()
                                                      for x in alt]]:
        await commands.send_command(link, exp, cmd, check=False)
    await commands.command_int(link, exp, commands.reposition(5.0, yaw=d.yaw_unchanged),
                               HOME[0], HOME[1], 30.0)
    assert not p.peer.crashed and len(p.peer.commands) >= 7
    # The peer really dies on NaN (so the row above can fail).
    with pytest.raises(commands.HandshakeTimeout):
        await commands.send_command(link, exp, commands.takeoff(30.0, yaw=math.nan), retries=1)
    assert p.peer.crashed


async def completed_stays_stopped(c: Craft, p: UdpPeer) -> None:
    """ArduPilot: a finished mission stays stopped after a new upload and SET_CURRENT;
    fly_mission restarts it (MISSION_START), DO_SET_MODE AUTO in AUTO would not."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    await dispatch.fly_mission(c, _plan(2), start=True)
    await _wait(lambda: p.peer.complete)  # our plain list ends: the mission completes
    await dispatch.fly_mission(c, _plan(2))
    assert p.peer.running and not p.peer.complete and p.peer.mode == "AUTO"


async def rtl_at_end(c: Craft, p: UdpPeer) -> None:
    """ArduPlane RTLs at mission end: our missions end in an unlimited loiter."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    geo_items = dispatch.mission_items(
        [(0, 0), (1, 0)], [10.0, 10.0], dispatch.GridGeo.from_area(SCENARIO.area), 30.0, 5.0,
        speed_type=c.dialect.speed_type, yaw=c.dialect.yaw_unchanged)
    await dispatch.fly_mission(c, geo_items, start=True)
    last = len(p.peer.items) - 1
    await _wait(lambda: p.peer.current == last)
    await asyncio.sleep(3 * p.peer.b.item_s / p.speed)
    assert p.peer.mode == "AUTO" and not p.peer.complete
    assert p.peer.items[last].command == M.MAV_CMD_NAV_LOITER_UNLIM
    assert all(m.param1 == 0 for m in p.peer.items if m.command == M.MAV_CMD_DO_CHANGE_SPEED)


async def not_ready(c: Craft, p: UdpPeer) -> None:
    """Arming refused until the EKF is ready: fly waits, says why, retries, arms."""
    ready = Readiness()
    c.link.listeners.append(ready.feed)
    said: list[str] = []
    await arm_when_ready(c, ready, said.append, limit_s=120.0, stall_s=10.0)
    assert p.peer.armed and any("Need Position Estimate" in s for s in said)


async def arm_ack_lost(c: Craft, p: UdpPeer) -> None:
    """Armed, but every ARM ACK lost on the way (a loaded PX4 SITL's flooded link): the
    HEARTBEAT's armed flag answers too, so fly goes on instead of failing."""
    ready = Readiness()
    c.link.listeners.append(ready.feed)
    await arm_when_ready(c, ready, lambda _s: None, limit_s=120.0, stall_s=10.0)
    assert p.peer.armed and c.armed
    assert sum(m.command == M.MAV_CMD_COMPONENT_ARM_DISARM for m in p.peer.commands) >= 1


async def unread_streams_stopped(c: Craft, p: UdpPeer) -> None:
    """PX4 streams its estimator state unasked: fly stops on its link what it never reads
    (SET_MESSAGE_INTERVAL -1), and nothing it reads."""
    commands.stop_streams(c.link, c.dialect.unread_streams)
    want = set(c.dialect.unread_streams)
    await _wait(lambda: {int(m.param1) for m in p.peer.commands
                         if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL} >= want)
    stopped = [m for m in p.peer.commands if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL]
    assert all(m.param2 == -1 for m in stopped)
    read = {M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_MISSION_CURRENT,
            M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_COMMAND_ACK}
    assert not want & read


async def never_ready(c: Craft, p: UdpPeer) -> None:
    """Never ready: one line naming what blocks arming."""
    ready = Readiness()
    c.link.listeners.append(ready.feed)
    with pytest.raises(FlyError, match=r"not ready to arm.*PreArm: Need Position Estimate"):
        await arm_when_ready(c, ready, lambda _s: None, limit_s=5.0, stall_s=10.0)
    assert not p.peer.armed


async def denied_interval(c: Craft, p: UdpPeer) -> None:
    """SET_MESSAGE_INTERVAL denied: REQUEST_DATA_STREAM / stream parameters instead."""
    c.got_position.clear()
    how = await commands.ask_stream(c.link, c.expectations, 33, 5.0,
                                    data_stream=M.MAV_DATA_STREAM_POSITION,
                                    stream_params=c.dialect.stream_params,
                                    arrived=c.got_position)
    assert how.startswith("REQUEST_DATA_STREAM") and p.peer.streaming
    await asyncio.wait_for(c.got_position.wait(), 10.0)


async def not_startable(c: Craft, p: UdpPeer) -> None:
    """PX4 rejects starting a fresh mission for about a second after its ACK."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    await dispatch.upload(c, _plan())
    await dispatch.start_mission(c)
    starts = [m for m in p.peer.commands if m.command in (M.MAV_CMD_DO_SET_MODE,
                                                          M.MAV_CMD_MISSION_START)]
    assert len(starts) >= 3 and p.peer.mode == "AUTO" and p.peer.running


async def do_item_at_once(c: Craft, p: UdpPeer) -> None:
    """PX4 runs a current DO item at once and reports the next: that confirms it."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    await dispatch.fly_mission(c, _plan(), start=True)
    cur = await mission_protocol.set_current(c.link, c.expectations, 0, upto=1)
    assert cur.seq == 1 and p.peer.current == 1


async def speed_refused(c: Craft, p: UdpPeer) -> None:
    """A PX4 copter limited to MPC_XY_VEL_MAX 12 m/s refuses a 29 m/s mission, in one line."""
    spec = SCENARIO.vehicles[0]
    assert spec.speed_mps > 12.0
    with pytest.raises(FlyError, match=r"vehicle 1 .*PX4 copter.*MPC_XY_VEL_MAX = 12 m/s.*"
                                       rf"needs {spec.speed_mps:g} m/s"):
        await fit_speed(c, spec, FlightLog(None))


async def wpnav_capped(c: Craft, p: UdpPeer) -> None:
    """ArduCopter: WPNAV_SPEED set for the mission; refused when the vehicle caps it."""
    spec = SCENARIO.vehicles[0]
    with pytest.raises(FlyError, match=r"ArduPilot copter.*WPNAV_SPEED = 20 m/s"):
        await fit_speed(c, spec, FlightLog(None))
    assert p.peer.params["WPNAV_SPEED"] == 2000.0


async def held_for_their_scope(c: Craft, p: UdpPeer) -> None:
    """PX4: COM_DISARM_PRFLT is held for the take-off, MIS_TKO_LAND_REQ (an integer, sent
    bytewise) for the whole flight; each goes back to the vehicle's own value when its
    scope ends, the take-off's first, and a relaunch holds nothing twice."""
    said: list[str] = []
    log = FlightLog(None)
    await hold_params(c, FLIGHT, said.append, log)
    await hold_params(c, TAKEOFF, said.append, log)
    assert (p.peer.params["MIS_TKO_LAND_REQ"], p.peer.params["COM_DISARM_PRFLT"]) == (0.0, 60.0)
    assert [(h.name, h.scope, v) for h, v in c.held_params] == [
        ("MIS_TKO_LAND_REQ", FLIGHT, 2.0), ("COM_DISARM_PRFLT", TAKEOFF, 10.0)]
    assert said == ["vehicle 1: MIS_TKO_LAND_REQ 2 -> 0 for the search (its missions have "
                    "no take-off or landing item), restored at the end"]
    assert log.records == 1  # and written in the flight log
    assert await restore_params(c, (TAKEOFF,), 10.0) == []  # airborne
    assert (p.peer.params["MIS_TKO_LAND_REQ"], p.peer.params["COM_DISARM_PRFLT"]) == (0.0, 10.0)
    await hold_params(c, FLIGHT, said.append, log)  # a relaunch: held since the first launch
    assert [h.name for h, _ in c.held_params] == ["MIS_TKO_LAND_REQ"] and len(said) == 1
    assert await restore_params(c, (TAKEOFF, FLIGHT), 10.0) == []  # fly ends
    assert p.peer.params["MIS_TKO_LAND_REQ"] == 2.0 and c.held_params == []


async def absent_rc(c: Craft, p: UdpPeer) -> None:
    """PX4 SITL: RC receiver enabled but neither present nor healthy, the pre-arm bit
    healthy but not present: nothing blocks, fly arms at once."""
    ready = Readiness()
    c.link.listeners.append(ready.feed)
    await _wait(lambda: ready.prearm_ok is not None or ready.now_s > 0)
    said: list[str] = []
    await arm_when_ready(c, ready, said.append, limit_s=60.0, stall_s=10.0)
    assert p.peer.armed and ready.unhealthy == [] and said == []


async def terrain_unhealthy(c: Craft, p: UdpPeer) -> None:
    """ArduPlane SITL without a terrain server: TERRAIN present, enabled and unhealthy,
    yet it arms: fly asks, and the autopilot's answer decides."""
    ready = Readiness()
    c.link.listeners.append(ready.feed)
    await _wait(lambda: ready.unhealthy != [])
    assert ready.unhealthy == ["TERRAIN"]
    await arm_when_ready(c, ready, lambda _s: None, limit_s=60.0, stall_s=10.0)
    assert p.peer.armed


async def slow_acks(c: Craft, p: UdpPeer) -> None:
    """A loaded SITL answers commands late (here 10 s of its time, three of our tries):
    the late ACK counts, whichever try it answers."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    assert p.peer.armed


async def lost_first_acks(c: Craft, p: UdpPeer) -> None:
    """The first two ACKs lost: a try waits COMMAND_VEHICLE_S of the vehicle's time, not
    wall seconds, so the set-up's patience does not depend on the speed-up (here 10x:
    about 6 s of its time; with 3 wall seconds a try it was over 60)."""
    t0 = c.link.vehicle_time_s
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    assert p.peer.armed and len(p.peer.commands) == 3
    assert c.link.vehicle_time_s - t0 < 45.0  # generous: a loaded machine


async def unanswered_named(c: Craft, p: UdpPeer) -> None:
    """A command never answered fails naming the command."""
    with pytest.raises(commands.HandshakeTimeout, match=r"COMMAND_ACK for MAV_CMD_NAV_TAKEOFF"):
        await commands.send_command(c.link, c.expectations, c.dialect.takeoff(HOME[2], 30.0),
                                    retries=1)


async def before_home(c: Craft, p: UdpPeer) -> None:
    """ArduPilot before home: positions near 0, 0 (not on it) are no start position; fly
    asks for HOME_POSITION until it has one, then takes a position after it."""
    assert c.position is not None and abs(c.position.lat) < 0.01  # what fly used to take
    await await_fix(c, stall_s=10.0)
    assert c.home is not None and c.position is not None
    assert distance_m(c.position.lat, c.position.lon, HOME[0], HOME[1]) < 1.0
    asked = [m for m in p.peer.commands if m.command == M.MAV_CMD_REQUEST_MESSAGE]
    assert len(asked) >= 2 and all(m.param1 == M.MAVLINK_MSG_ID_HOME_POSITION for m in asked)


async def parked(c: Craft, p: UdpPeer) -> None:
    """At the end an ArduCopter holds in GUIDED (its LOITER follows the pilot's
    throttle, at minimum in SITL: it would land), an ArduPlane circles in LOITER."""
    await commands.perform(c.link, c.expectations, c.dialect.loiter())
    copter = p.peer.b.mav_type == M.MAV_TYPE_QUADROTOR
    assert p.peer.mode == ("GUIDED" if copter else "LOITER")


async def camera_component(c: Craft, p: UdpPeer) -> None:
    """A camera component's heartbeat on the vehicle's system (our payload on a real
    vehicle's link) says nothing of the vehicle: armed and mode stay the autopilot's."""
    await commands.send_command(c.link, c.expectations, c.dialect.arm())
    await _wait(lambda: c.armed)
    seen: list[tuple[str, bool]] = []
    c.link.listeners.append(lambda m: seen.append((c.mode, c.armed))
                            if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 100
                            else None)
    await _wait(lambda: len(seen) >= 5)
    assert set(seen) == {(c.dialect.mode_name(0, p.peer.custom_mode()), True)}


SENSOR_GPS, SENSOR_RC = M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER
PREARM, TERRAIN = M.MAV_SYS_STATUS_PREARM_CHECK, M.MAV_SYS_STATUS_TERRAIN
AP_COPTER = {"autopilot": ARDUPILOT, "home_item0": True, "legacy_request": True}
AP_PLANE = {**AP_COPTER, "mav_type": M.MAV_TYPE_FIXED_WING}
ROWS: list[tuple[Callable[[Craft, UdpPeer], Awaitable[None]], dict[str, Any]]] = [
    (legacy_request, {"legacy_request": True}),
    (home_item0, AP_COPTER),
    (in_progress, {"in_progress": 3}),
    (invalid_sequence, {"invalid_sequence_once": True}),
    (cancelled, {"cancel_first_upload": True}),
    (gave_up, {"gives_up_first_upload": True}),
    (stale_ack, {"stale_ack": True}),
    (duplicate_requests, {"duplicate_requests": True}),
    (foreign_requests, {"foreign_requests": True}),
    (nan_crash, {**AP_COPTER, "nan_crash": True}),
    (completed_stays_stopped, {**AP_COPTER, "completed_stays_stopped": True}),
    (rtl_at_end, {**AP_PLANE, "rtl_at_end": True}),
    (not_ready, {**AP_COPTER, "ready_after_s": 15.0}),
    (never_ready, {**AP_COPTER, "ready_after_s": 1e9}),
    (arm_ack_lost, {"lost_acks": frozenset({M.MAV_CMD_COMPONENT_ARM_DISARM})}),
    (unread_streams_stopped, {}),
    (denied_interval, {**AP_COPTER, "deny_interval": True, "streaming": False}),
    (not_startable, {"start_after_ack_s": 1.0}),
    (do_item_at_once, {"do_item_at_once": True}),
    (speed_refused, {}),
    (held_for_their_scope, {}),
    (wpnav_capped, AP_COPTER),
    (absent_rc, {"sys_status": (SENSOR_GPS, SENSOR_GPS | SENSOR_RC, SENSOR_GPS | PREARM)}),
    (terrain_unhealthy, {**AP_PLANE, "sys_status": (SENSOR_GPS | TERRAIN | PREARM,
                                                    SENSOR_GPS | TERRAIN | PREARM,
                                                    SENSOR_GPS | PREARM)}),
    (slow_acks, {"ack_delay_s": 1.0}),
    (lost_first_acks, {"unanswered_first": 2}),
    (unanswered_named, {"silent": frozenset({M.MAV_CMD_NAV_TAKEOFF})}),
    (before_home, {**AP_COPTER, "home_after_s": 20.0}),
    (camera_component, {**AP_COPTER, "camera_heartbeat": True}),
    (parked, AP_COPTER),
    (parked, AP_PLANE),
]


@pytest.mark.parametrize(("row", "flags"), ROWS, ids=[
    r.__name__ + ("-plane" if f.get("mav_type") == M.MAV_TYPE_FIXED_WING and r is parked else "")
    for r, f in ROWS])
def test_behaviour(row: Callable[[Craft, UdpPeer], Awaitable[None]],
                   flags: dict[str, Any]) -> None:
    port = free_port_base(1)

    async def main() -> None:
        with UdpPeer(Behaviour(**flags), port) as peer:
            if not Behaviour(**flags).streaming:
                peer.peer.streaming = True  # a first fix, then the stream stops
                await asyncio.sleep(0.5)
            craft = await _craft(port)
            try:
                if not Behaviour(**flags).streaming:
                    peer.peer.streaming = False
                await asyncio.wait_for(row(craft, peer), 60.0)
            finally:
                craft.link.close()

    asyncio.run(main())
