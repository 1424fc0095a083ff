"""Dispatch on bad links and against bad plans: what is sent, what is held, what is refused.

Sans-IO parts (the cells of a plan, the area guard, a held mission), then the
guard against the emulator over loopback: a plan far outside the area is never
uploaded, whatever the planner said.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

from mavsearch.core.agent import Agent
from mavsearch.core.grid import UavState
from mavsearch.fly import mission_protocol
from mavsearch.fly.craft import SEARCHING, Craft, Position
from mavsearch.fly.dispatch import (
    LOOKAHEAD_CELLS,
    MIN_AHEAD,
    Dispatcher,
    Plan,
    leg_speeds,
    mission_items,
    outside_area,
    plan_cells,
)
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.handshake import request
from mavsearch.fly.link import VehicleLink, parse_url
from mavsearch.geo import GridGeo
from mavsearch.protocol import CameraFrame
from mavsearch.scenario import load_scenario

REPO = Path(__file__).resolve().parents[3]
SC = load_scenario(REPO / "missions" / "demo.toml")
GEO = GridGeo.from_area(SC.area)
W, H = SC.area.width, SC.area.height


def test_a_mission_holds_the_lookahead_straight_on_within_the_margin() -> None:
    cells = plan_cells(UavState(5, 5, 0), [], W, H)
    assert cells == [(5 + i, 5) for i in range(LOOKAHEAD_CELLS)]
    # At the east edge heading east: straight on up to the margin (2 cells here), then
    # along it; never a mission that ends at the edge, where a multicopter would brake.
    edge = plan_cells(UavState(15, 5, 0), [], W, H, margin=2)
    assert edge == [(15, 5), (16, 5), (17, 5), (17, 4), (17, 3)]
    assert plan_cells(UavState(15, 5, 0), [], W, H, margin=0) == \
        [(15, 5), (15, 4), (15, 3), (15, 2), (15, 1)]


def test_at_the_edge_the_buffer_follows_the_planned_turn() -> None:
    # Heading east into the east edge, the planner's next move turns right (+2, south):
    # the buffer takes that turn, not the least one that fits (-2, north).
    planned = [2, 0]
    cells = plan_cells(UavState(15, 5, 0), [], W, H, margin=0, planned=planned)
    assert cells == [(15, 5), (15, 6), (15, 7), (15, 8), (15, 9)]
    assert plan_cells(UavState(15, 5, 0), [], W, H, margin=0)[1] == (15, 4)  # no plan
    # Straight on inside the area ignores the plan ("straight" look-ahead).
    assert plan_cells(UavState(5, 5, 1), [], W, H, planned=planned)[:3] == \
        [(5, 5), (6, 6), (7, 7)]


def test_the_guard_names_every_waypoint_outside_the_area_and_its_margin() -> None:
    inside = mission_items([(0, 0), (15, 11)], [20.0, 20.0], GEO, 60.0, 20.0)
    assert outside_area(inside, GEO, W, H, 0.0) == []
    far = mission_items([(3, 3), (30, 3)], [20.0, 20.0], GEO, 60.0, 20.0)
    assert len(outside_area(far, GEO, W, H, 2.0)) == 2  # the waypoint and the loiter on it
    nan = [mission_protocol.waypoint(math.nan, 8.5, 60.0)]
    assert outside_area(nan, GEO, W, H, 2.0) == nan  # not a number is never inside
    # Within the margin is allowed: one cell beyond the edge, margin 2 cells.
    assert outside_area(mission_items([(16, 5)], [20.0], GEO, 60.0, 20.0), GEO, W, H, 2.0) == []


def _craft() -> Craft:
    c = Craft(0, VehicleLink(parse_url("udpin:127.0.0.1:9")), Agent(0, SC), step_s=SC.step_s)
    c.status = SEARCHING
    return c


def _craft_on(port: int) -> Craft:
    """A searching craft whose link listens on the emulator's ground ``port``, open."""
    c = _craft()
    c.link = VehicleLink(parse_url(f"udpin:127.0.0.1:{port}"))
    c.attach()
    c.link.open()
    return c


def test_a_plan_the_held_mission_already_flies_is_not_sent_again() -> None:
    d = Dispatcher(SC, GEO, FlightLog(None), "mission", "straight")
    c = _craft()
    held = Plan(3, [(5 + i, 5) for i in range(LOOKAHEAD_CELLS)], 20.0)
    d.held[c.index] = held
    on_track = CameraFrame(4, 20_000, 5, 5)  # frame 4 over held.cells[0]: on time
    c.frames[4] = on_track
    assert d.held_continues(c, Plan(4, [(6 + i, 5) for i in range(LOOKAHEAD_CELLS)], 25.0))
    # A turn is a new plan; so is the same plan flown a cell off.
    assert not d.held_continues(c, Plan(4, [(6, 6), (7, 7)], 25.0))
    c.frames[4] = CameraFrame(4, 20_000, 4, 5)
    assert not d.held_continues(c, Plan(4, [(6 + i, 5) for i in range(LOOKAHEAD_CELLS)], 25.0))
    # Fewer than MIN_AHEAD cells of the held mission left: extend it.
    c.frames[3 + LOOKAHEAD_CELLS - MIN_AHEAD + 1] = CameraFrame(0, 0, 0, 0)
    late = 3 + LOOKAHEAD_CELLS - MIN_AHEAD + 1
    assert not d.held_continues(c, Plan(late, held.cells[late - 3:], 40.0))


def test_a_plan_far_outside_is_never_uploaded(emulator_factory: Any) -> None:
    """The agent's state corrupted to a cell far off the grid: the dispatcher refuses the
    mission and counts it; the emulator's mission stays as it was."""
    emu = emulator_factory(vehicles=1, speed=20.0)

    async def main() -> None:
        c = _craft_on(emu.gcs_ports[0])
        try:
            assert await c.link.wait_heartbeat(10.0)
            d = Dispatcher(SC, GEO, FlightLog(None), "mission", "straight", margin_m=200.0)
            serving = asyncio.create_task(d.serve(c))
            c.agent.state = UavState(200, -40, 0)
            d.plan(c, 0, None, 0.0)
            for _ in range(50):
                await asyncio.sleep(0.02)
                if c.refused_outside:
                    break
            serving.cancel()
            assert c.refused_outside == 1 and c.uploads == 0
            count = await request(
                c.expectations,
                lambda _n: c.link.send(c.link.mav.mission_request_list_encode(1, 1, 0)),
                "MISSION_COUNT", timeout_s=0.5, retries=6)
            assert count.count == 0  # nothing reached the vehicle
        finally:
            c.link.close()

    asyncio.run(main())


def test_a_late_vehicle_on_a_held_mission_is_told_to_speed_up(emulator_factory: Any,
                                                               tmp_path: Path) -> None:
    """The held mission is not uploaded again, but its current leg gets the speed an
    upload would give it: one DO_CHANGE_SPEED, accepted by the emulator."""
    emu = emulator_factory(vehicles=1, speed=20.0)
    log_path = tmp_path / "flight.jsonl"

    async def main() -> None:
        c = _craft_on(emu.gcs_ports[0])
        try:
            assert await c.link.wait_heartbeat(10.0)
            log = FlightLog(log_path)
            d = Dispatcher(SC, GEO, log, "mission", "straight")
            serving = asyncio.create_task(d.serve(c))
            await asyncio.sleep(0.05)  # serving: it forgot any mission held before
            d.held[c.index] = Plan(3, [(5 + i, 5) for i in range(LOOKAHEAD_CELLS)], 20.0)
            c.frames[4] = CameraFrame(4, 20_000, 5, 5)  # on the held mission's cell
            c.agent.state = UavState(6, 5, 0)  # decided at step 4: straight on, held
            due = 5 * SC.step_s
            # At the frame's time half a cell short of the held cell's centre: late.
            lat, lon = GEO.grid_to_latlon(5.0, 5.5)
            c.position = Position(lat, lon, 60.0, 548.0, 90.0, due - SC.step_s)
            d.plan(c, 4, None, 0.0)
            for _ in range(200):
                await asyncio.sleep(0.02)
                if log.records:
                    break
            trim = d.trims[c.index]
            await asyncio.wait_for(trim, 10.0)  # the vehicle's answer
            serving.cancel()
            log.close()
            assert c.uploads_skipped == 1 and c.uploads == 0
            recs = [json.loads(line) for line in log_path.read_text().splitlines()]
            plan = c.pending_plan
            assert isinstance(plan, Plan)
            want = leg_speeds(plan, c.agent.state, c.position, SC.vehicles[0].speed_mps, GEO,
                              SC.step_s)[0]
            nominal = SC.area.cell_m / SC.step_s
            assert want > 1.2 * nominal  # so late that the trim is at its bound
            assert [r for r in recs if r["kind"] == "upload"] == [
                {**recs[0], "kind": "upload", "vehicle": 1, "step": 4, "skipped": "held",
                 "speed": round(want, 2)}]  # and no trim_failed: the vehicle accepted it
        finally:
            c.link.close()

    asyncio.run(main())
