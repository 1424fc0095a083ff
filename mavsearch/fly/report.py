"""A flight's summary and files: the same as ``simulate``'s, from the same result type.

The runner's :class:`~mavsearch.fly.runner.FlyResult` holds the swarm
engine's record, the one ``simulate`` fills (:mod:`mavsearch.swarm.engine`),
so the flight is a :class:`mavsearch.report.result.RunResult` like any run and
:mod:`mavsearch.report.run` makes its summary and files; a flight knows no
true targets, so its map draws the captures where they were seen and its
tracks.csv the UAVs only.  What only a flight has (links, uploads, radio bytes,
speed factor) goes under the summary's ``fly`` key.  Failures are what was
seen: a vehicle lost and never heard again, or one that rebooted and could not
be relaunched.

What the summary says agrees with the timeline: ``steps`` counts the steps of
the swarm clock the search went through (gaps when no vehicle flew included),
``steps_flown`` those in which at least one vehicle flew, ``alive_end`` is the
last timeline row's live count, and ``end_reason`` says why the search ended
(completed, interrupted, all vehicles lost, internal error).  :mod:`mavsearch.fly.replay`
makes the same summary from flight.jsonl alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.fly.runner import Runner, vehicle_facts
from mavsearch.report.result import RunResult
from mavsearch.report.run import summary_of, write_outputs


def run_result_of(runner: Runner) -> RunResult:
    return runner.result.run_result(runner.scenario)


def fly_summary(runner: Runner, run: RunResult | None = None) -> dict[str, Any]:
    run = run or run_result_of(runner)
    res = runner.result
    out = summary_of(run)
    vehicles = [vehicle_facts(c) for c in runner.crafts]
    fly_part = {
        "radio": runner.radio_mode,  # what was flown
        "dispatch": runner.opt.dispatch,
        "speed_factor": round(res.speed_factor, 2),
        "interrupted": res.interrupted,
        "notes": list(res.notes),
        **runner.exchange.totals(),
        "link_events": list(res.events),
        "vehicles": vehicles,
    }
    lost_step = {c.number: c.lost_since_step for c in runner.crafts}
    return finish_summary(out, run, fly_part, res.end_reason or "setup failed",
                          res.cell_mismatch, res.missed_frames, lost_step)


def finish_summary(out: dict[str, Any], run: RunResult, fly_part: dict[str, Any],
                   end_reason: str, cell_mismatch: int, missed_frames: int,
                   lost_step: dict[int, int | None]) -> dict[str, Any]:
    """The fly-only parts of a summary, the same from a live runner or from flight.jsonl."""
    step_s = run.scenario.step_s
    failures = []
    for v in fly_part["vehicles"]:
        if v["status"] in ("lost", "failed"):
            seen = ("link lost, not heard again" if v["status"] == "lost"
                    else "rebooted and could not be relaunched")
            t = v.get("last_heard_mission_s")
            if t is None:
                t = max(lost_step.get(v["vehicle"]) or 0, 0) * step_s
            failures.append({"vehicle": v["vehicle"], "time_s": t, "seen": seen})
    flown = np.flatnonzero(run.alive.any(axis=1)) if run.steps else np.array([], dtype=int)
    out["failures"] = failures
    out["alive_end"] = int(run.alive[-1].sum()) if run.steps else 0
    out["steps_flown"] = len(flown)
    out["last_step_flown"] = int(flown[-1]) if len(flown) else None
    out["end_reason"] = end_reason
    out["fly"] = {**fly_part,
                  "mission_s": float(flown[-1]) * step_s if len(flown) else 0.0,
                  "end_reason": end_reason,
                  "cell_mismatch": cell_mismatch, "missed_frames": missed_frames}
    return out


def write_fly_outputs(runner: Runner, out_dir: str | Path) -> Path:
    run = run_result_of(runner)
    return write_outputs(run, out_dir, fly_summary(runner, run))
