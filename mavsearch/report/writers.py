"""Writing a run's files into a directory, all or nothing.

Besides the report (summary.json, timeline.csv, map.png, coverage.png) a run
leaves what ``mavsearch export`` needs to redraw it elsewhere: tracks.csv
(every UAV's cell and every true target per step, in grid and WGS-84
coordinates) and scenario.toml (the scenario file as given, before flags such
as ``--steps`` or ``--range-m``).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.geo import GridGeo
from mavsearch.report.summary import CLASSES

TRACK_COLUMNS = ("step", "time_s", "kind", "id", "class", "x", "y", "heading_deg", "alive",
                 "lat", "lon")


@dataclass
class TimelineData:
    """Per decision step k (arrays of length K): what timeline.csv holds."""

    time_s: np.ndarray
    coverage: np.ndarray
    exchanges: np.ndarray  # map fusions in this step
    captured: np.ndarray  # (K, 4) cumulative captures per class 1..4
    alive: np.ndarray  # live UAVs
    range_m: np.ndarray  # R(k * step_s)


@dataclass
class MapData:
    """What map.png draws, in grid coordinates (cells; centres at +0.5)."""

    width: int
    height: int
    uav_tracks: list[np.ndarray]  # per UAV (k_i, 2) cells it occupied while alive
    target_tracks: np.ndarray  # (K, T, 2) true positions
    target_alive: np.ndarray  # (K, T) bool
    target_classes: np.ndarray  # (T,)
    captures: list[tuple[float, float, int]]  # (x, y, class) where each was captured
    uncertainty: np.ndarray  # (W, H) final fused uncertainty map


@dataclass
class TrackData:
    """Per decision step k: where every UAV and every true target was (tracks.csv)."""

    time_s: np.ndarray  # (K,)
    uav_cells: np.ndarray  # (K, N, 2) int cell of each UAV
    uav_headings: np.ndarray  # (K, N) heading index psi (0 = east, counter-clockwise)
    uav_alive: np.ndarray  # (K, N) bool
    target_xy: np.ndarray  # (K, T, 2) grid coordinates of each true target
    target_alive: np.ndarray  # (K, T) bool: still inside the area
    target_classes: np.ndarray  # (T,)
    geo: GridGeo


def write_tracks_csv(path: Path, t: TrackData) -> None:
    """One row per step and UAV (kind "uav", at its cell centre) and per step and target
    (kind "target", class set); ids are 1-based; x, y grid coordinates (cells)."""
    k, n = t.uav_alive.shape
    n_t = t.target_alive.shape[1]
    uav_xy = t.uav_cells.astype(np.float64) + 0.5
    lat_u, lon_u = t.geo.grid_to_latlon_many(uav_xy[..., 0], uav_xy[..., 1])
    lat_t, lon_t = t.geo.grid_to_latlon_many(t.target_xy[..., 0], t.target_xy[..., 1])
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(TRACK_COLUMNS)
        for s in range(k):
            time_s = f"{t.time_s[s]:g}"
            for i in range(n):
                w.writerow([s, time_s, "uav", i + 1, "", f"{uav_xy[s, i, 0]:g}",
                            f"{uav_xy[s, i, 1]:g}", int(t.uav_headings[s, i]) % 8 * 45,
                            int(t.uav_alive[s, i]), f"{lat_u[s, i]:.7f}", f"{lon_u[s, i]:.7f}"])
            for j in range(n_t):
                w.writerow([s, time_s, "target", j + 1, int(t.target_classes[j]),
                            f"{t.target_xy[s, j, 0]:.4f}", f"{t.target_xy[s, j, 1]:.4f}", "",
                            int(t.target_alive[s, j]), f"{lat_t[s, j]:.7f}",
                            f"{lon_t[s, j]:.7f}"])


def write_summary_json(path: Path, summary: dict[str, Any]) -> None:
    path.write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def write_timeline_csv(path: Path, t: TimelineData) -> None:
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(["step", "time_s", "coverage", "exchanges",
                    *[f"captured_{c}" for c in CLASSES], "alive", "range_m"])
        for k in range(len(t.time_s)):
            r = float(t.range_m[k])
            w.writerow([k, f"{t.time_s[k]:g}", f"{t.coverage[k]:.6f}", int(t.exchanges[k]),
                        *[int(v) for v in t.captured[k]], int(t.alive[k]),
                        "inf" if np.isinf(r) else f"{r:g}"])


def write_report(
    out_dir: str | Path,
    summary: dict[str, Any],
    timeline: TimelineData,
    map_data: MapData,
    n_uavs: int,
    tracks: TrackData | None = None,
) -> Path:
    """Write summary.json, timeline.csv, map.png and coverage.png into ``out_dir``,
    and with ``tracks`` tracks.csv and scenario.toml (a copy of ``scenario_file``).

    Everything goes into a temporary directory next to ``out_dir`` first and
    is moved into place only when all the files exist, so an error leaves
    nothing half-written.
    """
    from mavsearch.report import plots  # matplotlib is slow to import: only when drawing

    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    writers: dict[str, Callable[[Path], None]] = {
        "summary.json": lambda p: write_summary_json(p, summary),
        "timeline.csv": lambda p: write_timeline_csv(p, timeline),
        "map.png": lambda p: plots.plot_map(p, map_data),
        "coverage.png": lambda p: plots.plot_coverage(
            p, timeline, n_uavs, map_data.width * map_data.height),
    }
    if tracks is not None:
        writers["tracks.csv"] = lambda p: write_tracks_csv(p, tracks)
        source = Path(summary["scenario_file"])
        if source.is_file():
            writers["scenario.toml"] = lambda p: shutil.copyfile(source, p)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)  # mkdtemp makes it 0700; the result should look like mkdir's
    try:
        for name, write in writers.items():
            write(tmp / name)
        if not out.exists():
            tmp.rename(out)
            return out
        for name in writers:  # an existing directory: replace our files, keep the rest
            os.replace(tmp / name, out / name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out
