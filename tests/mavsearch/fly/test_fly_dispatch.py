"""Dispatch on bad links and against bad plans: what is sent, what is held, what is refused.

Sans-IO parts (the cells of a plan, the area guard, a held mission), then the
guard against the emulator over loopback: a plan far outside the area is never
uploaded, whatever the planner said.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import Any

from mavsearch.core.agent import Agent
from mavsearch.core.grid import UavState
from mavsearch.fly import mission_protocol
from mavsearch.fly.craft import SEARCHING, Craft
from mavsearch.fly.dispatch import (
    LOOKAHEAD_CELLS,
    MIN_AHEAD,
    Dispatcher,
    Plan,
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
    # At the east edge heading east: straight on stops at the margin (2 cells here).
    edge = plan_cells(UavState(15, 5, 0), [], W, H, margin=2)
    assert edge == [(15, 5), (16, 5), (17, 5)]
    assert plan_cells(UavState(15, 5, 0), [], W, H, margin=0) == [(15, 5)]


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
        c = _craft()
        c.link = VehicleLink(parse_url(f"udpin:127.0.0.1:{emu.gcs_ports[0]}"))
        c.attach()
        c.link.open()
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
