"""From DIR/runs.csv to the sweep's results: per point the mean and 95 % interval.

The interval is Student's t interval for the mean over the point's seeds
(``mean ± t(0.975, n-1)·s/√n``); with one run there is none.  A run whose
coverage never reached 95 % has no k95: k95's mean is over the runs that
reached it, and ``k95_runs`` says how many did.  Everything is read back
from runs.csv, so a resumed sweep is summarised from all its rows alike.
"""

from __future__ import annotations

import csv
import io
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mavsearch.sweep.plan import Plan
from mavsearch.sweep.store import atomic_write

__all__ = ["PointSummary", "Stat", "print_table", "read_rows", "summarise", "write_summary"]

# Columns of runs.csv that are measured per run (coverage_k* added per sweep).
METRICS = ("coverage", "k95", "captured", "captured_1", "captured_2", "captured_3",
           "captured_4", "mean_capture_step", "exchanges", "min_separation_m", "failures",
           "alive_end", "wall_s")


@dataclass(frozen=True)
class Stat:
    n: int
    mean: float  # nan when n == 0
    half: float  # half-width of the 95 % interval; nan when n < 2

    @classmethod
    def of(cls, values: list[float]) -> Stat:
        x = np.asarray(values, dtype=float)
        n = len(x)
        if n == 0:
            return cls(0, math.nan, math.nan)
        if n == 1:
            return cls(1, float(x[0]), math.nan)
        from scipy.special import stdtrit  # Student's t quantile (scipy.stats is slow to load)

        half = float(stdtrit(n - 1, 0.975) * x.std(ddof=1) / math.sqrt(n))
        return cls(n, float(x.mean()), half)


@dataclass(frozen=True)
class PointSummary:
    labels: tuple[str, ...]
    runs: int
    stats: dict[str, Stat]


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f))


def summarise(plan: Plan, rows: list[dict[str, str]]) -> list[PointSummary]:
    """One summary per point of the plan, in plan order (points without rows left out)."""
    metrics = (*METRICS, *[f"coverage_k{k}" for k in plan.checkpoints])
    groups: dict[tuple[str, ...], list[dict[str, str]]] = {}
    for row in rows:
        groups.setdefault(tuple(row[k] for k in plan.keys), []).append(row)
    out = []
    for point in plan.points:
        mine = groups.get(point.labels, [])
        if not mine:
            continue
        out.append(PointSummary(point.labels, len(mine), {
            m: Stat.of([float(r[m]) for r in mine if r[m] != ""]) for m in metrics}))
    return out


def _num(x: float) -> str:
    return "" if math.isnan(x) else repr(x)


def write_summary(path: Path, plan: Plan, points: list[PointSummary]) -> None:
    """summary.csv: per point the runs, and per metric its mean and 95 % half-width."""
    metrics = list(points[0].stats) if points else list(METRICS)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([*plan.keys, "runs", "k95_runs",
                *[f"{m}_{part}" for m in metrics for part in ("mean", "ci95")]])
    for p in points:
        w.writerow([*p.labels, p.runs, p.stats["k95"].n,
                    *[_num(v) for m in metrics for v in (p.stats[m].mean, p.stats[m].half)]])
    atomic_write(path, buf.getvalue())


def _cell(s: Stat, digits: int) -> str:
    if s.n == 0:
        return "-"
    text = f"{s.mean:.{digits}f}"
    return text if math.isnan(s.half) else f"{text} ± {s.half:.{digits}f}"


def print_table(plan: Plan, points: list[PointSummary], title: str) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    for key in plan.keys:
        table.add_column(key, style="bold")
    table.add_column("runs", justify="right")
    shown = (("coverage", 3), ("k95", 0), ("captured", 1), ("mean_capture_step", 0),
             ("exchanges", 0), ("min_separation_m", 0))
    heads = ("coverage", "k95", "captured", "capture step", "exchanges", "min sep m")
    for head in heads:
        table.add_column(head, justify="right", no_wrap=True)
    for p in points:
        cells = [_cell(p.stats[name], digits) for name, digits in shown]
        k95 = p.stats["k95"]
        if 0 < k95.n < p.runs:
            cells[1] += f" ({k95.n}/{p.runs})"
        table.add_row(*p.labels, str(p.runs), *cells)
    # Not a terminal (a log, a pipe): wide enough that the cells do not wrap.
    Console(file=sys.stdout, width=None if sys.stdout.isatty() else 160).print(table)
    print("mean ± 95 % interval over the seeds; k95 = first step with coverage >= 95 % "
          "(runs that reached it)")
