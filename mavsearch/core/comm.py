"""Communication topology C_i(k) (paper §4.2, Eq. 26-27).

SPEC fixes the garbled Eq. 26: the distance between two UAVs is the
Euclidean distance between their cell centres, in metres.  U_j is in C_i(k)
when that distance is at most R(k), the effective communication distance at
step k (``Scenario.range_at(k * step_s)``).  R = 0 means the radio is jammed
(paper §5.3): nobody hears anybody, even two UAVs in one cell.
"""

from __future__ import annotations

import numpy as np

__all__ = ["comm_matrix", "comm_sets", "distances_m"]


def distances_m(cells: np.ndarray, cell_m: float) -> np.ndarray:
    """(N, N) Euclidean distances between cell centres (the +0.5 cancels), metres."""
    c = np.asarray(cells, dtype=float).reshape(-1, 2)
    d = c[:, None, :] - c[None, :, :]
    return np.sqrt((d**2).sum(axis=-1)) * cell_m


def comm_matrix(cells: np.ndarray, range_m: float, cell_m: float,
                alive: np.ndarray | None = None) -> np.ndarray:
    """(N, N) bool c_ij(k) of Eq. 27: j within R of i, i != j, both alive."""
    d = distances_m(cells, cell_m)
    c = (d <= range_m + 1e-9) & (range_m > 0)
    np.fill_diagonal(c, False)
    if alive is not None:
        a = np.asarray(alive, dtype=bool)
        c &= a[:, None] & a[None, :]
    return c


def comm_sets(cells: np.ndarray, range_m: float, cell_m: float,
              alive: np.ndarray | None = None) -> list[np.ndarray]:
    """C_i(k) for each i: the 0-based indices of the UAVs i can talk to."""
    c = comm_matrix(cells, range_m, cell_m, alive)
    return [np.flatnonzero(row) for row in c]
