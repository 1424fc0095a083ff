"""``mavsearch report DIR``: a flight's report rebuilt from its flight.jsonl alone.

flight.jsonl (:mod:`mavsearch.fly.flightlog`) carries, for the last flight
in it (from its ``begin`` record on): the ``run`` record (the scenario's TOML
text, the grid origin flown, seed, policy, radio), one ``step`` record per
decision step (who flew it, cells, headings, exchanges, R, coverage, the cells
observed, the captures made), the decisions, the runner's notes and link
events, and, if fly ended at all, the ``end`` record (why, and each vehicle's
counters).  From these this module makes the same summary.json, timeline.csv,
map.png and coverage.png that fly writes (:mod:`mavsearch.fly.report`).  A log
without an ``end`` record is a flight that was killed: its report says so
(``end_reason``) and covers the steps the log holds; the vehicles' counters
are then what the log shows (status at the last step, uploads logged).

    mavsearch report DIR [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.errors import UsageError
from mavsearch.fly.report import finish_summary
from mavsearch.geo import footprint_cells
from mavsearch.report.result import Capture, RunRecord, RunResult
from mavsearch.report.run import summary_of, write_outputs
from mavsearch.scenario import Scenario, ScenarioError, parse_scenario
from mavsearch.swarm.engine import fold_separation

KILLED = "log ends without an end record (fly was killed)"
EXAMPLES = """\
examples:
  mavsearch report out/fly            # summary.json, timeline.csv, map.png, coverage.png again
  mavsearch report out/fly --json     # and the summary on stdout
"""
_NOT_THE_EVENT = ("kind", "wall_s", "report")


def read_log(path: Path) -> list[dict[str, Any]]:
    """The records of the last flight in ``path``; a torn last line (a kill) is skipped."""
    records: list[dict[str, Any]] = []
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise UsageError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    for n, line in enumerate(lines):
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            if n == len(lines) - 1:
                break  # cut off mid-write
            raise UsageError(f"{path}: line {n + 1} is not JSON") from None
        if not isinstance(rec, dict) or "kind" not in rec:
            raise UsageError(f"{path}: line {n + 1} is not a flight.jsonl record")
        if rec["kind"] == "begin":
            records = []  # a later flight appended to the same log: report that one
        records.append(rec)
    if not any(r["kind"] == "run" for r in records):
        raise UsageError(f"{path}: no search in it (no 'run' record: fly never got to the "
                         "search)")
    return records


def scenario_of(run: dict[str, Any]) -> Scenario:
    """The scenario flown, from the ``run`` record: its TOML text at the origin flown."""
    if not run.get("scenario_toml"):
        raise UsageError("flight.jsonl: the run record holds no scenario text")
    try:
        sc = parse_scenario(tomllib.loads(run["scenario_toml"]), source=run["scenario_file"])
    except (tomllib.TOMLDecodeError, ScenarioError) as exc:
        raise UsageError(f"flight.jsonl: its scenario does not load ({exc})") from None
    lat, lon = run["origin"]
    return replace(sc, area=replace(sc.area, origin_lat=lat, origin_lon=lon))


def flown_steps(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The ``step`` records, without the steps at the end that nobody flew (the runner's
    rule: they are not part of the search)."""
    steps = [r for r in records if r["kind"] == "step"]
    while steps and not any(steps[-1]["alive"]):
        steps.pop()
    return steps


def rebuild(records: list[dict[str, Any]]) -> tuple[RunResult, dict[str, Any]]:
    """(RunResult, summary) of the flight in ``records`` (see the module docstring)."""
    run = next(r for r in records if r["kind"] == "run")
    sc = scenario_of(run)
    area = sc.area
    steps = [r for r in records if r["kind"] == "step"]
    end = next((r for r in records if r["kind"] == "end"), None)
    n = len(sc.vehicles)

    flown = flown_steps(records)
    rec = RunRecord.empty(area.width, area.height, n)
    decisions = [r for r in records if r["kind"] == "decision" and r["step"] < len(flown)]
    heard: dict[int, list[tuple[int, list[int]]]] = {}
    for d in decisions:
        heard.setdefault(int(d["step"]), []).append((int(d["vehicle"]) - 1,
                                                     d.get("neighbours", [])))
        rec.modes[d["mode"]] = rec.modes.get(d["mode"], 0) + 1
        for extra in ("fallback", "evasive"):  # the engine's counters (older logs lack them)
            if d.get(extra):
                rec.modes[extra] = rec.modes.get(extra, 0) + 1
    prev = np.zeros((n, n), dtype=bool)
    for r in flown:
        cells = np.array(r["cells"], dtype=np.int64).reshape(n, 2)
        alive = np.array(r["alive"], dtype=bool)
        rec.add_step(cells, np.array(r["headings"], dtype=np.int64), alive, float(r["coverage"]))
        rng = r["range_m"]
        rec.exchanges.append(int(r["exchanges"]))
        rec.range_m.append(math.inf if rng is None else float(rng))
        for _vehicle, x, y in r["observed"]:
            fp = footprint_cells(x, y, sc.sensor.footprint_radius, area.width, area.height)
            rec.observations[fp[:, 0], fp[:, 1]] += 1
        for target, cls, vehicle, x, y in r["captures"]:
            rec.captures.setdefault(int(target), Capture(int(target), int(cls), int(r["step"]),
                                                         int(vehicle), float(x), float(y)))
        # Who heard whom at this step: the decisions' neighbours (the engine's links).
        links = np.zeros((n, n), dtype=bool)
        for i, nbs in heard.get(int(r["step"]), []):
            links[i, [int(j) for j in nbs]] = True
        fold_separation(rec, prev, alive, cells, area.cell_m, sc.planner.min_safe_distance_m)
        prev = links
    last_wall = float(flown[-1]["step_wall_s"]) if flown else 0.0
    wall_s = float(end["wall_s"]) if end else last_wall
    sim = RunResult.of(rec, sc, int(run["seed"]), run["policy"], wall_s=wall_s)

    events = [{k: v for k, v in r.items() if k not in _NOT_THE_EVENT} for r in records
              if r["kind"] == "link" and r.get("report")]
    lost_step: dict[int, int | None] = {}
    for e in events:
        if e["event"] == "lost":
            lost_step[e["vehicle"]] = e["step"]
    last = steps[-1] if steps else None
    fly_part = {
        "radio": run["radio"],
        "dispatch": run["dispatch"],
        "speed_factor": round(float(end["speed_factor"] if end else
                                    (last["speed_factor"] if last else 0.0)), 2),
        "interrupted": bool(end["interrupted"]) if end else True,
        "notes": [r["text"] for r in records if r["kind"] == "note" and r.get("report")],
        "radio_bytes_per_message": end["radio_bytes_per_message"] if end else None,
        "radio_late": end["radio_late"] if end else 0,
        "radio_garbage": end["radio_garbage"] if end else 0,
        "radio_rebroadcasts": end.get("radio_rebroadcasts", 0) if end else 0,
        "radio_duplicates": end.get("radio_duplicates", 0) if end else 0,
        "radio_missing": end.get("radio_missing", 0) if end else 0,
        "link_events": events,
        "vehicles": end["vehicles"] if end else _vehicles_from(records, run, last),
    }
    if end:
        reason, mismatch, missed = end["end_reason"], end["cell_mismatch"], end["missed_frames"]
    else:
        reason = KILLED
        mismatch = sum(r["mismatch"] for r in steps)
        missed = sum(r["missed"] for r in steps)
    summary = finish_summary(summary_of(sim), sim, fly_part, reason, mismatch, missed,
                             lost_step)
    return sim, summary


def _vehicles_from(records: list[dict[str, Any]], run: dict[str, Any],
                   last: dict[str, Any] | None) -> list[dict[str, Any]]:
    """A killed flight's vehicles: what the log shows of them."""
    out = []
    for i, v in enumerate(run["vehicles"]):
        ups = [r for r in records if r["kind"] == "upload" and r.get("vehicle") == v["vehicle"]]
        events = Counter(r["event"] for r in records if r["kind"] == "link" and r.get("report")
                         and r.get("vehicle") == v["vehicle"])
        out.append({**v, "status": last["status"][i] if last else "connecting",
                    "uploads": sum("items" in u or "reposition" in u for u in ups),
                    "upload_failures": sum("failed" in u for u in ups),
                    "lost": events["lost"], "rejoined": events["rejoined"],
                    "relaunched": events["relaunched"], "last_heard_mission_s": None})
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="a fly/demo --out directory (its "
                        "flight.jsonl is read; summary.json, timeline.csv, map.png and "
                        "coverage.png are written next to it)")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    from mavsearch.fly.cli import show_summary

    out = Path(args.dir)
    log = out / "flight.jsonl"
    if not out.is_dir():
        raise UsageError(f"{out}: not a directory")
    if not log.is_file():
        raise UsageError(f"{out}: has no flight.jsonl")
    sim, summary = rebuild(read_log(log))
    write_outputs(sim, out, summary)
    show_summary(summary, args.json)
    return 0
