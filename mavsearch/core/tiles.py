"""A split of the area among the swarm that needs no radio (docs/algorithm.md, "Shares").

A UAV that has heard nobody lately has no neighbour to split the area with;
with ``share_split = "tiles-solo"`` or ``"tiles"`` it takes its own tile of a
split every UAV computes alike from the mission alone (the area, the number of
UAVs and their start cells), so no message is needed; with ``"tiles"`` the
tiles of the neighbours it heard join its share too, split between them by the
nearest UAV (core/agent.py).  The area is cut into n tiles
of equal area laid out in rows (``rows`` of them; row i holds n_i tiles, its
height proportional to n_i), the layout whose worst tile is closest to a
square; tiles are then given to UAVs by the assignment of least total
distance from the start cells to the tile centres (scipy's Hungarian
solver, deterministic), so a UAV's tile is the one nearest its start when
the starts allow it.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

__all__ = ["index_tiles"]


def _layout(width: float, height: float, n: int) -> list[int]:
    """Tiles per row, bottom row first, for the most square worst tile (rows along y)."""
    best: tuple[float, list[int]] | None = None
    for rows in range(1, n + 1):
        per = [n // rows + (1 if i < n % rows else 0) for i in range(rows)]
        worst = 0.0
        for k in per:
            w, h = width / k, height * k / n
            worst = max(worst, w / h, h / w)
        if best is None or worst < best[0] - 1e-9:
            best = (worst, per)
    assert best is not None
    return best[1]


def _labels(width: int, height: int, n: int, transpose: bool) -> tuple[np.ndarray, float]:
    """(W, H) tile index of each cell and the layout's worst aspect (rows along y, or x)."""
    w, h = (height, width) if transpose else (width, height)
    per = _layout(w, h, n)
    # Row bounds along the second axis, proportional to the tiles a row holds.
    bounds = h * np.cumsum(per) / n
    gy = np.arange(h) + 0.5
    row = np.minimum(np.searchsorted(bounds, gy, side="right"), len(per) - 1)
    first = np.concatenate([[0], np.cumsum(per)[:-1]])
    gx = np.arange(w) + 0.5
    lab = np.empty((w, h), dtype=np.int64)
    worst = 0.0
    for r, k in enumerate(per):
        col = np.minimum((gx * k / w).astype(np.int64), k - 1)
        lab[:, row == r] = (first[r] + col)[:, None]
        tw, th = w / k, h * k / n
        worst = max(worst, tw / th, th / tw)
    return (lab.T if transpose else lab), worst


def index_tiles(width: int, height: int, starts: list[tuple[int, int]]) -> np.ndarray:
    """(W, H) the index of the UAV whose tile each cell is (see the module docstring)."""
    n = len(starts)
    if n == 0:
        raise ValueError("no UAV to split the area among")
    cands = [_labels(width, height, n, t) for t in (False, True)]
    lab = min(cands, key=lambda c: c[1])[0]  # rows along y first on a tie
    gx, gy = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5, indexing="ij")
    # A tile with no cell (more UAVs than a row has cells) is nobody's first choice.
    centres = np.array([[gx[lab == t].mean(), gy[lab == t].mean()] if (lab == t).any()
                        else [np.inf, np.inf] for t in range(n)])
    s = np.asarray(starts, dtype=float).reshape(n, 2) + 0.5
    cost = np.hypot(s[:, None, 0] - centres[None, :, 0], s[:, None, 1] - centres[None, :, 1])
    cost[~np.isfinite(cost)] = 1e12
    uav, tile = linear_sum_assignment(cost)
    owner = np.empty(n, dtype=np.int64)
    owner[tile] = uav
    return owner[lab]
