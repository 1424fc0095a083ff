"""What the page draws, as JSON-ready dicts: one ``setup`` per page and a ``frame`` per
update (live, from the runner's state; replay, from an output directory:
:mod:`mavsearch.web.replay`).

Positions are grid coordinates (cells; x east, y north); the page maps them to
lat/lon through the area's four corners.  Maps are lists of W*H values, row
y = 0 first.  A frame is built only from state the runner already holds: it
never waits for the vehicles or the planner.
"""

from __future__ import annotations

import math
from typing import Any

import matplotlib.colors as mcolors
import numpy as np

from mavsearch.core.comm import comm_matrix
from mavsearch.core.grid import DX, DY
from mavsearch.fly.craft import LOST, SEARCHING
from mavsearch.geo import GridGeo
from mavsearch.report.plots import CLASS_STYLE, uav_style
from mavsearch.report.summary import per_class
from mavsearch.scenario import Scenario


def rounded(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def map_values(a: np.ndarray) -> list[float]:
    return [rounded(v) for v in np.asarray(a, dtype=np.float64).T.ravel()]  # rows of y, x fastest


def setup_of(sc: Scenario, mode: str, tiles: str | None) -> dict[str, Any]:
    geo = GridGeo.from_area(sc.area)
    w, h = sc.area.width, sc.area.height
    corners = {k: list(geo.grid_to_latlon(x, y)) for k, (x, y) in
               {"sw": (0, 0), "se": (w, 0), "ne": (w, h), "nw": (0, h)}.items()}
    return {
        "mode": mode, "scenario": sc.name, "width": w, "height": h, "cell_m": sc.area.cell_m,
        "corners": corners, "step_s": sc.step_s, "steps": sc.steps, "tiles": tiles,
        "uav_colours": [mcolors.to_hex(uav_style(i)[0]) for i in range(len(sc.vehicles))],
        "class_colours": {str(c): mcolors.to_hex(s[0]) for c, s in CLASS_STYLE.items()},
        "targets": per_class([t.target_class for t in sc.targets]),
    }


def planned_cells(x: int, y: int, heading: int, sequence: tuple[int, ...]) -> list[list[int]]:
    """The cells a planned turn sequence visits from (x, y, heading) (Eq. 2-3)."""
    out = []
    for u in sequence:
        heading = (heading + u) % 8
        x, y = x + int(DX[heading]), y + int(DY[heading])
        out.append([x, y])
    return out


def links_in_range(xy: np.ndarray, alive: np.ndarray, range_m: float,
                   cell_m: float) -> list[list[int]]:
    """The pairs (0-based, i < j) of live vehicles in radio range (Eq. 26-27)."""
    m = comm_matrix(xy, range_m, cell_m, alive)
    return [[int(i), int(j)] for i, j in zip(*np.nonzero(np.triu(m, 1)), strict=True)]


def range_or_none(r: float) -> float | None:
    return None if math.isinf(r) else float(r)


def live_frame(runner: Any) -> dict[str, Any]:
    """The flight now: from :class:`mavsearch.fly.runner.Runner`'s state, read only."""
    sc, res = runner.scenario, runner.result
    k = len(res.records) - 1
    t_s = max(k, 0) * sc.step_s
    geo = runner.geo
    vehicles, xy = [], []
    for c in runner.crafts:
        p = c.position
        if p is not None:
            gx, gy = geo.latlon_to_grid(p.lat, p.lon)
        else:
            gx, gy = c.agent.state.x + 0.5, c.agent.state.y + 0.5
        xy.append((gx, gy))
        dec = c.last_decision
        s = c.agent.state
        track = [[int(r.cells[c.index][0]), int(r.cells[c.index][1])] for r in res.records
                 if r.alive[c.index]]
        plan = [[s.x, s.y]]
        if dec is not None:
            plan += planned_cells(s.x, s.y, s.heading, tuple(dec.sequence[1:]))
        vehicles.append({
            "n": c.number, "x": rounded(gx), "y": rounded(gy),
            "hdg": None if p is None or not math.isfinite(p.heading_deg)
            else rounded(p.heading_deg, 1),
            "status": c.status, "mode": c.mode, "track": track, "plan": plan,
        })
    r = sc.range_at(t_s)
    alive = np.array([c.status == SEARCHING for c in runner.crafts])
    pts = np.array(xy, dtype=np.float64) if xy else np.zeros((0, 2))
    counts = res.observations
    psi = None if counts is None else map_values(np.power(sc.planner.eta,
                                                          counts.astype(np.float64)))
    live = [c.agent for c in runner.crafts if c.status == SEARCHING]
    p_map = None
    if live and k >= 0:
        p_map = map_values(np.max([a.p_map() for a in live], axis=0))
    caps = [{"x": rounded(c.x), "y": rounded(c.y), "cls": c.target_class, "vehicle": c.vehicle,
             "t": c.step * sc.step_s} for c in res.captures.values()]
    # Each vehicle's camera frame of step k, the step the rest of the frame shows (a
    # newer one may be in already: it is the next step's), as flight.jsonl keeps it.
    detections = []
    last = res.records[-1] if res.records else None
    for c in runner.crafts:
        f = None if last is None else c.frames.get(last.k)
        if f is not None and last is not None and last.alive[c.index]:
            detections += [{"x": d.x, "y": d.y, "vehicle": c.number, "false": d.target_id < 0}
                           for d in f.detections]
    return {
        "k": k, "t": t_s, "steps": runner.steps, "speed": rounded(res.speed_factor, 1),
        "coverage": rounded(res.coverage[-1], 4) if res.coverage else 0.0,
        "exchanges": int(sum(rec.exchanges for rec in res.records)),
        "captured": per_class([c["cls"] for c in caps]), "range_m": range_or_none(r),
        "vehicles": vehicles, "links": links_in_range(np.floor(pts), alive, r, sc.area.cell_m),
        "captures": caps, "detections": detections,
        "failures": [c.number for c in runner.crafts if c.status == LOST],
        "psi": psi, "p": p_map,
    }
