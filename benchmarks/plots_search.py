"""The figures of docs/results.md from bench_search.py's per-run results (matplotlib)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

STEP_S = 10.0  # the paper missions' decision step


def _ci(x: Any, axis: int = 0) -> np.ndarray:
    """Half-width of the 95 % t interval of the mean over the seeds (the tables')."""
    from scipy.special import stdtrit

    a = np.asarray(x, dtype=float)
    n = a.shape[axis]
    if n < 2:
        return np.zeros(np.delete(a.shape, axis)) if a.ndim > 1 else np.float64(0.0)
    return stdtrit(n - 1, 0.975) * a.std(axis=axis, ddof=1) / np.sqrt(n)


def _groups(results: list[dict[str, Any]], experiment: str) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        if r["experiment"] == experiment:
            out.setdefault(r["label"], []).append(r)
    return out


def _band(ax: Any, t: np.ndarray, curves: np.ndarray, label: str, **kw: Any) -> None:
    mean = curves.mean(axis=0)
    line = ax.plot(t, mean, label=label, **kw)[0]
    ax.fill_between(t, curves.min(axis=0), curves.max(axis=0), color=line.get_color(),
                    alpha=0.15, linewidth=0)


def _coverage(ax: Any, groups: dict[str, list[dict[str, Any]]], n_uavs: int = 4,
              cells: int = 1200) -> None:
    for label, rs in groups.items():
        curves = np.array([r["coverage_curve"] for r in rs])
        _band(ax, np.arange(curves.shape[1]) * STEP_S, curves, f"{label} (n={len(rs)})")
    k = np.arange(600)
    ax.plot(k * STEP_S, np.minimum(1.0, n_uavs * (k + 1) / cells), "k:", label="physical bound")
    ax.set_xlabel("mission time (s)")
    ax.set_ylabel("coverage")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def plot_all(results: list[dict[str, Any]], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []

    g = _groups(results, "5.2")
    if g:
        fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
        _coverage(a, g)
        a.set_title("§5.2: coverage (mean, band = min..max over seeds)")
        labels = list(g)
        width = 0.8 / len(labels)
        for i, label in enumerate(labels):
            # Mission time of the first capture per class; never caught counts as the end.
            got = np.array([[600 if r["first_capture"][c] is None else r["first_capture"][c]
                             for c in (1, 2, 3, 4)] for r in g[label]], dtype=float) * STEP_S
            b.bar(np.arange(4) + i * width, got.mean(axis=0), width, yerr=_ci(got),
                  label=label, capsize=2)
        b.set_xticks(np.arange(4) + 0.4 - width / 2, ["class 1", "class 2", "class 3", "class 4"])
        b.set_ylabel("first capture of the class (s; never = 6000)")
        b.set_title("§5.2: first capture per prior class (mean ± 95 % interval)")
        b.legend(fontsize=8)
        written.append(_save(fig, out / "results-5.2.png"))

    g = _groups(results, "5.3")
    if g:
        fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
        for label, rs in g.items():
            ex = np.array([r["exchange_curve"] for r in rs], dtype=float)
            _band(a, np.arange(ex.shape[1]) * STEP_S, ex, label)
        for t0, t1 in ((1500, 2000), (3500, 4500)):
            a.axvspan(t0, t1, color="grey", alpha=0.1)
            b.axvspan(t0, t1, color="grey", alpha=0.1)
        a.set_xlabel("mission time (s)")
        a.set_ylabel("map exchanges per step")
        a.set_title("§5.3 / Fig. 6: exchanges (R = 10 km, 0 km shaded)")
        a.legend(fontsize=8)
        _coverage(b, g)
        b.set_title("§5.3 / Fig. 6: coverage")
        written.append(_save(fig, out / "results-5.3.png"))

    g = _groups(results, "5.4")
    if g:
        fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
        for ax, w in zip(axes, ("search", "coverage"), strict=True):
            sub = {k: v for k, v in g.items() if f" {w} " in k}
            _coverage(ax, sub)
            for t in (1500, 3500):
                ax.axvline(t, color="r", alpha=0.3)
            ax.set_title(f"§5.4 / Figs. 7-8: {w} weights, UAV1 lost at 1500 s, UAV3 at 3500 s")
        written.append(_save(fig, out / "results-5.4.png"))

    g = _groups(results, "5.5")
    if g:
        fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4.5))
        by_setting: dict[str, dict[float, list[dict[str, Any]]]] = {}
        for rs in g.values():
            s = rs[0]["setting"]
            by_setting.setdefault(s, {})[rs[0]["range_m"] / 1000] = rs
        for s, by_r in by_setting.items():
            rr = sorted(by_r)
            cov = [np.array([x["coverage_end"] for x in by_r[r]]) for r in rr]
            a.errorbar(rr, [c.mean() for c in cov], yerr=[_ci(c) for c in cov], marker="o",
                       capsize=3, label=s)
            k95 = [[x["k95"] if x["k95"] is not None else 600 for x in by_r[r]] for r in rr]
            b.errorbar(rr, [np.mean(k) for k in k95], yerr=[_ci(k) for k in k95], marker="o",
                       capsize=3, label=s)
        b.axhline(284, color="k", linestyle=":", label="physical bound (284)")
        b.axhline(1.2 * 284, color="grey", linestyle="--", label="1.2 x bound")
        a.set_xlabel("R (km)")
        a.set_ylabel("coverage after 6000 s")
        a.set_title("§5.5 / Fig. 9: coverage against R")
        b.set_xlabel("R (km)")
        b.set_ylabel("k95: first step with coverage >= 0.95 (600 = never)")
        b.set_title("§5.5: time to 95 % coverage against R")
        for ax in (a, b):
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
        written.append(_save(fig, out / "results-5.5.png"))

    g = _groups(results, "hard")
    if g:
        missions = sorted({r["mission"] for r in results if r["experiment"] == "hard"})
        fig, axes = plt.subplots(1, len(missions), figsize=(6 * len(missions), 4.5))
        for ax, m in zip(np.atleast_1d(axes), missions, strict=True):
            sub = {k.split(" ", 1)[1]: v for k, v in g.items() if v[0]["mission"] == m}
            rs0 = next(iter(sub.values()))[0]
            n_uavs = {"bench-hard-6uav-30targets.toml": 6}.get(m, 8)
            cells = {"bench-hard-6uav-30targets.toml": 2000}.get(m, 3000)
            _coverage(ax, sub, n_uavs, cells)
            ax.set_title(f"{m.removesuffix('.toml')} ({rs0['targets']} targets)")
        written.append(_save(fig, out / "results-hard.png"))
    return written


def _save(fig: Any, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
