"""Writing a run's files into a directory, all or nothing."""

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

from mavsearch.report.summary import CLASSES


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
) -> Path:
    """Write summary.json, timeline.csv, map.png and coverage.png into ``out_dir``.

    Everything goes into a temporary directory next to ``out_dir`` first and
    is moved into place only when all four files exist, so an error leaves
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
