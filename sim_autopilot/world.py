"""The truth the planner never sees: moving targets and the sensor model.

Determinism contract (``docs/architecture.md``): ``World(scenario, seed)`` is
a pure function of the scenario and the seed.

Targets.  Target j's trajectory is drawn once from
``default_rng([seed, 0, j])``, in this order: its start offset (two normals),
its heading (one uniform, used only by a class-3 target without a given
heading), then its random-walk increments (two normals per step).  Each target
moves as its prior class assumes (SPEC §1, paper Eq. 16-21):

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

Positions are precomputed for every decision step (vectorised over steps and
targets); :meth:`World.positions` interpolates linearly in between and holds
the last step's positions beyond the scenario's end.  A target that leaves the
area (its grid coordinates outside ``[0, W) x [0, H)``) is gone for good.

Sensor.  ``World.observe(vehicle, step, cells)`` draws one uniform per cell,
in the order given, from ``default_rng([seed, 1, step, vehicle])``.  A cell
holding at least one live target is detected with probability ``pd`` and then
every target in it counts as detected; an empty cell reports a false alarm
with probability ``pf``.  This is the binary cell sensor the planner's Bayesian
update assumes (SPEC §1).  The answer depends on the arguments only; the side
record of captures (first true detection per target, earliest step first, then
lowest vehicle) is the same whatever order the calls come in.

Imports numpy and ``mavsearch.scenario`` only: the emulator's camera calls it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mavsearch.scenario import Scenario

__all__ = ["Capture", "Observation", "World", "footprint_cells"]


def footprint_cells(x: int, y: int, radius: int, width: int, height: int) -> np.ndarray:
    """Cells a sensor at cell (x, y) sees: the (2r+1)² square around it, clipped to the grid.

    Returns an ``(m, 2)`` int array in row-major order (x slowest).  Radius 0
    is the cell itself (the paper's footprint).
    """
    xs = np.arange(max(0, x - radius), min(width, x + radius + 1), dtype=np.int64)
    ys = np.arange(max(0, y - radius), min(height, y + radius + 1), dtype=np.int64)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


@dataclass(frozen=True)
class Observation:
    """What one vehicle's sensor reported at one step.

    ``cells`` (m, 2) as asked; ``detected`` (m,) bool per cell;
    ``false_alarm`` (m,) bool, true where a detection has no target behind it;
    ``target_ids`` / ``target_cells``: each truly detected target (0-based
    index into ``scenario.targets``) and the index into ``cells`` it was seen in.
    """

    vehicle: int
    step: int
    cells: np.ndarray
    detected: np.ndarray
    false_alarm: np.ndarray
    target_ids: np.ndarray
    target_cells: np.ndarray

    def detections(self) -> list[tuple[int, int, int]]:
        """(x, y, target id) per detection, -1 for a false alarm (the camera-frame form)."""
        out = [
            (int(self.cells[c, 0]), int(self.cells[c, 1]), int(t))
            for t, c in zip(self.target_ids, self.target_cells, strict=True)
        ]
        out += [(int(x), int(y), -1) for x, y in self.cells[self.false_alarm]]
        return out


@dataclass(frozen=True)
class Capture:
    """A target's first true detection."""

    target: int  # 0-based index into scenario.targets
    target_class: int
    step: int
    vehicle: int  # 1-based
    x: float  # the target's grid coordinates then
    y: float


class World:
    """Moving targets and the sensor; see the module docstring for the contract."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        self.step_s = scenario.step_s
        self.n_steps = scenario.steps
        self.classes = np.array([t.target_class for t in scenario.targets], dtype=np.int64)
        # tracks[k, j] = grid coordinates of target j at step k, k = 0..steps.
        self.tracks, self.alive = self._trajectories()
        self._captures: dict[int, Capture] = {}

    # ------------------------------------------------------------------ targets

    def _trajectories(self) -> tuple[np.ndarray, np.ndarray]:
        sc = self.scenario
        n = len(sc.targets)
        k = np.arange(self.n_steps + 1, dtype=np.float64)
        tracks = np.zeros((self.n_steps + 1, n, 2))
        cell = sc.area.cell_m
        for j, t in enumerate(sc.targets):
            rng = np.random.default_rng([self.seed, 0, j])
            offset = rng.normal(size=2) * (t.sigma0_m / cell)
            drawn_heading = rng.uniform(0.0, 360.0)
            start = np.asarray(t.start, dtype=np.float64)
            if t.target_class != 1:
                start = start + offset
            if t.target_class == 2:
                # Wiener process: per-step increments N(0, sigma_e² · step_s) per axis (Eq. 18).
                sd = t.sigma_e_m * math.sqrt(self.step_s) / cell
                steps = rng.normal(size=(self.n_steps, 2)) * sd
                path = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])
            else:
                heading = t.heading_deg
                if heading is None and t.target_class == 3:
                    heading = drawn_heading
                speed = t.speed_mps if heading is not None else 0.0
                theta = math.radians(heading or 0.0)
                v = speed * self.step_s / cell * np.array([math.cos(theta), math.sin(theta)])
                path = k[:, None] * v[None, :]
            tracks[:, j, :] = start + path
        # Gone for good: alive only while every position so far was inside.
        alive = np.logical_and.accumulate(self._inside(tracks), axis=0)
        return tracks, alive

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Grid coordinates (n, 2) of the targets at mission time t and their alive mask (n,)."""
        f = min(max(t_s / self.step_s, 0.0), float(self.n_steps))
        k = min(math.floor(f), self.n_steps)
        k1 = min(k + 1, self.n_steps)
        a = f - k
        pos = (1.0 - a) * self.tracks[k] + a * self.tracks[k1]
        return pos, self.alive[k] & self._inside(pos)

    def _inside(self, pos: np.ndarray) -> np.ndarray:
        w, h = self.scenario.area.width, self.scenario.area.height
        return (pos[..., 0] >= 0) & (pos[..., 0] < w) & (pos[..., 1] >= 0) & (pos[..., 1] < h)

    def target_cells(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        """Integer cells (n, 2) of the targets at decision step ``step`` and their alive mask."""
        k = min(max(int(step), 0), self.n_steps)
        return np.floor(self.tracks[k]).astype(np.int64), self.alive[k]

    # ------------------------------------------------------------------ sensor

    def observe(self, vehicle: int, step: int, cells: np.ndarray) -> Observation:
        """Sensor reading of 1-based ``vehicle`` over ``cells`` (m, 2) at decision step ``step``."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        m = len(cells)
        rng = np.random.default_rng([self.seed, 1, int(step), int(vehicle)])
        u = rng.random(m)
        tcell, alive = self.target_cells(step)
        ids = np.flatnonzero(alive)
        # hit[c, j]: live target ids[j] is in cells[c]; m and n are small (footprint x targets).
        hit = np.all(cells[:, None, :] == tcell[ids][None, :, :], axis=2)
        occupied = hit.any(axis=1)
        sens = self.scenario.sensor
        detected = np.where(occupied, u < sens.pd, u < sens.pf)
        false_alarm = detected & ~occupied
        c_idx, j_idx = np.nonzero(hit & detected[:, None])
        obs = Observation(
            vehicle=int(vehicle),
            step=int(step),
            cells=cells,
            detected=detected,
            false_alarm=false_alarm,
            target_ids=ids[j_idx],
            target_cells=c_idx,
        )
        self._record(obs)
        return obs

    def _record(self, obs: Observation) -> None:
        k = min(max(obs.step, 0), self.n_steps)
        for t in obs.target_ids.tolist():
            old = self._captures.get(t)
            if old is None or (obs.step, obs.vehicle) < (old.step, old.vehicle):
                x, y = self.tracks[k, t]
                self._captures[t] = Capture(
                    t, int(self.classes[t]), obs.step, obs.vehicle, float(x), float(y)
                )

    @property
    def captures(self) -> list[Capture]:
        """First true detection of each target seen so far, in target order."""
        return [self._captures[t] for t in sorted(self._captures)]
