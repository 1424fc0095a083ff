"""map.png and coverage.png (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mavsearch.report.writers import MapData, TimelineData

CLASS_COLOURS = {1: "tab:red", 2: "tab:orange", 3: "tab:purple", 4: "tab:green"}


def plot_map(path: Path, d: MapData) -> None:
    """UAV tracks and true target tracks over the final fused uncertainty map."""
    aspect = d.height / max(d.width, 1)
    fig, ax = plt.subplots(figsize=(9, 7.5 * aspect + 2.2), dpi=100, layout="constrained")
    im = ax.imshow(d.uncertainty.T, origin="lower", extent=(0, d.width, 0, d.height),
                   cmap="Greys", vmin=0.0, vmax=1.0, interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.035, label="uncertainty ψ (Eq. 23)")
    for j in range(d.target_tracks.shape[1]):
        live = d.target_alive[:, j]
        if live.any():
            tr = d.target_tracks[live, j]
            colour = CLASS_COLOURS[int(d.target_classes[j])]
            ax.plot(tr[:, 0], tr[:, 1], ls="--", lw=1.8, color=colour)
            ax.plot(*tr[0], "x", ms=7, color=colour)
    cmap = plt.get_cmap("tab10")
    for i, tr in enumerate(d.uav_tracks):
        if len(tr):
            c = tr + 0.5
            ax.plot(c[:, 0], c[:, 1], lw=1.4, color=cmap(i % 10), label=f"UAV {i + 1}")
            ax.plot(*c[0], "o", color=cmap(i % 10))
            ax.plot(*c[-1], "s", color=cmap(i % 10))
    for cls, colour in CLASS_COLOURS.items():
        pts = [(x, y) for x, y, c in d.captures if c == cls]
        if pts:
            xy = np.asarray(pts)
            ax.plot(xy[:, 0], xy[:, 1], "*", ms=14, color=colour, mec="k",
                    label=f"captured, class {cls}")
    ax.set_xlim(0, d.width)
    ax.set_ylim(0, d.height)
    ax.set_xlabel("x (cells, east)")
    ax.set_ylabel("y (cells, north)")
    ax.set_title("UAV tracks (o start, ■ end), true targets (dashed, x start), captures (*)")
    ax.legend(loc="upper center", fontsize=8, bbox_to_anchor=(0.5, -0.09), ncol=4)
    fig.savefig(path, format="png")
    plt.close(fig)


def plot_coverage(path: Path, t: TimelineData, n_uavs: int, n_cells: int) -> None:
    """Coverage vs time with the physical bound N·(k+1)/cells and R(t) shaded; below it
    the map exchanges per step and the live UAVs (the two halves of the paper's Fig. 6)."""
    k = np.arange(len(t.time_s))
    bound = np.minimum(1.0, n_uavs * (k + 1) / n_cells)
    fig, (ax, low) = plt.subplots(2, 1, figsize=(8, 6.5), dpi=100, sharex=True,
                                  height_ratios=(3, 1.6))
    ax2 = ax.twinx()
    r = np.where(np.isinf(t.range_m), np.nan, t.range_m) / 1000.0
    ax2.fill_between(t.time_s, 0, r, step="post", color="tab:blue", alpha=0.12, label="R(t)")
    ax2.set_ylabel("communication distance R (km)")
    ax2.set_ylim(bottom=0)
    ax.plot(t.time_s, bound, ls=":", color="k", label=f"bound N·(k+1), N = {n_uavs}")
    ax.plot(t.time_s, t.coverage, color="tab:red", lw=2, label="coverage")
    ax.set_ylim(0, 1.02)
    ax.set_ylabel("fraction of cells observed")
    ax.set_zorder(ax2.get_zorder() + 1)
    ax.patch.set_visible(False)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="lower right")

    low.step(t.time_s, t.exchanges, where="post", color="tab:blue", lw=1.2,
             label="map exchanges per step")
    low.set_ylabel("exchanges")
    low.set_ylim(bottom=0, top=max(1, int(np.max(t.exchanges, initial=0))) * 1.1)
    low2 = low.twinx()
    low2.step(t.time_s, t.alive, where="post", color="tab:gray", ls="--", label="live UAVs")
    low2.set_ylabel("live UAVs")
    low2.set_ylim(0, n_uavs + 0.5)
    h1, l1 = low.get_legend_handles_labels()
    h2, l2 = low2.get_legend_handles_labels()
    low.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=8)
    low.set_xlabel("mission time (s)")
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
