"""A flight's result in the same shape as ``simulate``'s: the same summary and files.

The flight is turned into a :class:`mavsearch.simulate.SimResult` (tracks,
alive mask, coverage, exchanges, captures from the cameras' target ids) so
that ``summary_of`` / ``write_outputs`` make exactly the files ``simulate``
makes; what only a flight has (links, uploads, radio bytes, speed factor)
goes under the summary's ``fly`` key.  Failures are what was seen: a vehicle
lost and never heard again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.fly.craft import Craft
from mavsearch.fly.runner import FlyResult, Runner
from mavsearch.simulate import SimResult, summary_of, write_outputs


def sim_result_of(runner: Runner) -> SimResult:
    res: FlyResult = runner.result
    sc = runner.scenario
    n = len(sc.vehicles)
    recs = res.records
    k = len(recs)
    tracks = np.zeros((k, n, 3), dtype=np.int64)
    alive = np.zeros((k, n), dtype=bool)
    for r in recs:
        tracks[r.k, :, :2] = r.cells
        tracks[r.k, :, 2] = r.headings
        alive[r.k] = r.alive
    obs = res.observations if res.observations is not None else np.zeros(
        (sc.area.width, sc.area.height), dtype=np.int64)
    sep = None
    for r in recs:
        idx = np.flatnonzero(r.alive)
        if len(idx) > 1:
            d = np.hypot(*(r.cells[idx, None, :] - r.cells[None, idx, :]).transpose(2, 0, 1))
            m = float(d[np.triu_indices(len(idx), 1)].min()) * sc.area.cell_m
            sep = m if sep is None else min(sep, m)
    return SimResult(
        scenario=sc,
        seed=runner.opt.seed,
        policy=runner.opt.policy,
        steps=k,
        tracks=tracks,
        alive=alive,
        coverage_curve=np.array(res.coverage[:k]),
        exchanges=np.array([r.exchanges for r in recs], dtype=np.int64),
        range_m=np.array([r.range_m for r in recs]),
        observations=obs,
        captures=[res.captures[t] for t in sorted(res.captures)],
        min_separation_m=sep,
        modes=dict(res.modes),
        wall_s=res.wall_s,
    )


def _last_heard_mission_s(c: Craft, step_s: float) -> float:
    """Mission time of the last message from a vehicle, on its own clock: its
    frames tie time_boot_ms to steps (frame k is taken at k * step_s).  Without
    a frame, the step at which it was marked lost."""
    if c.frames and c.link.vehicle_time_s > 0:
        f = next(iter(c.frames.values()))
        t0 = f.time_boot_ms / 1000.0 - f.frame * step_s
        return round(max(c.link.vehicle_time_s - t0, 0.0), 1)
    return max(c.lost_since_step or 0, 0) * step_s


def fly_summary(runner: Runner, sim: SimResult | None = None) -> dict[str, Any]:
    sim = sim or sim_result_of(runner)
    res = runner.result
    out = summary_of(sim)
    step_s = runner.scenario.step_s
    failures = []
    for c in runner.crafts:
        if c.status == "lost":
            failures.append({"vehicle": c.number, "time_s": _last_heard_mission_s(c, step_s),
                             "seen": "link lost, not heard again"})
    out["failures"] = failures
    out["alive_end"] = len(runner.crafts) - len(failures)
    radio = runner.radio
    out["fly"] = {
        "radio": runner.radio_mode,  # what was flown
        "dispatch": runner.opt.dispatch,
        "mission_s": res.mission_s,
        "speed_factor": round(res.speed_factor, 2),
        "interrupted": res.interrupted,
        "cell_mismatch": res.cell_mismatch,
        "missed_frames": res.missed_frames,
        "notes": list(res.notes),
        "radio_bytes_per_message": round(radio.counters.bytes_per_message, 1) if radio else None,
        "radio_late": radio.counters.late if radio else 0,
        "radio_garbage": radio.dropped if radio else 0,
        "link_events": list(res.events),
        "vehicles": [
            {
                "vehicle": c.number, "url": c.link.url, "sysid": c.link.sysid,
                "autopilot": c.dialect.name, "status": c.status, "uploads": c.uploads,
                "upload_retries": c.upload_retries, "upload_failures": c.upload_failures,
                "lost": c.lost_count, "rejoined": c.rejoined_count,
                "garbage": c.link.counters.garbage, "dropped": c.dropped,
                "skipped_unused": c.link.counters.skipped,
                "simulated_camera": c.simulated_camera,
            }
            for c in runner.crafts
        ],
    }
    return out


def write_fly_outputs(runner: Runner, out_dir: str | Path) -> Path:
    sim = sim_result_of(runner)
    return write_outputs(sim, out_dir, fly_summary(runner, sim))
