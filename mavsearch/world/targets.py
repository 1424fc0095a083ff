"""Where the targets truly are.

Target j's trajectory is drawn once from ``default_rng([seed, 0, j])``, in
this order: its start offset (two normals), its heading (one uniform, used only
by a class-3 target without a given heading), then its random-walk increments
(two normals per step).  Each target moves as its prior class assumes (paper
Eq. 16-21):

- class 1 (nothing known): starts exactly at its ``start``; moves in a
  straight line at ``speed_mps`` along ``heading_deg`` when a heading is
  given, otherwise stands still;
- class 2 (start known, Eq. 17-18): starts at a draw from N(start, sigma0²)
  and then follows a Wiener process whose variance grows by ``sigma_e_m²`` per
  second per axis (its speed is ignored: the prior says nothing about one);
- class 3 (start and speed known, Eq. 19-20): starts at a draw from
  N(start, sigma0²) and flies straight at ``speed_mps`` along ``heading_deg``
  or, when none is given, along a heading drawn uniformly from the seed;
- class 4 (start, speed, heading known, Eq. 21): starts at a draw from
  N(start, sigma0²) and flies straight at ``speed_mps`` along ``heading_deg``.

Positions are precomputed for every decision step (vectorised over steps);
:meth:`TargetTruth.positions` interpolates linearly in between and holds the
last step's positions beyond the scenario's end.  A target that leaves the
area (its grid coordinates outside ``[0, W) x [0, H)``) is gone for good.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mavsearch.scenario import Scenario

__all__ = ["TargetTruth"]


@dataclass(frozen=True)
class TargetTruth:
    """Every target's true grid coordinates at decision steps 0..steps."""

    tracks: np.ndarray  # (steps + 1, n, 2) grid coordinates
    alive: np.ndarray  # (steps + 1, n) bool: inside the area so far
    classes: np.ndarray  # (n,) prior class 1..4
    step_s: float
    width: int
    height: int
    # Every step's integer cells, made once (each vehicle's sensor asks at each step).
    _cells: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cells = np.floor(self.tracks).astype(np.int64)
        cells.setflags(write=False)
        object.__setattr__(self, "_cells", cells)

    @property
    def n_steps(self) -> int:
        return len(self.tracks) - 1

    @classmethod
    def of(cls, scenario: Scenario, seed: int) -> TargetTruth:
        sc = scenario
        n_steps, step_s, cell = sc.steps, sc.step_s, sc.area.cell_m
        k = np.arange(n_steps + 1, dtype=np.float64)
        tracks = np.zeros((n_steps + 1, len(sc.targets), 2))
        for j, t in enumerate(sc.targets):
            rng = np.random.default_rng([int(seed), 0, j])
            offset = rng.normal(size=2) * (t.sigma0_m / cell)
            drawn_heading = rng.uniform(0.0, 360.0)
            start = np.asarray(t.start, dtype=np.float64)
            if t.target_class != 1:
                start = start + offset
            if t.target_class == 2:
                # Wiener process: per-step increments N(0, sigma_e² · step_s) per axis (Eq. 18).
                sd = t.sigma_e_m * math.sqrt(step_s) / cell
                steps = rng.normal(size=(n_steps, 2)) * sd
                path = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
            else:
                heading = t.heading_deg
                if heading is None and t.target_class == 3:
                    heading = drawn_heading
                speed = t.speed_mps if heading is not None else 0.0
                theta = math.radians(heading or 0.0)
                v = speed * step_s / cell * np.array([math.cos(theta), math.sin(theta)])
                path = k[:, None] * v[None, :]
            tracks[:, j, :] = start + path
        classes = np.array([t.target_class for t in sc.targets], dtype=np.int64)
        w, h = sc.area.width, sc.area.height
        # Gone for good: alive only while every position so far was inside.
        alive = np.logical_and.accumulate(_inside(tracks, w, h), axis=0)
        return cls(tracks, alive, classes, step_s, w, h)

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Grid coordinates (n, 2) of the targets at mission time t and their alive mask (n,)."""
        f = min(max(t_s / self.step_s, 0.0), float(self.n_steps))
        k = min(math.floor(f), self.n_steps)
        k1 = min(k + 1, self.n_steps)
        a = f - k
        pos = (1.0 - a) * self.tracks[k] + a * self.tracks[k1]
        return pos, self.alive[k] & _inside(pos, self.width, self.height)

    def target_cells(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Integer cells (n, 2) of the targets at decision step ``step`` and their alive mask."""
        k = min(max(int(step), 0), self.n_steps)
        return self._cells[k], self.alive[k]


def _inside(pos: np.ndarray, w: int, h: int) -> np.ndarray:
    return (pos[..., 0] >= 0) & (pos[..., 0] < w) & (pos[..., 1] >= 0) & (pos[..., 1] < h)
