"""A sweep's pictures (matplotlib, Agg): coverage over time per point with its 95 % band,
and final coverage, k95 and captures against the first varied key."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from mavsearch.sweep.collect import PointSummary, Stat
from mavsearch.sweep.plan import Plan, Point
from mavsearch.sweep.run import COVERAGE_GOAL

__all__ = ["PICTURES", "write_plots"]

PICTURES = ("coverage_time.png", "coverage.png", "k95.png", "captures.png")


def _label(keys: tuple[str, ...], labels: tuple[str, ...]) -> str:
    return ", ".join(f"{k} = {v}" for k, v in zip(keys, labels, strict=True))


def _bound_k(point: Point) -> np.ndarray:
    """Physical coverage bound N·(k+1)/cells (docs/architecture.md) for the point's UAVs."""
    sc = point.scenario
    k = np.arange(sc.steps)
    return np.minimum(1.0, len(sc.vehicles) * (k + 1) / (sc.area.width * sc.area.height))


def _save(fig: Figure, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)


def plot_coverage_time(path: Path, plan: Plan, points: list[PointSummary]) -> None:
    fig, ax = plt.subplots(figsize=(8, 5), dpi=100, layout="constrained")
    by_labels = {p.labels: p for p in plan.points}
    cmap = plt.get_cmap("viridis" if len(points) > 10 else "tab10")
    bounds = set()
    for i, ps in enumerate(points):
        point = by_labels[ps.labels]
        step_s = point.scenario.step_s
        ks = [k for k in plan.checkpoints if ps.stats[f"coverage_k{k}"].n]
        t = np.array(ks) * step_s
        mean = np.array([ps.stats[f"coverage_k{k}"].mean for k in ks])
        half = np.nan_to_num(np.array([ps.stats[f"coverage_k{k}"].half for k in ks]))
        colour = cmap(i / max(1, len(points) - 1)) if len(points) > 10 else cmap(i % 10)
        ax.plot(t, mean, marker=".", color=colour, label=_label(plan.keys, ps.labels))
        ax.fill_between(t, np.clip(mean - half, 0, 1), np.clip(mean + half, 0, 1),
                        color=colour, alpha=0.2, lw=0)
        bound = _bound_k(point)
        bounds.add((step_s, tuple(bound)))
    if len(bounds) == 1:  # the same bound for every point: draw it once
        step_s, bound = bounds.pop()
        ax.plot(np.arange(len(bound)) * step_s, bound, ls=":", color="k",
                label="physical bound N·(k+1)/cells")
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("fraction of cells observed")
    ax.set_title(f"coverage over time, mean and 95 % band over {plan.seeds} seed(s)")
    ax.legend(fontsize=8, loc="lower right")
    _save(fig, path)


def _x_axis(plan: Plan, points: list[PointSummary]) -> tuple[Callable[[str], float], bool]:
    """Where a value of the first key sits on x: its number, or its position in --vary."""
    labels = plan.varies[0].labels
    try:
        numbers = [float(v) for v in labels]
        if all(math.isfinite(x) for x in numbers):
            return float, True
    except ValueError:
        pass
    return labels.index, False


def _against(path: Path, plan: Plan, points: list[PointSummary], metric: str, ylabel: str,
             title: str, extra: Callable[[Axes], None] | None = None) -> None:
    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=100, layout="constrained")
    x_of, numeric = _x_axis(plan, points)
    series: dict[tuple[str, ...], list[tuple[float, Stat]]] = {}
    for ps in points:
        series.setdefault(ps.labels[1:], []).append((x_of(ps.labels[0]), ps.stats[metric]))
    drawn = 0
    for rest, xs in series.items():
        xs = [(x, s) for x, s in xs if s.n]
        if not xs:
            continue
        drawn += 1
        x = np.array([a for a, _ in xs])
        y = np.array([s.mean for _, s in xs])
        err = np.nan_to_num(np.array([s.half for _, s in xs]))
        label = _label(plan.keys[1:], rest) if rest else None
        ax.errorbar(x, y, yerr=err, marker="o", capsize=4, label=label,
                    ls="-" if numeric else "none")  # no line between categories
    if not drawn:  # k95 when no run reached 95 %: say so rather than show an empty frame
        ax.text(0.5, 0.5, f"no run has a {metric}", transform=ax.transAxes, ha="center")
    if not numeric:
        ax.set_xticks(range(len(plan.varies[0].labels)), plan.varies[0].labels)
    elif len(plan.varies[0].labels) <= 12:  # the swept values themselves, not 1.5 between 1 and 2
        ax.set_xticks([float(v) for v in plan.varies[0].labels], plan.varies[0].labels)
    if extra is not None:
        extra(ax)
    ax.set_xlabel(plan.keys[0])
    ax.set_ylabel(ylabel)
    ax.set_title(f"{title}, mean and 95 % interval over {plan.seeds} seed(s)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    _save(fig, path)


def write_plots(out: Path, plan: Plan, points: list[PointSummary]) -> list[Path]:
    """The four PNGs into ``out`` (each written whole or not at all)."""
    bounds = {int(np.argmax(_bound_k(p) >= COVERAGE_GOAL)) for p in plan.points
              if _bound_k(p)[-1] >= COVERAGE_GOAL}

    def k95_bound(ax: Axes) -> None:
        if len(bounds) == 1:
            ax.axhline(bounds.pop(), ls=":", color="k", label="physical bound")

    paths = [out / name for name in PICTURES]
    plot_coverage_time(paths[0], plan, points)
    _against(paths[1], plan, points, "coverage", "coverage at the end", "final coverage")
    _against(paths[2], plan, points, "k95", "first step k with coverage >= 95 %", "k95",
             k95_bound)
    _against(paths[3], plan, points, "captured", "targets captured", "captures")
    return paths
