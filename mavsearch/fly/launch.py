"""Getting the vehicles to the start: take-off, holding points, the timed run-in.

Each vehicle arms, takes off and holds a few cells behind its start cell, on
its start heading's line (:func:`launch`).  When all hold, :func:`run_in`
releases each one in time to fly through its start-cell centre along its
start heading, trimming its speed so that all cross at one vehicle time T0;
the runner then starts the cameras (frame 0 = step 0).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import replace

from mavsearch.fly import commands
from mavsearch.fly.autopilots import FLIGHT, ROTORCRAFT, TAKEOFF
from mavsearch.fly.craft import READY, Craft, Position
from mavsearch.fly.dispatch import fly_mission
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.handshake import HandshakeTimeout
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import (
    MissionRejected,
    change_speed,
    loiter_unlimited,
    takeoff_item,
    waypoint,
)
from mavsearch.fly.readiness import Readiness
from mavsearch.geo import GridGeo, distance_m
from mavsearch.scenario import Area, Scenario, VehicleSpec

RUN_IN_CELLS = 3.0  # the holding point is this many cells behind the start cell


class FlyError(RuntimeError):
    """The flight could not start (no takeoff, no start position...)."""


# ---------------------------------------------------------------------- geometry


def area_anchored_at(area: Area, start: tuple[int, int], lat: float, lon: float) -> Area:
    """``area`` moved so that the centre of cell ``start`` lies at ``lat``, ``lon``."""
    here = GridGeo(lat, lon, area.cell_m)
    o_lat, o_lon = here.grid_to_latlon(-(start[0] + 0.5), -(start[1] + 0.5))
    return replace(area, origin_lat=o_lat, origin_lon=o_lon)


def run_in_point(spec: VehicleSpec, geo: GridGeo, cells: float) -> tuple[float, float]:
    """lat/lon ``cells`` behind (negative: ahead of) the start-cell centre, on its heading."""
    hd = math.radians(spec.heading_deg)
    gx = spec.start[0] + 0.5 - cells * math.cos(hd)
    gy = spec.start[1] + 0.5 - cells * math.sin(hd)
    return geo.grid_to_latlon(gx, gy)


def turn_radius(craft: Craft, cruise_mps: float) -> float:
    """Turn radius at cruise: 0 for a rotorcraft (it turns on the spot), else a
    45-degree-bank coordinated turn, what a fixed-wing autopilot typically allows."""
    hb = craft.link.heartbeat
    if hb is not None and hb.type in ROTORCRAFT:
        return 0.0
    return cruise_mps * cruise_mps / 9.81


def path_to(p: Position | None, point: tuple[float, float], geo: GridGeo,
            radius_m: float) -> float:
    """Flight path from ``p`` to ``point``: the straight line plus the arc to turn onto it."""
    if p is None:
        return math.inf
    east, north = geo.latlon_to_metres(p.lat, p.lon)
    e2, n2 = geo.latlon_to_metres(*point)
    bearing = math.degrees(math.atan2(e2 - east, n2 - north))
    turn = abs((bearing - p.heading_deg + 180.0) % 360.0 - 180.0) if math.isfinite(
        p.heading_deg) else 180.0
    return math.hypot(e2 - east, n2 - north) + math.radians(turn) * radius_m


def distance_to(p: Position | None, point: tuple[float, float]) -> float:
    return math.inf if p is None else distance_m(p.lat, p.lon, *point)


async def until(cond: Callable[[], bool], what: str, craft: Craft, vehicle_s: float,
                stall_s: float) -> None:
    """Wait for ``cond``, for at most ``vehicle_s`` of the vehicle's own time (so a limit
    that stands for flight holds at every speed-up), or ``stall_s`` wall seconds in
    which the vehicle's clock does not move (silent or stopped)."""
    link = craft.link
    start = mark = link.vehicle_time_s
    moved = time.monotonic()
    while not cond():
        now = link.vehicle_time_s
        if now != mark:
            mark, moved = now, time.monotonic()
        if now - start > vehicle_s:
            raise FlyError(f"{what} within {vehicle_s:.0f} s of its time")
        if time.monotonic() - moved > stall_s:
            raise FlyError(f"{what}: its clock stood still for {stall_s:g} s")
        await asyncio.sleep(0.01)


async def vehicle_sleep(craft: Craft, vehicle_s: float, stall_s: float = 5.0) -> None:
    """Sleep ``vehicle_s`` of the vehicle's time (bounded in wall time by ``stall_s``
    without its clock moving)."""
    t = craft.link.vehicle_time_s + vehicle_s
    with contextlib.suppress(FlyError):
        await until(lambda: craft.link.vehicle_time_s >= t, "sleep", craft, 2 * vehicle_s + 1,
                    stall_s)


def flight_time_s(distance_m: float, speed_mps: float, slack_s: float = 60.0) -> float:
    """A vehicle-time limit for flying ``distance_m``: at half the speed, plus slack."""
    return distance_m / max(0.5 * speed_mps, 0.1) + slack_s


# ---------------------------------------------------------------------- fix

FIX_LIMIT_S = 180.0  # vehicle seconds for a first fix (ArduPilot's EKF takes 20-60 s)
NO_FIX_NEWS_S = 10.0  # vehicle seconds: one that reports no home or GPS is taken as it is
HOME_NEAR_M = 10_000.0  # a position farther than this from home is not yet a fix
NULL_ISLAND_DEG = 0.05  # within this of 0, 0 a position is an estimate before a fix


def near_null(lat: float, lon: float) -> bool:
    """Near 0, 0: where ArduPilot's estimate starts before it has an origin."""
    return abs(lat) < NULL_ISLAND_DEG and abs(lon) < NULL_ISLAND_DEG


async def await_fix(c: Craft, stall_s: float) -> None:
    """Wait until the vehicle's position is a real fix, not an estimate before one.

    ArduPilot's first positions, before it has a home and an EKF origin, are dead
    reckoning from 0, 0 (near it, not on it): for ArduPilot a HOME_POSITION is
    needed (asked with REQUEST_MESSAGE every 2 s of its time), then a position
    after it, near that home.  Other autopilots: home, or a 3D GPS fix, or, from a
    vehicle that reports neither within :data:`NO_FIX_NEWS_S`, its position as it is.
    Never a position near 0, 0.  Limits in the vehicle's time (:data:`FIX_LIMIT_S`)."""
    link, stall = c.link, stall_s  # stall_s: wall seconds its clock may stand still
    start = asked = mark = link.vehicle_time_s
    asked -= 1e9
    moved = time.monotonic()
    while True:
        p, now = c.position, link.vehicle_time_s
        real = p is not None and not near_null(p.lat, p.lon)
        if real and c.home is not None and c.home_at_s is not None:
            assert p is not None
            if p.time_s >= c.home_at_s and distance_m(p.lat, p.lon, *c.home) <= HOME_NEAR_M:
                return
        elif real and not c.dialect.position_zero_until_fix and (
                (c.gps_fix or 0) >= mavlink.GPS_FIX_TYPE_3D_FIX
                or (c.gps_fix is None and now - start >= NO_FIX_NEWS_S)):
            return
        if now != mark:
            mark, moved = now, time.monotonic()
        where = f"last position {p.lat:.6f}, {p.lon:.6f}" if p else "no position"
        why = "no home position yet" if c.home is None else "position far from its home"
        if now - start > FIX_LIMIT_S or time.monotonic() - moved > stall:
            raise FlyError(f"vehicle {c.number} ({link.url}) has no position fix after "
                           f"{now - start:.0f} s of its time: {why} ({where})")
        if now - asked >= 2.0:
            asked = now
            commands.send_once(link, commands.request_message(
                mavlink.MAVLINK_MSG_ID_HOME_POSITION))
        await asyncio.sleep(0.02)


# ---------------------------------------------------------------------- speed


async def fit_speed(craft: Craft, spec: VehicleSpec, log: FlightLog) -> None:
    """Read the vehicle's speed limits, set its cruise to the mission's, and refuse
    (:class:`FlyError`, one line: vehicle, its limit, the mission's need) a mission
    it cannot fly, before take-off.  Parameters it does not have are skipped."""
    link, exp, d = craft.link, craft.expectations, craft.dialect
    sp = d.speed_params()
    need = spec.speed_mps
    who = f"vehicle {craft.number} ({link.url}, {d.name} {'copter' if d.rotorcraft else 'plane'})"
    if sp.takeoff_alt:
        got = await commands.first_param(link, exp, sp.takeoff_alt)
        if got is not None:
            log.write("note", text=f"vehicle {craft.number}: {got[0]} = {got[1]:g} m "
                                   f"(take-off to {spec.altitude_m:g} m is commanded)")
    if sp.limit:
        got = await commands.first_param(link, exp, sp.limit)
        if got is not None and got[1] * sp.limit_unit + 1e-6 < need:
            raise FlyError(f"{who}: {got[0]} = {got[1] * sp.limit_unit:g} m/s, the mission "
                           f"needs {need:g} m/s (speed_mps)")
    if not sp.cruise:
        return
    got = await commands.first_param(link, exp, sp.cruise)
    if got is None:
        return
    name = got[0]
    # Where the cruise is also the ceiling (ArduCopter in AUTO), leave room for the legs
    # that catch up (dispatch trims up to 1.5x cruise).
    want = (1.5 if sp.cruise_is_limit else 1.0) * need
    try:
        held = await commands.param_set(link, exp, name, want / sp.cruise_unit, retries=2)
    except HandshakeTimeout:
        held = got[1]
    held_mps = held * sp.cruise_unit
    log.write("note", text=f"vehicle {craft.number}: {name} = {held_mps:g} m/s")
    if sp.cruise_is_limit and held_mps + 1e-6 < need:
        raise FlyError(f"{who}: {name} = {held_mps:g} m/s (it would not take {want:g}), the "
                       f"mission needs {need:g} m/s (speed_mps)")


# ---------------------------------------------------------------------- arming


async def arm_when_ready(craft: Craft, ready: Readiness, say: Callable[[str], None],
                         limit_s: float, stall_s: float) -> None:
    """Arm, retrying while the vehicle refuses (tried whenever it has a position: its
    answer decides, not our reading of its sensor flags); after ``limit_s`` of its
    time, :class:`FlyError` naming what blocks it in its own words where it gave them."""
    link, exp, d = craft.link, craft.expectations, craft.dialect
    start = link.vehicle_time_s
    shown: list[str] | None = None
    refused = ""
    while True:
        if craft.armed:
            return  # its HEARTBEAT says so, whatever became of the ACK
        blockers = ready.blockers()
        if ready.may_try():
            try:
                result = await commands.send_command(link, exp, d.arm(), check=False)
            except HandshakeTimeout as exc:
                # A loaded SITL's ACK can be late or lost (PX4 queues only 4 acks per
                # link); its HEARTBEAT's armed flag answers as well.  Ask again.
                if craft.armed:
                    return
                refused, result = str(exc), None
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            if result is not None:
                refused = f"ARM -> {commands.result_name(result)}"
                await vehicle_sleep(craft, 0.5)  # its pre-arm STATUSTEXT follows the ACK
            blockers = ready.blockers() or [refused]
        if blockers != shown:
            shown = blockers
            say(f"vehicle {craft.number}: waiting to arm: {'; '.join(blockers)}")
        if link.vehicle_time_s - start > limit_s:
            raise FlyError(f"vehicle {craft.number} ({link.url}) not ready to arm after "
                           f"{limit_s:.0f} s of its time: {'; '.join(blockers)}")
        await vehicle_sleep(craft, 1.0, stall_s)


# ---------------------------------------------------------------------- take-off

RESTORE_WAIT_S = 30.0  # wall seconds to give one held parameter back (a loaded SITL)
READY_LIMIT_S = 180.0  # vehicle seconds to become ready (ArduPilot's EKF takes 20-60 s)
CLIMB_MPS = 0.5  # slowest climb a take-off limit allows for (PX4 MPC_TKO_SPEED 1.5)


async def hold_params(craft: Craft, scope: str, say: Callable[[str], None],
                      log: FlightLog) -> None:
    """Set the dialect's held parameters of ``scope`` (TAKEOFF or FLIGHT); each one set
    whose own value is known goes into ``craft.held_params`` with it, to be given back by
    :func:`restore_params` when its scope ends (fly's end restores whatever is left).
    What the operator should know of is said and written in the flight log (a change
    to the vehicle's settings)."""
    link, exp, bytewise = craft.link, craft.expectations, craft.dialect.params_bytewise
    for p in craft.dialect.held_params():
        if p.scope != scope or any(h.name == p.name for h, _ in craft.held_params):
            continue  # a relaunch: a flight's parameter is held since the first launch
        # Set even when the read went unanswered (a loaded SITL) where nothing stops us.
        old = await commands.param_get(link, exp, p.name, timeout_s=1.0, bytewise=bytewise)
        if p.stopping is not None and (old is None or old not in p.stopping):
            continue
        with contextlib.suppress(HandshakeTimeout):
            await commands.param_set(link, exp, p.name, p.value, param_type=p.param_type,
                                     bytewise=bytewise, retries=2)
            if old is not None:
                craft.held_params.append((p, old))
            if p.why:  # what the operator should know of (a take-off's is routine)
                what, until = ("take-off", "once airborne") if scope == TAKEOFF else (
                    "search", "at the end")
                was = "unread" if old is None else f"{old:g}"
                # Unread, there is no value to give back (held_params has no entry).
                back = "not restored (its value unread)" if old is None else f"restored {until}"
                text = (f"vehicle {craft.number}: {p.name} {was} -> {p.value:g} for the "
                        f"{what} ({p.why}), {back}")
                log.write("note", text=text)
                say(text)


async def restore_params(craft: Craft, scopes: tuple[str, ...],
                         timeout_s: float) -> list[str]:
    """Give the vehicle its own values back for the held parameters of ``scopes``; returns
    what could not be restored ("NAME (its own value V)"), which stays held."""
    link, exp, bytewise = craft.link, craft.expectations, craft.dialect.params_bytewise
    failed = []
    for p, old in [h for h in craft.held_params if h[0].scope in scopes]:
        try:
            await asyncio.wait_for(commands.param_set(
                link, exp, p.name, old, param_type=p.param_type, bytewise=bytewise,
                retries=2), timeout_s)
            craft.held_params.remove((p, old))
        except (HandshakeTimeout, TimeoutError):
            failed.append(f"{p.name} (its own value {old:g})")
    return failed


async def launch(craft: Craft, spec: VehicleSpec, cell_m: float, geo: GridGeo, log: FlightLog,
                 timeout_s: float, say: Callable[[str], None] | None = None) -> None:
    """Arm, take off and hold at the run-in point behind the start cell.

    A vehicle already in the air (at half its altitude or more, e.g. in AUTO or
    loitering) is taken over as it is.  Take-off per dialect: a NAV_TAKEOFF
    command (PX4: AMSL; ArduCopter: above home, from GUIDED) or, for ArduPlane,
    a NAV_TAKEOFF mission item flown in AUTO.  Limits that stand for flight are
    in the vehicle's time and scale with the distance and speed; ``timeout_s``
    (wall) is how long the vehicle's clock may stand still.
    """
    link, exp, d = craft.link, craft.expectations, craft.dialect
    say = say or (lambda text: log.write("note", text=text))
    pos = craft.position
    assert pos is not None
    ready = Readiness()
    link.listeners.append(ready.feed)
    try:
        await fit_speed(craft, spec, log)
        await hold_params(craft, FLIGHT, say, log)
        if d.supports_loiter_radius:
            with contextlib.suppress(HandshakeTimeout):
                # A tight holding circle (PX4 fixed-wing loiter radius), best effort.
                await commands.param_set(link, exp, "NAV_LOITER_RAD",
                                         max(10.0, 0.3 * cell_m), retries=1)
        r = turn_radius(craft, spec.speed_mps)
        run_in_cells = max(RUN_IN_CELLS, 2.5 * r / cell_m)
        hold = run_in_point(spec, geo, run_in_cells)
        # Far enough back to line up on the start heading after turning in; the mission
        # ends in an unlimited loiter there, never in the autopilot's mission-end action.
        items = [change_speed(spec.speed_mps, d.speed_type),
                 waypoint(*hold, spec.altitude_m, 0.0, yaw=d.yaw_unchanged),
                 loiter_unlimited(*hold, spec.altitude_m)]
        climb_s = spec.altitude_m / CLIMB_MPS + 30.0
        airborne = pos.rel_alt_m >= 0.5 * spec.altitude_m
        if not airborne:
            for cmd in d.before_arm():
                await commands.send_command(link, exp, cmd)
            await hold_params(craft, TAKEOFF, say, log)
            takeoff = d.takeoff(pos.alt_amsl_m - pos.rel_alt_m, spec.altitude_m)
            told = False
            if d.takeoff_before_arm:
                # PX4: into AUTO.TAKEOFF while disarmed; arming then climbs at once.
                with contextlib.suppress(commands.CommandFailed, HandshakeTimeout):
                    await commands.send_command(link, exp, takeoff)
                    told = True
            await arm_when_ready(craft, ready, say, READY_LIMIT_S, timeout_s)
            if d.takeoff_by_mission:
                items = [takeoff_item(pos.lat, pos.lon, spec.altitude_m), *items]
                await fly_mission(craft, items, start=True)
            elif not told:
                await commands.send_command(link, exp, takeoff)
            await until(lambda: craft.position is not None
                        and craft.position.rel_alt_m >= 0.8 * spec.altitude_m,
                        f"vehicle {craft.number} did not reach its altitude", craft, climb_s,
                        timeout_s)
            # Airborne: the take-off's parameters are the vehicle's own again.
            for what in await restore_params(craft, (TAKEOFF,), RESTORE_WAIT_S):
                say(f"vehicle {craft.number}: {what} not restored after the take-off; "
                    "tried again at the end")
        if airborne or not d.takeoff_by_mission:
            await fly_mission(craft, items, start=True)
        reach = 0.5 * cell_m + 1.5 * r
        limit = flight_time_s(path_to(craft.position, hold, geo, r), spec.speed_mps) + climb_s
        await until(lambda: distance_to(craft.position, hold) <= reach,
                    f"vehicle {craft.number} did not reach its holding point", craft, limit,
                    timeout_s)
        craft.status = READY
        log.write("link", event="ready", vehicle=craft.number)
    except (HandshakeTimeout, commands.CommandFailed, MissionRejected) as exc:
        raise FlyError(f"vehicle {craft.number} ({link.url}): {exc}") from None
    finally:
        link.listeners.remove(ready.feed)


# ---------------------------------------------------------------------- run-in


async def run_in(crafts: list[Craft], scenario: Scenario, geo: GridGeo,
                 vehicle_now: Callable[[Craft], float], log: FlightLog,
                 timeout_s: float) -> None:
    """The timed run-in: every vehicle crosses its start-cell centre at the same T0.

    From their holding points each vehicle flies through its start-cell
    centre along its start heading; a closed loop on DO_CHANGE_SPEED sets
    speed = distance left / time left so that all arrive at one vehicle
    time T0, when all cameras start at once (frame 0 = step 0).  The
    vehicles share one clock (one emulator, or GPS time), so their frames
    then tick together.  Returns just before T0 on the first craft's clock.
    """
    sc = scenario
    n = len(crafts)

    def path(c: Craft, point: tuple[float, float]) -> float:
        speed = sc.vehicles[c.index].speed_mps
        return path_to(c.position, point, geo, turn_radius(c, speed))

    starts = [geo.cell_center_latlon(*sc.vehicles[c.index].start) for c in crafts]
    t0 = max(vehicle_now(c) for c in crafts) + max(
        path(c, starts[c.index]) / (0.9 * sc.vehicles[c.index].speed_mps)
        for c in crafts) + 0.5 * sc.step_s
    log.write("note", text=f"run-in: all vehicles over their start cells at vehicle "
                           f"time {t0:.1f} s")
    released = [False] * n
    last = [0.0] * n
    clock, moved = crafts[0].link.vehicle_time_s, time.monotonic()
    while vehicle_now(crafts[0]) < t0 - 0.02 * sc.step_s:
        # The loop ends on vehicle time; only a clock that stands still can stall it.
        if crafts[0].link.vehicle_time_s != clock:
            clock, moved = crafts[0].link.vehicle_time_s, time.monotonic()
        elif time.monotonic() - moved > timeout_s:
            raise FlyError(f"the run-in to the start cells did not finish: vehicle "
                           f"{crafts[0].number}'s clock stood still for {timeout_s:g} s")
        for c in crafts:
            i = c.index
            spec = sc.vehicles[i]
            left = t0 - vehicle_now(c)
            if not released[i]:
                # Leave the holding circle when flying in at cruise takes what is left.
                if path(c, starts[i]) >= 0.95 * left * spec.speed_mps:
                    released[i] = True
                    d = c.dialect
                    ahead = [run_in_point(spec, geo, -j) for j in (1, 2, 3)]
                    items = [change_speed(spec.speed_mps, d.speed_type)]
                    items += [waypoint(*p, spec.altitude_m, 0.0, yaw=d.yaw_unchanged)
                              for p in (starts[i], *ahead)]
                    items.append(loiter_unlimited(*ahead[-1], spec.altitude_m))
                    try:
                        await fly_mission(c, items)
                    except (HandshakeTimeout, commands.CommandFailed, MissionRejected) as exc:
                        raise FlyError(f"vehicle {c.number} ({c.link.url}): run-in: "
                                       f"{exc}") from None
                continue
            # The start-cell centre is the item after the speed, as the autopilot numbers it.
            if left <= 0.05 * sc.step_s or c.mission_current > c.dialect.first_waypoint_seq() + 1:
                continue  # passed the start-cell centre: nothing left to trim
            want = distance_to(c.position, starts[i]) / left
            want = min(max(want, 0.5 * spec.speed_mps), 1.5 * spec.speed_mps)
            if abs(want - last[i]) > 0.02 * spec.speed_mps:
                last[i] = want
                with contextlib.suppress(HandshakeTimeout, commands.CommandFailed):
                    await commands.send_command(
                        c.link, c.expectations, commands.change_speed(want, c.dialect.speed_type),
                        timeout_s=0.5, retries=1)  # a trim: the next one follows soon
        await asyncio.sleep(0.005)
