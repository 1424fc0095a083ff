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

from mavsearch.fly import commands, mission_protocol
from mavsearch.fly.autopilots import ROTORCRAFT
from mavsearch.fly.craft import READY, Craft, Position
from mavsearch.fly.dispatch import start_mission, upload
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.handshake import HandshakeTimeout
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import MissionRejected, change_speed, waypoint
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


async def until(cond: Callable[[], bool], what: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise FlyError(f"{what} within {timeout_s:g} s")
        await asyncio.sleep(0.01)


# ---------------------------------------------------------------------- take-off


async def launch(craft: Craft, spec: VehicleSpec, cell_m: float, geo: GridGeo, log: FlightLog,
                 timeout_s: float) -> None:
    """Arm, take off and hold at the run-in point behind the start cell."""
    link, exp, d = craft.link, craft.expectations, craft.dialect
    pos = craft.position
    assert pos is not None
    try:
        with contextlib.suppress(HandshakeTimeout):
            # A tight holding circle (PX4 fixed-wing loiter radius), best effort.
            await commands.param_set(link, exp, "NAV_LOITER_RAD",
                                     max(10.0, 0.3 * cell_m), retries=1)
        if pos.rel_alt_m < 0.5 * spec.altitude_m:
            for cmd, params in d.before_arm():
                await commands.command_long(link, exp, cmd, params)
            await commands.command_long(link, exp, *d.arm())
            cmd, params = d.takeoff(pos.alt_amsl_m - pos.rel_alt_m + spec.altitude_m)
            await commands.command_long(link, exp, cmd, params)
            await until(lambda: craft.position is not None
                        and craft.position.rel_alt_m >= 0.8 * spec.altitude_m,
                        f"vehicle {craft.number} did not reach its altitude", timeout_s)
        # Hold a few cells behind the start cell, on the start heading's line.
        # Far enough back to line up on the start heading after turning in.
        r = turn_radius(craft, spec.speed_mps)
        run_in_cells = max(RUN_IN_CELLS, 2.5 * r / cell_m)
        hold = run_in_point(spec, geo, run_in_cells)
        items = [change_speed(spec.speed_mps), waypoint(*hold, spec.altitude_m, 0.0)]
        await upload(craft, items)
        await start_mission(craft)
        reach = 0.5 * cell_m + 1.5 * r
        await until(lambda: distance_to(craft.position, hold) <= reach,
                    f"vehicle {craft.number} did not reach its holding point", timeout_s)
        craft.status = READY
        log.write("link", event="ready", vehicle=craft.number)
    except (HandshakeTimeout, commands.CommandFailed, MissionRejected) as exc:
        raise FlyError(f"vehicle {craft.number} ({link.url}): {exc}") from None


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
    deadline = time.monotonic() + timeout_s
    while vehicle_now(crafts[0]) < t0 - 0.02 * sc.step_s:
        if time.monotonic() > deadline:
            raise FlyError("the run-in to the start cells did not finish")
        for c in crafts:
            i = c.index
            spec = sc.vehicles[i]
            left = t0 - vehicle_now(c)
            if not released[i]:
                # Leave the holding circle when flying in at cruise takes what is left.
                if path(c, starts[i]) >= 0.95 * left * spec.speed_mps:
                    released[i] = True
                    ahead = [run_in_point(spec, geo, -j) for j in (1, 2, 3)]
                    items = [change_speed(spec.speed_mps),
                             waypoint(*starts[i], spec.altitude_m, 0.0)]
                    items += [waypoint(*p, spec.altitude_m, 0.0) for p in ahead]
                    await upload(c, items)
                    await mission_protocol.set_current(c.link, c.expectations,
                                                       c.dialect.first_waypoint_seq(),
                                                       retries=2)
                continue
            if left <= 0.05 * sc.step_s or c.mission_current > 1:
                continue  # passed the start-cell centre (item 1): nothing left to trim
            want = distance_to(c.position, starts[i]) / left
            want = min(max(want, 0.5 * spec.speed_mps), 1.5 * spec.speed_mps)
            if abs(want - last[i]) > 0.02 * spec.speed_mps:
                last[i] = want
                with contextlib.suppress(HandshakeTimeout, commands.CommandFailed):
                    await commands.command_long(
                        c.link, c.expectations, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                        (1.0, want, -1.0), retries=1)
        await asyncio.sleep(0.005)
