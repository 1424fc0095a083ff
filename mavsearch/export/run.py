"""A finished run read back from its output directory (``simulate``, ``fly`` or ``demo --out``).

What is read: summary.json (seed, captures), tracks.csv (every UAV's cell and
every true target per step), scenario.toml (the area and the vehicles), and,
from a flight, flight.jsonl's ``connected`` records (each vehicle's
HEARTBEAT autopilot and type) and when the search began in UTC (the ``run``
record's ``utc``, and the first ``step``: mission time 0 is when that step's
frames were taken, ``lag_s`` before it was logged).  See
:mod:`mavsearch.report.writers`.
"""

from __future__ import annotations

import csv
import datetime as dt
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.errors import UsageError
from mavsearch.geo import GridGeo
from mavsearch.report.writers import TRACK_COLUMNS
from mavsearch.scenario import Area, Scenario, VehicleSpec, load_scenario

MAV_AUTOPILOT_PX4 = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_FIXED_WING = 1
MAV_TYPE_QUADROTOR = 2
AUTOPILOTS = {"px4": MAV_AUTOPILOT_PX4, "ardupilot": MAV_AUTOPILOT_ARDUPILOTMEGA}
VEHICLE_TYPES = {"fixed-wing": MAV_TYPE_FIXED_WING, "multicopter": MAV_TYPE_QUADROTOR}


@dataclass
class Track:
    """One UAV's or target's positions per step (rows where it was alive / inside)."""

    number: int  # 1-based
    time_s: np.ndarray  # (k,)
    xy: np.ndarray  # (k, 2) grid coordinates
    lat: np.ndarray
    lon: np.ndarray
    target_class: int = 0  # targets only
    # UAVs: the planner's heading (degrees counter-clockwise from east, tracks.csv's)
    heading_deg: np.ndarray | None = None


@dataclass
class Captured:
    target: int  # 1-based
    target_class: int
    vehicle: int
    time_s: float
    lat: float
    lon: float


@dataclass
class Airframe:
    """What the vehicles said they are (HEARTBEAT), or what the operator says."""

    autopilot: int = MAV_AUTOPILOT_PX4
    mav_type: int = MAV_TYPE_FIXED_WING


@dataclass
class Run:
    directory: Path
    scenario: Scenario
    summary: dict[str, Any]
    uavs: list[Track]
    targets: list[Track]
    captures: list[Captured]
    airframes: dict[int, Airframe] = field(default_factory=dict)  # heard in flight.jsonl
    start_utc: dt.datetime | None = None  # mission time 0, for a flight (flight.jsonl)

    @property
    def geo(self) -> GridGeo:
        return GridGeo.from_area(self.scenario.area)


def area_ring(area: Area) -> list[tuple[float, float]]:
    """The search area's corners as (lat, lon), counter-clockwise from the origin, closed."""
    geo = GridGeo.from_area(area)
    corners = [(0, 0), (area.width, 0), (area.width, area.height), (0, area.height), (0, 0)]
    return [geo.grid_to_latlon(x, y) for x, y in corners]


def vehicle(scenario: Scenario, number: int) -> VehicleSpec:
    return scenario.vehicles[number - 1]


def _read_json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise UsageError(f"{path}: cannot be read as JSON ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: not a run summary")
    return data


def _tracks(path: Path) -> tuple[list[Track], list[Track]]:
    try:
        with path.open(encoding="utf-8", newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        raise UsageError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not rows or tuple(rows[0]) != TRACK_COLUMNS:
        raise UsageError(f"{path}: not a tracks.csv (columns {', '.join(TRACK_COLUMNS)})")
    groups: dict[tuple[str, int], list[dict[str, str]]] = {}
    try:
        for r in rows:
            if r["alive"] == "1":
                groups.setdefault((r["kind"], int(r["id"])), []).append(r)
        out: dict[str, list[Track]] = {"uav": [], "target": []}
        for (kind, number), rs in sorted(groups.items()):
            out[kind].append(Track(
                number=number,
                time_s=np.array([float(r["time_s"]) for r in rs]),
                xy=np.array([[float(r["x"]), float(r["y"])] for r in rs]),
                lat=np.array([float(r["lat"]) for r in rs]),
                lon=np.array([float(r["lon"]) for r in rs]),
                target_class=int(rs[0]["class"] or 0),
                heading_deg=np.array([float(r["heading_deg"] or "nan") for r in rs]),
            ))
    except (KeyError, ValueError) as exc:
        raise UsageError(f"{path}: a malformed row ({exc})") from None
    return out["uav"], out["target"]


def _from_flight_log(path: Path) -> tuple[dict[int, Airframe], dt.datetime | None]:
    """Each vehicle's HEARTBEAT autopilot and type (flight.jsonl's ``connected`` records)
    and the UTC time of mission time 0 (the module docstring), of the log's last flight."""
    found: dict[int, Airframe] = {}
    start: dt.datetime | None = None
    if not path.is_file():
        return found, start
    run: dict[str, Any] | None = None
    with path.open(encoding="utf-8", errors="replace") as f:
        for line in f:
            if not any(k in line for k in ('"connected"', '"kind":"run"', '"kind":"step"')):
                continue
            try:
                rec = json.loads(line)
                kind = rec.get("kind")
                if kind == "link" and rec.get("event") == "connected":
                    found[int(rec["vehicle"])] = Airframe(int(rec["mav_autopilot"]),
                                                          int(rec["mav_type"]))
                elif kind == "run":
                    run, start = rec, None
                elif kind == "step" and run is not None and start is None and "utc" in run:
                    # Wall seconds from the run record back to mission time 0: the step
                    # was logged lag_s (mission seconds) after its time, k * step_s.
                    speed = max(float(rec.get("speed_factor") or 1.0), 1e-9)
                    behind = (float(rec.get("lag_s") or 0.0) + float(rec["mission_s"])) / speed
                    start = dt.datetime.fromisoformat(run["utc"]) + dt.timedelta(
                        seconds=float(rec["wall_s"]) - float(run["wall_s"]) - behind)
            except (ValueError, KeyError, TypeError, OverflowError):
                continue  # an older log without them, or a torn last line
    return found, start


def load_run(directory: str | Path) -> Run:
    """Read an output directory; a missing or foreign file is a :class:`UsageError`."""
    d = Path(directory)
    if not d.is_dir():
        raise UsageError(f"{d}: no such directory")
    for name in ("summary.json", "tracks.csv"):
        if not (d / name).is_file():
            raise UsageError(f"{d}: no {name} (not an output directory of simulate, fly or "
                             "demo --out)")
    summary = _read_json(d / "summary.json")
    scenario_file = d / "scenario.toml"
    if not scenario_file.is_file():
        scenario_file = Path(str(summary.get("scenario_file", "")))
    scenario = load_scenario(scenario_file)
    uavs, targets = _tracks(d / "tracks.csv")
    by_number = {t.number: t for t in targets}
    geo = GridGeo.from_area(scenario.area)
    captures = []
    for c in summary.get("captures", []):
        t = by_number.get(int(c["target"]) + 1)  # summary counts targets from 0
        if "x" in c and "y" in c:  # the detection cell's centre (a flight has no target rows)
            lat, lon = geo.grid_to_latlon(float(c["x"]), float(c["y"]))
        else:  # an older directory: the target's own row at that time
            at = np.flatnonzero(np.isclose(t.time_s, float(c["time_s"]))) if t else []
            if t is None or not len(at):
                continue  # the target had left the area in the same step (no row to place it)
            lat, lon = float(t.lat[at[0]]), float(t.lon[at[0]])
        captures.append(Captured(int(c["target"]) + 1, int(c["class"]), int(c["vehicle"]),
                                 float(c["time_s"]), lat, lon))
    airframes, start = _from_flight_log(d / "flight.jsonl")
    return Run(d, scenario, summary, uavs, targets, captures, airframes, start)
