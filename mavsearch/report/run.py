"""A finished run (:class:`~mavsearch.report.result.RunResult`) as its summary and files.

The same for ``simulate`` and ``fly``: what only a flight has (links, uploads,
radio bytes, speed factor) is added by fly under the summary's ``fly`` key
(:mod:`mavsearch.fly.report`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.geo import GridGeo
from mavsearch.report.result import RunResult
from mavsearch.report.summary import build_summary
from mavsearch.report.writers import MapData, TimelineData, TrackData, write_report

__all__ = ["map_of", "summary_of", "timeline_of", "tracks_of", "write_outputs"]


def summary_of(result: RunResult) -> dict[str, Any]:
    """The run summary (``--json`` output, summary.json)."""
    sc = result.scenario
    failures = [
        {"vehicle": i + 1, "time_s": ft}
        for i in range(result.n_uavs)
        if (ft := sc.failure_time(i + 1)) is not None and ft < result.steps * sc.step_s
    ]
    captures = [
        {"target": c.target, "class": c.target_class, "step": c.step,
         "time_s": c.step * sc.step_s, "vehicle": c.vehicle, "x": c.x, "y": c.y}
        for c in result.captures
    ]
    return build_summary(
        scenario=sc.name,
        scenario_file=sc.source,
        seed=result.seed,
        policy=result.policy,
        step_s=sc.step_s,
        n_uavs=result.n_uavs,
        n_cells=sc.area.width * sc.area.height,
        coverage_curve=result.coverage_curve,
        target_classes=[t.target_class for t in sc.targets],
        captures=captures,
        exchanges=result.total_exchanges,
        min_separation_m=result.min_separation_m,
        failures=failures,
        alive_end=int(result.alive[-1].sum()) if result.steps else result.n_uavs,
        wall_s=result.wall_s,
        extra={"modes": dict(sorted(result.modes.items())),
               "algorithm": sc.planner.algorithm,
               "min_separation_in_range_m": result.min_separation_in_range_m,
               "close_out_of_range": result.close_out_of_range},
    )


def timeline_of(result: RunResult) -> TimelineData:
    return TimelineData(
        time_s=result.time_s,
        coverage=result.coverage_curve,
        exchanges=result.exchanges,
        captured=result.captured_curve(),
        alive=result.alive.sum(axis=1),
        range_m=result.range_m,
    )


def map_of(result: RunResult) -> MapData:
    """The map's data; the true targets only where the run has them (a flight has none)."""
    k = result.steps
    truth = result.truth
    if truth is not None:
        tracks, alive, classes = truth.tracks[:k], truth.alive[:k], truth.classes
    else:
        tracks, alive = np.zeros((k, 0, 2)), np.zeros((k, 0), dtype=bool)
        classes = np.zeros(0, dtype=np.int64)
    return MapData(
        width=result.scenario.area.width,
        height=result.scenario.area.height,
        uav_tracks=[result.tracks[result.alive[:, i], i, :2] for i in range(result.n_uavs)],
        target_tracks=tracks,
        target_alive=alive,
        target_classes=classes,
        captures=[(c.x, c.y, c.target_class) for c in result.captures],
        uncertainty=result.uncertainty(),
    )


def tracks_of(result: RunResult, map_data: MapData) -> TrackData:
    return TrackData(
        time_s=result.time_s,
        uav_cells=result.tracks[:, :, :2],
        uav_headings=result.tracks[:, :, 2],
        uav_alive=result.alive,
        target_xy=map_data.target_tracks,
        target_alive=map_data.target_alive,
        target_classes=map_data.target_classes,
        geo=GridGeo.from_area(result.scenario.area),
    )


def write_outputs(
    result: RunResult, out_dir: str | Path, summary: dict[str, Any] | None = None
) -> Path:
    """summary.json, timeline.csv, map.png, coverage.png, tracks.csv and scenario.toml
    into ``out_dir`` (all or nothing)."""
    map_data = map_of(result)
    return write_report(out_dir, summary or summary_of(result), timeline_of(result),
                        map_data, result.n_uavs, tracks_of(result, map_data))
