"""What the page draws, as JSON-ready dicts: one ``setup`` per page and a ``frame`` per
update (live, from the runner's state; replay, from an output directory).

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


def _r(v: float, nd: int = 3) -> float:
    return round(float(v), nd)


def _map(a: np.ndarray) -> list[float]:
    return [_r(v) for v in np.asarray(a, dtype=np.float64).T.ravel()]  # rows of y, x fastest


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


def _links(xy: np.ndarray, alive: np.ndarray, range_m: float, cell_m: float) -> list[list[int]]:
    m = comm_matrix(xy, range_m, cell_m, alive)
    return [[int(i), int(j)] for i, j in zip(*np.nonzero(np.triu(m, 1)), strict=True)]


def _range(r: float) -> float | None:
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
            "n": c.number, "x": _r(gx), "y": _r(gy),
            "hdg": None if p is None or not math.isfinite(p.heading_deg) else _r(p.heading_deg, 1),
            "status": c.status, "mode": c.mode, "track": track, "plan": plan,
        })
    r = sc.range_at(t_s)
    alive = np.array([c.status == SEARCHING for c in runner.crafts])
    pts = np.array(xy, dtype=np.float64) if xy else np.zeros((0, 2))
    counts = res.observations
    psi = None if counts is None else _map(np.power(sc.planner.eta, counts.astype(np.float64)))
    live = [c.agent for c in runner.crafts if c.status == SEARCHING]
    p_map = None
    if live and k >= 0:
        p_map = _map(np.max([a.p_map() for a in live], axis=0))
    caps = [{"x": _r(c.x), "y": _r(c.y), "cls": c.target_class, "vehicle": c.vehicle,
             "t": c.step * sc.step_s} for c in res.captures.values()]
    # The newest camera frame of each vehicle: what its sensor reported at that step.
    detections = []
    for c in runner.crafts:
        if c.frames:
            f = c.frames[max(c.frames)]
            detections += [{"x": d.x, "y": d.y, "vehicle": c.number, "false": d.target_id < 0}
                           for d in f.detections]
    return {
        "k": k, "t": t_s, "steps": runner.steps, "speed": _r(res.speed_factor, 1),
        "coverage": _r(res.coverage[-1], 4) if res.coverage else 0.0,
        "exchanges": int(sum(rec.exchanges for rec in res.records)),
        "captured": per_class([c["cls"] for c in caps]), "range_m": _range(r),
        "vehicles": vehicles, "links": _links(np.floor(pts), alive, r, sc.area.cell_m),
        "captures": caps, "detections": detections,
        "failures": [c.number for c in runner.crafts if c.status == LOST],
        "psi": psi, "p": p_map,
    }


def replay_frames(run: Any) -> list[dict[str, Any]]:
    """One frame per step of a finished run (:class:`mavsearch.export.run.Run`); the
    uncertainty map is rebuilt from the tracks (Eq. 23 over everyone's footprints)."""
    from sim_autopilot.world import footprint_cells

    sc = run.scenario
    a = sc.area
    steps = int(run.summary.get("steps", 0))
    n = len(sc.vehicles)
    by_vehicle = {t.number: t for t in run.uavs}
    counts = np.zeros((a.width, a.height), dtype=np.int64)
    coverage = run.summary.get("coverage_curve", [])
    geo = run.geo
    all_caps = []
    for c in run.captures:
        x, y = geo.latlon_to_grid(c.lat, c.lon)
        all_caps.append({"x": _r(x), "y": _r(y), "cls": c.target_class, "vehicle": c.vehicle,
                         "t": c.time_s})
    frames = []
    for k in range(steps):
        t_s = k * sc.step_s
        vehicles, xy, alive = [], [], []
        for v in range(1, n + 1):
            tr = by_vehicle.get(v)
            upto = 0 if tr is None else int(np.searchsorted(tr.time_s, t_s + 1e-9))
            here = tr is not None and upto > 0 and math.isclose(tr.time_s[upto - 1], t_s)
            last = tr.xy[upto - 1] if tr is not None and upto else None
            alive.append(here)
            xy.append(last if last is not None else (0.0, 0.0))
            if here and last is not None:
                fp = footprint_cells(int(last[0]), int(last[1]), sc.sensor.footprint_radius,
                                     a.width, a.height)
                counts[fp[:, 0], fp[:, 1]] += 1
            if last is None:
                continue
            # No "track": the page builds it from the frames before (a frame per step
            # carrying every track would make a replay quadratic in its length).
            vehicles.append({"n": v, "x": _r(last[0]), "y": _r(last[1]), "hdg": None,
                             "status": SEARCHING if here else LOST, "mode": "", "plan": []})
        r = sc.range_at(t_s)
        caps = [c for c in all_caps if c["t"] <= t_s + 1e-9]
        frames.append({
            "k": k, "t": t_s, "steps": steps, "speed": None,
            "coverage": _r(coverage[k], 4) if k < len(coverage) else None,
            "exchanges": None, "captured": per_class([c["cls"] for c in caps]),
            "range_m": _range(r), "vehicles": vehicles,
            "links": _links(np.floor(np.array(xy)), np.array(alive), r, a.cell_m),
            "captures": caps, "detections": [],
            "failures": [v for v in range(1, n + 1) if not alive[v - 1]],
            "psi": _map(np.power(sc.planner.eta, counts.astype(np.float64))), "p": None,
        })
    return frames
