"""map.png and coverage.png (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mavsearch.report.writers import MapData, TimelineData

# Prior classes (scenario.TargetSpec): warm colours and a marker each; vehicles
# get cool colours and markers of their own, so no vehicle looks like a class.
CLASS_STYLE = {  # class -> (colour, capture marker, what the planner was told)
    1: ("tab:red", "*", "nothing known"),
    2: ("tab:orange", "P", "start known"),
    3: ("tab:purple", "D", "start + speed known"),
    4: ("tab:green", "^", "start, speed + heading known"),
}
UAV_COLOURS = ("tab:blue", "tab:cyan", "tab:brown", "tab:pink", "tab:olive", "navy", "gold",
               "teal")
UAV_MARKERS = ("o", "s", "v", "<", ">", "p", "h", "8")


def uav_style(i: int) -> tuple[str, str, str]:
    """Colour, track marker and line style of 0-based UAV i (styles change after 8 UAVs)."""
    n = len(UAV_COLOURS)
    return UAV_COLOURS[i % n], UAV_MARKERS[i % n], ("-", "--", "-.", ":")[(i // n) % 4]


def draw_map(d: MapData) -> Figure:
    """UAV tracks and true target tracks over the final fused uncertainty map, with captures."""
    aspect = d.height / max(d.width, 1)
    fig, (ax, keys) = plt.subplots(2, 1, figsize=(9.5, 7.5 * aspect + 2.0), dpi=100,
                                   layout="constrained", height_ratios=(7.5 * aspect, 1.35))
    keys.axis("off")
    # Nothing observed (a run of 0 steps): uncertainty 1 everywhere would be a black
    # page; draw it light and say why.
    nothing = not np.any(d.uncertainty < 1.0)
    im = ax.imshow(d.uncertainty.T, origin="lower", extent=(0, d.width, 0, d.height),
                   cmap="Greys", vmin=0.0, vmax=4.0 if nothing else 1.0,
                   interpolation="nearest")
    if nothing:
        ax.text(d.width / 2, d.height / 2, "nothing observed: no decision step was flown",
                ha="center", va="center", fontsize=12)
    else:
        fig.colorbar(im, ax=ax, fraction=0.035,
                     label="uncertainty ψ (Eq. 23): white = well searched, black = never seen")
    classes = sorted({int(c) for c in d.target_classes})
    for j in range(d.target_tracks.shape[1]):
        live = d.target_alive[:, j]
        if live.any():
            tr = d.target_tracks[live, j]
            colour = CLASS_STYLE[int(d.target_classes[j])][0]
            ax.plot(tr[:, 0], tr[:, 1], ls=(0, (4, 2)), lw=1.6, color=colour, zorder=3)
            ax.plot(*tr[0], "x", ms=8, mew=2, color=colour, zorder=3)
    uav_handles = []
    for i, tr in enumerate(d.uav_tracks):
        colour, marker, ls = uav_style(i)
        if len(tr):
            c = tr + 0.5
            every = max(1, len(c) // 12)
            ax.plot(c[:, 0], c[:, 1], ls=ls, lw=1.6, color=colour, marker=marker, ms=4,
                    markevery=every, zorder=4)
            ax.plot(*c[0], "o", ms=10, color=colour, mec="white", mew=1.5, zorder=5)
            ax.plot(*c[-1], "s", ms=10, color=colour, mec="white", mew=1.5, zorder=5)
        uav_handles.append(Line2D([], [], color=colour, ls=ls, marker=marker, ms=5, lw=1.6,
                                  label=f"UAV {i + 1}"))
    for cls in classes:
        pts = [(x, y) for x, y, c in d.captures if c == cls]
        if pts:
            colour, marker, _ = CLASS_STYLE[cls]
            xy = np.asarray(pts)
            ax.plot(xy[:, 0], xy[:, 1], marker, ls="none", ms=14, color=colour, mec="k",
                    zorder=6)
    target_handles = [
        Line2D([], [], color=CLASS_STYLE[c][0], ls=(0, (4, 2)), marker=CLASS_STYLE[c][1],
               ms=10, mec="k", label=f"class {c}: {CLASS_STYLE[c][2]} "
               f"({sum(1 for x, y, k in d.captures if k == c)}/"
               f"{int(np.sum(d.target_classes == c))} captured)")
        for c in classes
    ]
    key_handles = [
        Line2D([], [], ls="none", marker="o", ms=9, color="0.4", mec="white", label="UAV start"),
        Line2D([], [], ls="none", marker="s", ms=9, color="0.4", mec="white", label="UAV end"),
        Line2D([], [], ls="none", marker="x", ms=8, mew=2, color="0.3", label="target start"),
        Line2D([], [], color="0.3", ls=(0, (4, 2)), label="true target track"),
        Line2D([], [], ls="none", marker="*", ms=12, color="0.6", mec="k",
               label="capture (marker of its class)"),
    ]
    ax.set_xlim(0, d.width)
    ax.set_ylim(0, d.height)
    ax.set_xlabel("x (cells, east)")
    ax.set_ylabel("y (cells, north)")
    ax.set_title("Where the UAVs flew, where the targets went, where they were captured")
    # Three legends side by side under the map, tops aligned.
    for handles, title, loc in ((uav_handles, "vehicles (solid tracks)", "upper left"),
                                (target_handles, "targets by prior class (dashed tracks)",
                                 "upper center"),
                                (key_handles, "key", "upper right")):
        keys.add_artist(keys.legend(handles=handles, title=title, loc=loc, fontsize=8,
                                    title_fontsize=8, ncol=2 if len(handles) > 6 else 1,
                                    borderaxespad=0))
    return fig


def plot_map(path: Path, d: MapData) -> None:
    fig = draw_map(d)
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
    if not len(t.time_s):  # 0 steps: an empty but readable frame, and why
        low.set_xlim(0.0, 1.0)
        ax.text(0.5, 0.5, "no decision step was flown", ha="center", va="center",
                fontsize=12, transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
