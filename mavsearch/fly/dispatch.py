"""Decisions to vehicles: rolling missions (or DO_REPOSITION) with timed leg speeds.

After each decision the runner hands the craft a :class:`Plan` (the decided
cell and a few cells beyond, and when the vehicle is due over the first);
one :meth:`Dispatcher.serve` task per craft sends the newest plan, dropping
any older one still waiting.  ``--dispatch mission``: each cell centre is a
waypoint preceded by a DO_CHANGE_SPEED set so that the vehicle reaches it at
its step time; ``--dispatch reposition``: one DO_REPOSITION to the decided cell.

On a lossy link (docs/reliability.md):

- a mission holds at least ``LOOKAHEAD_CELLS`` cells (straight on after the
  plan), so that a vehicle whose next upload is late or lost flies on for
  several steps instead of loitering at the end of its mission;
- a plan the vehicle already holds is not uploaded again: when the newest
  plan's cells continue the last confirmed mission (the cells still ahead in
  it, at least ``MIN_AHEAD`` of them) and the vehicle's frame for the step
  was on that mission's cell, nothing is sent (``uploads_skipped``);
- the upload, MISSION_SET_CURRENT and the mission start wait in vehicle time
  (a lost item or ACK costs a fraction of a second of the vehicle's time, not
  a wall-clock timeout that is many steps at a high speed-up);
- a failed upload is counted and the plan stays pending: the next plan
  supersedes it, or, if none comes, it is tried again.

No waypoint is ever sent outside the search area plus ``margin_m``: the
straight-on buffer turns along the edge at that margin, and every item is checked against
it before it goes out (:func:`outside_area`); a mission that fails the check
is not sent and is counted (``refused_outside``), whatever produced it.
"""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Sequence
from dataclasses import dataclass

from mavsearch.core.grid import UavState, in_area
from mavsearch.fly import commands, mission_protocol
from mavsearch.fly.craft import SEARCHING, Craft, Position
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.handshake import HandshakeTimeout
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import (
    MissionItem,
    MissionRejected,
    change_speed,
    home_item,
    loiter_unlimited,
    waypoint,
)
from mavsearch.geo import GridGeo, distance_m
from mavsearch.scenario import Scenario

ACCEPT_CELLS = 0.2  # waypoint acceptance radius (0.05 measured no better on the demo)
SPEED_TRIM = 0.25  # the first leg's speed may differ this much from nominal to catch up
LOOKAHEAD_CELLS = 5  # cells in every mission (the plan, then straight on)
MIN_AHEAD = 3  # a held mission is kept while this many of its cells are still ahead
AREA_MARGIN_M = 200.0  # no waypoint farther than this outside the search area
# The search's protocol patience, in vehicle seconds (each with the link's wall floor).
UPLOAD_SILENCE_S = 3.0  # silence before MISSION_COUNT goes again (PX4 cancels after 5 s)
UPLOAD_NUDGE_S = 0.1  # silence before the last asked item (or the count) goes again
SET_CURRENT_S = 0.3  # per MISSION_SET_CURRENT try
COMMAND_S = 0.5  # per mission-start command try


@dataclass
class Plan:
    k: int
    cells: list[tuple[int, int]]
    due_s: float  # vehicle time at which the vehicle should be over cells[0]


def plan_cells(state: UavState, rest: Sequence[int], width: int, height: int,
               length: int = LOOKAHEAD_CELLS, margin: int = 2,
               planned: Sequence[int] = ()) -> list[tuple[int, int]]:
    """The cell of ``state``, then the cells the moves ``rest`` reach (up to the grid edge),
    then on until there are ``length``: straight on while that stays within ``margin``
    cells of the grid, else along the edge (:func:`_edge_turn`, ``planned`` first)."""
    cells = [(state.x, state.y)]
    for u in rest:
        state = state.step(int(u))
        if not in_area(state.x, state.y, width, height):
            break
        cells.append((state.x, state.y))
    j = len(cells) - 1  # moves made so far: where the planned sequence stands
    while len(cells) < length:
        # A buffer, so the vehicle never slows or loiters (the next decision normally
        # comes before the vehicle gets there): straight on, even a little outside the
        # grid, never beyond the margin.
        nxt = state.step(0)
        if not in_area(nxt.x + margin, nxt.y + margin, width + 2 * margin,
                       height + 2 * margin):
            turned = _edge_turn(state, planned[j] if j < len(planned) else None,
                                width, height, margin)
            if turned is None:
                break
            nxt = turned
        state = nxt
        j += 1
        cells.append((state.x, state.y))
    return cells


def _edge_turn(state: UavState, hint: int | None, width: int, height: int,
               margin: int) -> UavState | None:
    """Where a vehicle that may not go straight on turns: the planned move ``hint`` when
    it stays within ``margin`` of the grid, else the least turn that does (left first).

    At the grid's edge the planner itself must turn, so the buffer follows it there
    instead of ending: a multicopter at the end of its mission brakes to a stand, and a
    stand is a step behind when the next plan comes late."""
    for u in ((hint,) if hint else ()) + (-1, 1, -2, 2, -3, 3, 4):
        nxt = state.step(int(u))
        if in_area(nxt.x + margin, nxt.y + margin, width + 2 * margin, height + 2 * margin):
            return nxt
    return None


def outside_area(items: Sequence[MissionItem], geo: GridGeo, width: int, height: int,
                 margin_cells: float) -> list[MissionItem]:
    """The NAV items whose place lies outside the grid plus ``margin_cells`` (or is not a
    number): what must never be sent."""
    bad = []
    for item in items:
        if not item.is_nav:
            continue
        gx, gy = geo.latlon_to_grid(item.lat, item.lon)
        inside = -margin_cells <= gx <= width + margin_cells and \
            -margin_cells <= gy <= height + margin_cells
        if not inside:  # NaN compares false: refused too
            bad.append(item)
    return bad


def cell_before(state: UavState) -> tuple[int, int]:
    """The cell a UAV in ``state`` came from (one cell back along its heading)."""
    back = state.step(4)  # turning 180 degrees then one move = one cell behind
    return back.x, back.y


def leg_speeds(plan: Plan, state: UavState, position: Position | None, cruise_mps: float,
               geo: GridGeo, step_s: float) -> list[float]:
    """Commanded speed per leg so that each cell centre is reached at its step time.

    Each leg's nominal speed is its length / step_s (one cell straight or
    sqrt 2 cells diagonal per step), the first leg starting from the cell
    before ``state``.  The first leg is corrected for where the vehicle
    really is (``position``): distance / time left, but kept within
    ``SPEED_TRIM`` of nominal.  Large corrections overshoot: a vehicle that
    sprints to catch up a cell arrives too fast and is a cell early next
    step (measured on the emulator), so small steady trims win.
    """
    lo_abs, hi_abs = 0.5 * cruise_mps, 1.5 * cruise_mps
    pts = [geo.cell_center_latlon(*cell) for cell in plan.cells]
    legs = []
    start = (position.lat, position.lon) if position is not None else pts[0]
    prev = geo.cell_center_latlon(*cell_before(state))
    for a, b in itertools.pairwise([prev, *pts]):
        legs.append(distance_m(*a, *b) / step_s)
    speeds = list(legs)
    if position is not None:
        left = plan.due_s - position.time_s  # distance and time both from the sample
        if left > 0.1 * step_s:
            want = distance_m(*start, *pts[0]) / left
            speeds[0] = min(max(want, (1 - SPEED_TRIM) * legs[0]), (1 + SPEED_TRIM) * legs[0])
    return [min(max(v, lo_abs), hi_abs) for v in speeds]


def mission_items(cells: Sequence[tuple[int, int]], speeds: Sequence[float], geo: GridGeo,
                  altitude_m: float, accept_m: float, *, speed_type: int = 1,
                  yaw: float = 0.0) -> list[MissionItem]:
    """DO_CHANGE_SPEED then the waypoint at the cell centre, for each cell (the speed
    only where it changes: fewer items are a shorter upload on a lossy link); then an
    unlimited loiter over the last one, so that a mission the next decision does not
    replace in time never ends into the autopilot's mission-end behaviour (RTL, stop)."""
    items: list[MissionItem] = []
    last_speed: float | None = None
    for cell, speed in zip(cells, speeds, strict=True):
        lat, lon = geo.cell_center_latlon(*cell)
        if last_speed is None or abs(speed - last_speed) > 0.01:
            items.append(change_speed(speed, speed_type))
            last_speed = speed
        items.append(waypoint(lat, lon, altitude_m, accept_m, yaw=yaw))
    last = items[-1]
    items.append(loiter_unlimited(last.lat, last.lon, altitude_m))
    return items


START_PATIENCE_S = 10.0  # vehicle seconds a fresh mission may be "not startable yet" (PX4 ~1 s)


async def upload(craft: Craft, items: list[MissionItem], *,
                 in_search: bool = False) -> mission_protocol.UploadResult:
    """Upload ``items`` as the craft's mission (behind a home item where its autopilot
    takes item 0 for home), counting the upload and its retries on the craft.
    ``in_search``: with the search's vehicle-time patience (module docstring)."""
    timing = {"vehicle_s": UPLOAD_SILENCE_S, "nudge_s": UPLOAD_NUDGE_S} if in_search else {}
    res = await mission_protocol.upload_mission(craft.link, with_home(craft, items), **timing)
    craft.uploads += 1
    craft.upload_retries += res.attempts - 1 + res.resent
    return res


def with_home(craft: Craft, items: list[MissionItem]) -> list[MissionItem]:
    """The items as the autopilot numbers them: behind home where it keeps home at 0."""
    if not craft.dialect.mission_item0_is_home:
        return list(items)
    pos = craft.position
    home = home_item(pos.lat, pos.lon, pos.alt_amsl_m - pos.rel_alt_m) if pos else \
        home_item(0.0, 0.0, 0.0)
    return [home, *items]


def in_mission(craft: Craft) -> bool:
    hb = craft.link.heartbeat
    return hb is not None and craft.dialect.in_mission(hb.custom_mode)


async def fly_mission(craft: Craft, items: list[MissionItem], *, start: bool = False,
                      in_search: bool = False) -> mission_protocol.UploadResult:
    """Upload ``items`` and fly them from the first: set the current item (confirmed by
    MISSION_CURRENT on that item or, past DO items the autopilot ran at once, on the
    first NAV item), then start the mission if asked, if the vehicle is not flying
    its mission, or if its autopilot leaves a completed mission stopped (ArduPilot:
    a new upload and MISSION_SET_CURRENT only move the index)."""
    res = await upload(craft, items, in_search=in_search)
    first = craft.dialect.first_waypoint_seq()
    nav = mission_protocol.first_nav(with_home(craft, items), first)
    link, exp = craft.link, craft.expectations
    cur = await mission_protocol.set_current(link, exp, first, upto=nav,
                                             retries=8 if in_search else 2,
                                             vehicle_s=SET_CURRENT_S if in_search else None)
    state = getattr(cur, "mission_state", 0)  # MAVLink 2 extension: 0 = not reported
    stopped = craft.dialect.completed_mission_stays_stopped and \
        state in (0, mavlink.MISSION_STATE_COMPLETE)
    if start or stopped or not in_mission(craft):
        alternatives = craft.dialect.restart_mission() if stopped else \
            craft.dialect.start_mission()
        await commands.perform(link, exp, alternatives, patience_s=START_PATIENCE_S,
                               retries=8 if in_search else 4,
                               vehicle_s=COMMAND_S if in_search else None)
    return res


async def start_mission(craft: Craft) -> None:
    """Switch the craft to mission mode, trying its autopilot's ways in turn and again
    while it says "not yet" (PX4 validates a fresh mission for about a second)."""
    await commands.perform(craft.link, craft.expectations, craft.dialect.start_mission(),
                           patience_s=START_PATIENCE_S)


class Dispatcher:
    """Turns each craft's decisions into plans and sends them; see the module docstring."""

    def __init__(self, scenario: Scenario, geo: GridGeo, log: FlightLog, mode: str,
                 lookahead: str, margin_m: float = AREA_MARGIN_M) -> None:
        self.scenario = scenario
        self.geo = geo
        self.log = log
        self.mode = mode  # "mission" or "reposition"
        self.lookahead = lookahead  # "straight" or "plan"
        self.margin_cells = margin_m / scenario.area.cell_m
        self.held: dict[int, Plan] = {}  # per craft: the plan its confirmed mission flies
        self.trims: dict[int, asyncio.Task[None]] = {}  # per craft: its held leg's speed

    def plan(self, c: Craft, k: int, dec: object, mission_t0: float | None) -> None:
        """Hand the craft its plan after its step-k decision ``dec`` (already advanced)."""
        sc = self.scenario
        # Beyond the decided cell: straight on (default) or the rest of the planned sequence.
        # Straight on measured better: a vehicle given the plan turns onto it at the next
        # centre, before the next decision arrives, and the receding horizon often changes
        # that plan; straight on, it turns only once told (demo: 100 % vs ~99 % of the
        # frames on plan, and every decision equal to simulate's instead of ~65 %).
        planned = list(getattr(dec, "sequence", ()))[1:]
        rest = planned if self.lookahead == "plan" else []
        cells = plan_cells(c.agent.state, rest, sc.area.width, sc.area.height,
                           margin=int(self.margin_cells), planned=planned)
        t0 = mission_t0 if mission_t0 is not None else 0.0
        if c.plan_ready.is_set() and isinstance(c.pending_plan, Plan):
            c.plans_superseded += 1  # never sent: a newer plan replaces it
        c.pending_plan = Plan(k, cells, t0 + (k + 1) * sc.step_s)
        c.plan_ready.set()

    def held_continues(self, c: Craft, plan: Plan) -> bool:
        """The craft's confirmed mission already flies ``plan`` (module docstring)."""
        held = self.held.get(c.index)
        if held is None or plan.k <= held.k:
            return False
        ahead = held.cells[plan.k - held.k:]
        if len(ahead) < MIN_AHEAD:
            return False
        n = min(len(ahead), len(plan.cells))
        if ahead[:n] != plan.cells[:n]:
            return False
        frame = c.frames.get(plan.k)  # on that mission's cell for step k: on time
        return frame is not None and (frame.x, frame.y) == held.cells[plan.k - held.k - 1]

    def forget(self, c: Craft) -> None:
        """The craft's mission is not ours any more (a relaunch uploads its own)."""
        self.held.pop(c.index, None)
        trim = self.trims.pop(c.index, None)
        if trim is not None:
            trim.cancel()

    async def serve(self, c: Craft) -> None:
        """Forever: send the craft's newest plan while it is searching; a plan that
        failed stays pending until a newer one supersedes it."""
        self.forget(c)
        try:
            await self._serve(c)
        finally:
            self.forget(c)

    async def _serve(self, c: Craft) -> None:
        while True:
            await c.plan_ready.wait()
            c.plan_ready.clear()
            plan = c.pending_plan
            if not isinstance(plan, Plan) or c.status != SEARCHING:
                continue
            if self.mode == "mission" and self.held_continues(c, plan):
                c.uploads_skipped += 1
                speed = self._trim_held(c, plan)
                self.log.write("upload", vehicle=c.number, step=plan.k, skipped="held",
                               speed=round(speed, 2))
                continue
            try:
                if self.mode == "reposition":
                    await self._reposition(c, plan)
                else:
                    await self._upload(c, plan)
            except (HandshakeTimeout, MissionRejected, commands.CommandFailed) as exc:
                c.upload_failures += 1
                self.log.write("upload", vehicle=c.number, step=plan.k, failed=str(exc))
                if c.pending_plan is plan:  # nothing newer: try it again
                    c.plan_ready.set()

    async def _upload(self, c: Craft, plan: Plan) -> None:
        spec = self.scenario.vehicles[c.index]
        area = self.scenario.area
        speeds = self._leg_speeds(c, plan)
        items = mission_items(plan.cells, speeds, self.geo, spec.altitude_m,
                              ACCEPT_CELLS * area.cell_m, speed_type=c.dialect.speed_type,
                              yaw=c.dialect.yaw_unchanged)
        bad = outside_area(items, self.geo, area.width, area.height, self.margin_cells)
        if bad:
            c.refused_outside += 1
            self.log.write("upload", vehicle=c.number, step=plan.k,
                           refused=f"{len(bad)} waypoint(s) outside the area plus its margin",
                           at=[[round(i.lat, 7), round(i.lon, 7)] for i in bad])
            return
        # Fly the new mission from its first item, whatever the autopilot keeps.
        self.held.pop(c.index, None)  # while it changes, the vehicle holds no plan of ours
        began = c.link.vehicle_now()
        res = await fly_mission(c, items, in_search=True)
        self.held[c.index] = plan
        self.log.write("upload", vehicle=c.number, step=plan.k, items=len(items),
                       attempts=res.attempts, resent=res.resent,
                       took_s=round(c.link.vehicle_now() - began, 2),  # vehicle time
                       cells=[list(x) for x in plan.cells],
                       speeds=[round(i.param2, 2) for i in items
                               if i.command == mavlink.MAV_CMD_DO_CHANGE_SPEED])

    def _trim_held(self, c: Craft, plan: Plan) -> float:
        """The held mission's current leg at the speed an upload would give it (one
        DO_CHANGE_SPEED command instead of a whole mission): a held mission's legs are
        nominal, so without it a vehicle a little late stays late until the next upload.
        The speed holds until the mission's next speed item or the next step's trim.
        Sent beside the plans, not before the next one: a lost answer must not hold a
        newer plan back.  Returns the speed asked."""
        speed = self._leg_speeds(c, plan)[0]
        old = self.trims.pop(c.index, None)
        if old is not None:
            old.cancel()  # the newer trim replaces it
        self.trims[c.index] = asyncio.create_task(self._send_trim(c, plan.k, speed))
        return speed

    async def _send_trim(self, c: Craft, k: int, speed: float) -> None:
        try:
            await commands.send_command(c.link, c.expectations,
                                        commands.change_speed(speed, c.dialect.speed_type),
                                        vehicle_s=COMMAND_S, retries=1)
        except (HandshakeTimeout, commands.CommandFailed) as exc:
            self.log.write("upload", vehicle=c.number, step=k, trim_failed=str(exc))

    def _leg_speeds(self, c: Craft, plan: Plan) -> list[float]:
        return leg_speeds(plan, c.agent.state, c.position,
                          self.scenario.vehicles[c.index].speed_mps, self.geo,
                          self.scenario.step_s)

    async def _reposition(self, c: Craft, plan: Plan) -> None:
        spec = self.scenario.vehicles[c.index]
        lat, lon = self.geo.cell_center_latlon(*plan.cells[0])
        speed = self._leg_speeds(c, plan)[0]
        area = self.scenario.area
        if outside_area([waypoint(lat, lon, spec.altitude_m)], self.geo, area.width,
                        area.height, self.margin_cells):
            c.refused_outside += 1
            self.log.write("upload", vehicle=c.number, step=plan.k,
                           refused="the reposition lies outside the area plus its margin")
            return
        await commands.command_int(c.link, c.expectations,
                                   commands.reposition(speed, yaw=c.dialect.yaw_unchanged),
                                   lat, lon, spec.altitude_m, vehicle_s=COMMAND_S, retries=8)
        c.uploads += 1
        self.log.write("upload", vehicle=c.number, step=plan.k, reposition=list(plan.cells[0]),
                       speed=round(speed, 2))
