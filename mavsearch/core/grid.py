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
_DXY = tuple(zip(DX.tolist(), DY.tolist(), strict=True))  # the same moves, as Python ints


@dataclass(frozen=True)
class UavState:
    """State vector s = (x, y, psi) of Eq. 2."""

    x: int
    y: int
    heading: int

    def step(self, u: int) -> UavState:
        """Eq. 4–5: turn by u, then move one cell along the new heading."""
        h = (self.heading + u) % 8
        dx, dy = _DXY[h]
        return UavState(self.x + dx, self.y + dy, h)


def turn_choices(max_turn_steps: int) -> np.ndarray:
    """The decision set {-m..m} for a turn limit of m 45-degree steps."""
    return np.arange(-max_turn_steps, max_turn_steps + 1, dtype=np.int64)


def in_area(x: np.ndarray | int, y: np.ndarray | int, width: int, height: int) -> np.ndarray | bool:
    return (x >= 0) & (x < width) & (y >= 0) & (y < height)


def footprint_offsets(radius: int) -> np.ndarray:
    """(f, 2) offsets of the sensor footprint: the (2r+1)² square around the cell.

    Matches ``mavsearch.geo.footprint_cells`` (square, x slowest); radius 0
    is the cell itself, the paper's footprint.
    """
    r = np.arange(-radius, radius + 1, dtype=np.int64)
    gx, gy = np.meshgrid(r, r, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


def viable_states(width: int, height: int, max_turn_steps: int) -> np.ndarray:
    """Boolean (W, H, 8): states from which the UAV can stay in the area forever.

    With a turn limit a UAV can fly into a corner it cannot leave (for example
    the east edge heading east with m = 1: all three moves leave the area).  A
    horizon of q in-area steps does not see such traps beyond q, so the
    planner asks that every state along a sequence is viable.  Computed as the
    greatest fixed point V = {s in area : some legal move leads into V},
    vectorised over all W*H*8 states; it converges in a few dozen sweeps.
    """
    xs = np.arange(width)[:, None, None]
    ys = np.arange(height)[None, :, None]
    hs = np.arange(8)[None, None, :]
    v = np.ones((width, height, 8), dtype=bool)
    succ = []
    for u in turn_choices(max_turn_steps):
        h2 = (hs + u) % 8
        x2 = np.broadcast_to(xs + DX[h2], v.shape)
        y2 = np.broadcast_to(ys + DY[h2], v.shape)
        inside = np.asarray(in_area(x2, y2, width, height))
        succ.append((inside, np.clip(x2, 0, width - 1), np.clip(y2, 0, height - 1),
                     np.broadcast_to(h2, v.shape)))
    while True:
        ok = np.zeros_like(v)
        for inside, x2, y2, h2 in succ:
            ok |= inside & v[x2, y2, h2]
        new = v & ok
        if np.array_equal(new, v):
            return v
        v = new
