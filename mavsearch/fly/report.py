"""A flight's result in the same shape as ``simulate``'s: the same summary and files.

The flight is turned into a :class:`mavsearch.simulate.SimResult` (tracks,
alive mask, coverage, exchanges, captures from the cameras' target ids) so
that ``summary_of`` / ``write_outputs`` make exactly the files ``simulate``
makes; what only a flight has (links, uploads, radio bytes, speed factor)
goes under the summary's ``fly`` key.  Failures are what was seen: a vehicle
lost and never heard again, or one that rebooted and could not be relaunched.

What the summary says agrees with the timeline: ``steps`` counts the steps of
the swarm clock the search went through (gaps when no vehicle flew included),
``steps_flown`` those in which at least one vehicle flew, ``alive_end`` is the
last timeline row's live count, and ``end_reason`` says why the search ended
(completed, interrupted, all vehicles lost).  :mod:`mavsearch.fly.replay`
makes the same summary from flight.jsonl alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.fly.runner import FlyResult, Runner, StepRecord, vehicle_facts
from mavsearch.report.result import Capture
from mavsearch.scenario import Scenario
from mavsearch.simulate import SimResult, summary_of, write_outputs


def sim_result_of(runner: Runner) -> SimResult:
    res: FlyResult = runner.result
    sc = runner.scenario
    obs = res.observations if res.observations is not None else np.zeros(
        (sc.area.width, sc.area.height), dtype=np.int64)
    return sim_result_from(sc, runner.opt.seed, runner.opt.policy, res.records, res.coverage,
                           obs, [res.captures[t] for t in sorted(res.captures)],
                           dict(res.modes), res.wall_s)


def sim_result_from(sc: Scenario, seed: int, policy: str, recs: Sequence[StepRecord],
                    coverage: Sequence[float], observations: np.ndarray,
                    captures: list[Capture], modes: dict[str, int], wall_s: float) -> SimResult:
    """A flight's steps as a SimResult (live, or read back from flight.jsonl)."""
    n = len(sc.vehicles)
    k = len(recs)
    tracks = np.zeros((k, n, 3), dtype=np.int64)
    alive = np.zeros((k, n), dtype=bool)
    for r in recs:
        tracks[r.k, :, :2] = r.cells
        tracks[r.k, :, 2] = r.headings
        alive[r.k] = r.alive
    sep = None
    for r in recs:
        idx = np.flatnonzero(r.alive)
        if len(idx) > 1:
            d = np.hypot(*(r.cells[idx, None, :] - r.cells[None, idx, :]).transpose(2, 0, 1))
            m = float(d[np.triu_indices(len(idx), 1)].min()) * sc.area.cell_m
            sep = m if sep is None else min(sep, m)
    return SimResult(
        scenario=sc,
        seed=seed,
        policy=policy,
        steps=k,
        tracks=tracks,
        alive=alive,
        coverage_curve=np.array(coverage[:k], dtype=np.float64),
        exchanges=np.array([r.exchanges for r in recs], dtype=np.int64),
        range_m=np.array([r.range_m for r in recs], dtype=np.float64),
        observations=observations,
        captures=captures,
        min_separation_m=sep,
        modes=modes,
        wall_s=wall_s,
    )


def fly_summary(runner: Runner, sim: SimResult | None = None) -> dict[str, Any]:
    sim = sim or sim_result_of(runner)
    res = runner.result
    out = summary_of(sim)
    vehicles = [vehicle_facts(c) for c in runner.crafts]
    radio = runner.radio
    fly_part = {
        "radio": runner.radio_mode,  # what was flown
        "dispatch": runner.opt.dispatch,
        "speed_factor": round(res.speed_factor, 2),
        "interrupted": res.interrupted,
        "notes": list(res.notes),
        "radio_bytes_per_message": round(radio.counters.bytes_per_message, 1) if radio else None,
        "radio_late": radio.counters.late if radio else 0,
        "radio_garbage": radio.dropped if radio else 0,
        "link_events": list(res.events),
        "vehicles": vehicles,
    }
    lost_step = {c.number: c.lost_since_step for c in runner.crafts}
    return finish_summary(out, sim, fly_part, res.end_reason or "setup failed",
                          res.cell_mismatch, res.missed_frames, lost_step)


def finish_summary(out: dict[str, Any], sim: SimResult, fly_part: dict[str, Any],
                   end_reason: str, cell_mismatch: int, missed_frames: int,
                   lost_step: dict[int, int | None]) -> dict[str, Any]:
    """The fly-only parts of a summary, the same from a live runner or from flight.jsonl."""
    step_s = sim.scenario.step_s
    failures = []
    for v in fly_part["vehicles"]:
        if v["status"] in ("lost", "failed"):
            seen = ("link lost, not heard again" if v["status"] == "lost"
                    else "rebooted and could not be relaunched")
            t = v.get("last_heard_mission_s")
            if t is None:
                t = max(lost_step.get(v["vehicle"]) or 0, 0) * step_s
            failures.append({"vehicle": v["vehicle"], "time_s": t, "seen": seen})
    flown = np.flatnonzero(sim.alive.any(axis=1)) if sim.steps else np.array([], dtype=int)
    out["failures"] = failures
    out["alive_end"] = int(sim.alive[-1].sum()) if sim.steps else 0
    out["steps_flown"] = len(flown)
    out["last_step_flown"] = int(flown[-1]) if len(flown) else None
    out["end_reason"] = end_reason
    out["fly"] = {**fly_part,
                  "mission_s": float(flown[-1]) * step_s if len(flown) else 0.0,
                  "end_reason": end_reason,
                  "cell_mismatch": cell_mismatch, "missed_frames": missed_frames}
    return out


def write_fly_outputs(runner: Runner, out_dir: str | Path) -> Path:
    sim = sim_result_of(runner)
    return write_outputs(sim, out_dir, fly_summary(runner, sim))
