"""Grid and UAV motion model (paper §2.2, Eq. 2–5).

Heading convention: psi in 0..7, 0 = east, counter-clockwise in 45-degree
steps (2 = north, 4 = west, 6 = south).  A decision u changes the heading by
at most the vehicle's turn limit m (paper: 45 degrees, m = 1, u in {-1, 0, 1});
``psi' = (psi + u) mod 8`` (Eq. 4), then the UAV moves one cell along psi'
(Eq. 5).  A move that would leave the W x H area is not a legal decision.

Maps are numpy arrays of shape (W, H) indexed ``[x, y]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Unit moves per heading index (Eq. 5 / Figure 2).
DX = np.array([1, 1, 0, -1, -1, -1, 0, 1], dtype=np.int64)
DY = np.array([0, 1, 1, 1, 0, -1, -1, -1], dtype=np.int64)


@dataclass(frozen=True)
class UavState:
    """State vector s = (x, y, psi) of Eq. 2."""

    x: int
    y: int
    heading: int

    def step(self, u: int) -> UavState:
        """Eq. 4–5: turn by u, then move one cell along the new heading."""
        h = (self.heading + u) % 8
        return UavState(self.x + int(DX[h]), self.y + int(DY[h]), h)


def turn_choices(max_turn_steps: int) -> np.ndarray:
    """The decision set {-m..m} for a turn limit of m 45-degree steps."""
    return np.arange(-max_turn_steps, max_turn_steps + 1, dtype=np.int64)


def in_area(x: np.ndarray | int, y: np.ndarray | int, width: int, height: int) -> np.ndarray | bool:
    return (x >= 0) & (x < width) & (y >= 0) & (y < height)
