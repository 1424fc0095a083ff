"""A vehicle's path as mission items: the fly driver's own waypoint items, framed by a
take-off and a return, with a home position.

Paths are in grid coordinates (cells; centres at +0.5).  Only the turning
points are kept (a straight run of cells is one leg), so a 600-step search
is tens of items, not hundreds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavsearch.core.solvers import Lawnmower
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import (
    FRAME_MISSION,
    FRAME_REL_ALT,
    MissionItem,
    change_speed,
    waypoint,
)
from mavsearch.geo import GridGeo
from mavsearch.scenario import Scenario

ACCEPT_CELLS = 0.2  # acceptance radius in cells, as fly's dispatch uses


@dataclass(frozen=True)
class Route:
    """What one vehicle is to fly: home (lat, lon, AMSL m) and its mission items."""

    vehicle: int  # 1-based
    home: tuple[float, float, float]
    items: list[MissionItem]
    altitude_m: float  # above home
    speed_mps: float


def turning_points(xy: np.ndarray) -> np.ndarray:
    """The first and last point and every point where the direction changes."""
    if len(xy) < 3:
        return xy
    step = np.diff(xy, axis=0)
    turn = np.any(step[1:] != step[:-1], axis=1)
    keep = np.concatenate([[True], turn, [True]])
    return xy[keep]


def route(scenario: Scenario, number: int, xy: np.ndarray) -> Route:
    """Take off over the first point, fly through the turning points of ``xy`` at the
    vehicle's cruise speed and altitude (relative to home), return to launch."""
    spec = scenario.vehicles[number - 1]
    geo = GridGeo.from_area(scenario.area)
    pts = turning_points(np.asarray(xy, dtype=np.float64))
    lat, lon = geo.grid_to_latlon_many(pts[:, 0], pts[:, 1])
    alt = spec.altitude_m
    accept = ACCEPT_CELLS * scenario.area.cell_m
    items = [MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, FRAME_REL_ALT, 0.0, 0.0, 0.0, math.nan,
                         float(lat[0]), float(lon[0]), alt),
             change_speed(spec.speed_mps)]
    items += [waypoint(float(a), float(o), alt, accept) for a, o in zip(lat, lon, strict=True)]
    items.append(MissionItem(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION, 0.0, 0.0, 0.0,
                             0.0, 0.0, 0.0, 0.0))  # no position: a mission-frame item, as QGC's
    home = (float(lat[0]), float(lon[0]), scenario.area.origin_alt_m)
    return Route(number, home, items, alt, spec.speed_mps)


def lawnmower_path(scenario: Scenario, number: int) -> np.ndarray:
    """The boustrophedon survey of UAV ``number``: from its start cell through the strip
    ends of its band (:class:`mavsearch.core.solvers.Lawnmower`), cell centres."""
    a = scenario.area
    mower = Lawnmower(number - 1, len(scenario.vehicles), a.width, a.height,
                      scenario.sensor.footprint_radius)
    start = scenario.vehicles[number - 1].start
    cells = [start, *(c for c in mower.waypoints if c != start)]
    return np.asarray(cells, dtype=np.float64) + 0.5
