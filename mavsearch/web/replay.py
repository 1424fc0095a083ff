"""``mavsearch view DIR``'s frames: one per step of a finished run, in the live page's form.

From a ``fly``/``demo`` directory, flight.jsonl (:mod:`mavsearch.fly.flightlog`)
holds what the live page showed: each vehicle's reported position, heading and
mode at the step (``telemetry`` records with a ``step``), its status, planner
cell and what its camera reported (``step``), the decided plan (``decision``),
the map exchanges (``step``), the captures, and the target-probability map
every few steps (``maps``).  The uncertainty map is rebuilt from the cells the
steps observed (Eq. 23 over everyone's footprints) and the radio links from
the positions and R(t) (Eq. 26-27), as the live page draws them.  A killed
flight replays the steps its log holds.

From a ``simulate`` directory (no flight.jsonl): tracks.csv (cells and
headings) and timeline.csv (exchanges); a headless run records no
target-probability map, so the page has none to switch to.

Frames carry no tracks: the page builds them from the frames before (a frame
per step carrying every track would make a replay quadratic in its length),
from each vehicle's ``cell`` at the steps it ``flew``.  The target-probability
map is sent in the frames of its records only and the page keeps the last one.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.errors import UsageError
from mavsearch.export.run import load_run
from mavsearch.fly.craft import LOST, SEARCHING
from mavsearch.fly.flightlog import decode_map
from mavsearch.fly.replay import flown_steps, read_log, scenario_of
from mavsearch.geo import GridGeo, footprint_cells
from mavsearch.report.summary import per_class
from mavsearch.scenario import Scenario
from mavsearch.web.frames import (
    links_in_range,
    map_values,
    planned_cells,
    range_or_none,
    rounded,
)


def observe(counts: np.ndarray, cells: np.ndarray, radius: int) -> None:
    """Count one observation of every footprint cell of the sensors over ``cells`` (m, 2),
    one sensor at a time (Eq. 23: a cell two sensors saw was observed twice)."""
    w, h = counts.shape
    for x, y in np.asarray(cells, dtype=np.int64).reshape(-1, 2):
        fp = footprint_cells(int(x), int(y), radius, w, h)
        counts[fp[:, 0], fp[:, 1]] += 1


def replay_of(directory: Path) -> tuple[Scenario, list[dict[str, Any]]]:
    """(scenario, frames) of the run in ``directory``: its flight log if it has one."""
    if not directory.is_dir():
        raise UsageError(f"{directory}: no such directory")
    log = directory / "flight.jsonl"
    if log.is_file():
        records = read_log(log)
        return scenario_of(next(r for r in records if r["kind"] == "run")), \
            flight_frames(records)
    run = load_run(directory)
    return run.scenario, run_frames(run)


def flight_frames(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One frame per flown step of the flight in ``records`` (the module docstring)."""
    run = next(r for r in records if r["kind"] == "run")
    sc = scenario_of(run)
    planned = int(run.get("steps") or sc.steps)
    a = sc.area
    geo = GridGeo.from_area(a)
    n = len(sc.vehicles)
    telemetry: dict[tuple[int, int], dict[str, Any]] = {}
    decisions: dict[tuple[int, int], dict[str, Any]] = {}
    maps: dict[int, dict[str, Any]] = {}
    for r in records:
        kind = r["kind"]
        if kind == "telemetry" and "step" in r and "lat" in r:
            telemetry[(int(r["step"]), int(r["vehicle"]))] = r
        elif kind == "decision" and "cell" in r:
            decisions[(int(r["step"]), int(r["vehicle"]))] = r
        elif kind == "maps":
            maps[int(r["step"])] = r
    steps = flown_steps(records)
    counts = np.zeros((a.width, a.height), dtype=np.int64)
    captured: dict[int, dict[str, Any]] = {}
    exchanges = 0
    frames = []
    for r in steps:
        k = int(r["step"])
        t_s = k * sc.step_s
        observe(counts, np.array([[x, y] for _v, x, y in r["observed"]], dtype=np.int64
                                 ).reshape(-1, 2), sc.sensor.footprint_radius)
        for target, cls, vehicle, x, y in r["captures"]:
            captured.setdefault(int(target), {"x": rounded(x), "y": rounded(y), "cls": int(cls),
                                              "vehicle": int(vehicle), "t": t_s})
        exchanges += int(r["exchanges"])
        vehicles, xy = [], []
        for i in range(n):
            number = i + 1
            cell = [int(v) for v in r["cells"][i]]
            tel = telemetry.get((k, number))
            if tel is not None:
                gx, gy = geo.latlon_to_grid(float(tel["lat"]), float(tel["lon"]))
                hdg = tel.get("heading_deg")
                hdg = None if hdg is None or not math.isfinite(hdg) else rounded(hdg, 1)
            else:  # no position heard yet: where the planner has it
                gx, gy, hdg = cell[0] + 0.5, cell[1] + 0.5, None
            xy.append((gx, gy))
            dec = decisions.get((k, number))
            plan: list[list[int]] = []
            if dec is not None:  # as the live page: from the decided cell, its heading on
                nx, ny = (int(v) for v in dec["cell"])
                heading = (int(r["headings"][i]) + int(dec["u"])) % 8  # Eq. 4
                plan = [[nx, ny], *planned_cells(nx, ny, heading,
                                                 tuple(dec.get("sequence", [])[1:]))]
            vehicles.append({"n": number, "x": rounded(gx), "y": rounded(gy), "hdg": hdg,
                             "status": r["status"][i], "mode": tel["mode"] if tel else "",
                             "plan": plan, "cell": cell, "flew": bool(r["alive"][i])})
        searching = np.array([s == SEARCHING for s in r["status"]])
        rng = math.inf if r["range_m"] is None else float(r["range_m"])
        caps = [captured[t] for t in sorted(captured)]
        frame = {
            "k": k, "t": t_s, "steps": planned, "speed": rounded(r["speed_factor"], 1),
            "coverage": rounded(r["coverage"], 4), "exchanges": exchanges,
            "captured": per_class([c["cls"] for c in caps]), "range_m": range_or_none(rng),
            "vehicles": vehicles,
            "links": links_in_range(np.floor(np.array(xy, dtype=np.float64)), searching, rng,
                                    a.cell_m),
            "captures": caps,
            "detections": [{"x": int(x), "y": int(y), "vehicle": int(v), "false": bool(f)}
                           for v, x, y, f in r.get("detections", [])],
            "failures": [i + 1 for i, s in enumerate(r["status"]) if s == LOST],
            "psi": map_values(np.power(sc.planner.eta, counts.astype(np.float64))),
        }
        if k in maps:
            try:
                frame["p"] = map_values(decode_map(maps[k]["p"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise UsageError(f"flight.jsonl: the maps record of step {k} is "
                                 f"malformed ({exc})") from None
        frames.append(frame)
    return frames


def _exchanges(directory: Path, steps: int) -> list[int] | None:
    """timeline.csv's map exchanges per step, or None where it has none."""
    try:
        with (directory / "timeline.csv").open(encoding="utf-8", newline="") as f:
            rows = list(csv.DictReader(f))
        per_step = [int(r["exchanges"]) for r in rows]
    except (OSError, KeyError, ValueError):
        return None
    return per_step if len(per_step) >= steps else None


def run_frames(run: Any) -> list[dict[str, Any]]:
    """One frame per step of a headless run (:class:`mavsearch.export.run.Run`): tracks.csv
    and timeline.csv; the uncertainty map rebuilt from the tracks (Eq. 23)."""
    sc = run.scenario
    a = sc.area
    steps = int(run.summary.get("steps", 0))
    n = len(sc.vehicles)
    by_vehicle = {t.number: t for t in run.uavs}
    counts = np.zeros((a.width, a.height), dtype=np.int64)
    coverage = run.summary.get("coverage_curve", [])
    per_step = _exchanges(run.directory, steps)
    exchanges = None if per_step is None else np.cumsum(per_step)
    geo = run.geo
    all_caps = []
    for c in run.captures:
        x, y = geo.latlon_to_grid(c.lat, c.lon)
        all_caps.append({"x": rounded(x), "y": rounded(y), "cls": c.target_class,
                         "vehicle": c.vehicle, "t": c.time_s})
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
                observe(counts, np.array([[int(last[0]), int(last[1])]]),
                        sc.sensor.footprint_radius)
            if last is None or tr is None:
                continue
            # tracks.csv's heading is the planner's (counter-clockwise from east): compass.
            h = math.nan if tr.heading_deg is None else float(tr.heading_deg[upto - 1])
            hdg = rounded((90.0 - h) % 360.0, 1) if math.isfinite(h) else None
            vehicles.append({"n": v, "x": rounded(last[0]), "y": rounded(last[1]), "hdg": hdg,
                             "status": SEARCHING if here else LOST, "mode": "", "plan": [],
                             "cell": [math.floor(last[0]), math.floor(last[1])], "flew": here})
        r = sc.range_at(t_s)
        caps = [c for c in all_caps if c["t"] <= t_s + 1e-9]
        frames.append({
            "k": k, "t": t_s, "steps": steps, "speed": None,
            "coverage": rounded(coverage[k], 4) if k < len(coverage) else None,
            "exchanges": None if exchanges is None else int(exchanges[k]),
            "captured": per_class([c["cls"] for c in caps]),
            "range_m": range_or_none(r), "vehicles": vehicles,
            "links": links_in_range(np.floor(np.array(xy)), np.array(alive), r, a.cell_m),
            "captures": caps, "detections": [],
            "failures": [v for v in range(1, n + 1) if not alive[v - 1]],
            "psi": map_values(np.power(sc.planner.eta, counts.astype(np.float64))),
        })
    return frames
