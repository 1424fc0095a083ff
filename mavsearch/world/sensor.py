"""What a sensor over some cells truly reports: the binary cell sensor (paper §3.2).

``observe(truth, sensor, seed, vehicle, step, cells)`` draws one uniform per
cell, in the order given, from ``default_rng([seed, 1, step, vehicle])``.  A
cell holding at least one live target is detected with probability ``pd`` and
then every target in it counts as detected; an empty cell reports a false
alarm with probability ``pf``.  This is the sensor the planner's Bayesian
update assumes (Eq. 22).  The answer depends on the arguments only, whatever
was asked before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mavsearch.scenario import SensorSpec
from mavsearch.world.targets import TargetTruth

__all__ = ["Observation", "observe"]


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


def observe(truth: TargetTruth, sensor: SensorSpec, seed: int, vehicle: int, step: int,
            cells: np.ndarray) -> Observation:
    """Sensor reading of 1-based ``vehicle`` over ``cells`` (m, 2) at decision step ``step``."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    rng = np.random.default_rng([int(seed), 1, int(step), int(vehicle)])
    u = rng.random(len(cells))
    tcell, alive = truth.target_cells(step)
    ids = np.flatnonzero(alive)
    # hit[c, j]: live target ids[j] is in cells[c]; m and n are small (footprint x targets).
    hit = np.all(cells[:, None, :] == tcell[ids][None, :, :], axis=2)
    occupied = hit.any(axis=1)
    detected = np.where(occupied, u < sensor.pd, u < sensor.pf)
    c_idx, j_idx = np.nonzero(hit & detected[:, None])
    return Observation(
        vehicle=int(vehicle),
        step=int(step),
        cells=cells,
        detected=detected,
        false_alarm=detected & ~occupied,
        target_ids=ids[j_idx],
        target_cells=c_idx,
    )
