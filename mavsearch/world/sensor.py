"""What a sensor over some cells truly reports: the binary cell sensor (paper §3.2).

``observe(truth, sensor, seed, vehicle, step, cells)`` draws one uniform per
cell, in the order given, from ``default_rng([seed, 1, step, vehicle])``.  A
cell holding at least one live target is detected with probability ``pd`` and
then every target in it counts as detected; an empty cell reports a false
alarm with probability ``pf``.  This is the sensor the planner's Bayesian
update assumes (Eq. 22).  The answer depends on the arguments only, whatever
was asked before.

``observe_all`` is the same sensor for every vehicle of a step at once: the
targets are matched against all footprints in one array operation; only the
draws stay per vehicle (each vehicle's own stream, as above), so each of its
answers is bit for bit what ``observe`` gives that vehicle.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mavsearch.scenario import SensorSpec
from mavsearch.world.targets import TargetTruth

__all__ = ["Observation", "observe", "observe_all"]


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
    cells = np.asarray(cells, dtype=np.int64).reshape(1, -1, 2)
    inside = np.ones(cells.shape[:2], dtype=bool)
    return observe_all(truth, sensor, seed, np.array([vehicle]), step, cells, inside)[0]


def _entropy(seed: int, step: int, vehicle: int) -> np.ndarray | list[int]:
    """The entropy [seed, 1, step, vehicle] of a vehicle's stream (module doc).

    Numbers below 2**32 are one 32-bit word each in SeedSequence, so a uint32 array
    of them is the same entropy, the same stream, and skips the per-number
    conversion of a list (a third of a generator's making); larger ones as a list.
    """
    if 0 <= seed < 2**32 and 0 <= step < 2**32 and 0 <= vehicle < 2**32:
        return np.array([seed, 1, step, vehicle], dtype=np.uint32)
    return [seed, 1, step, vehicle]


def _compiled_draws() -> Callable[[np.ndarray, np.ndarray], None] | None:
    """:func:`mavsearch.world._compiled.uniforms`, None without numba (loaded only when
    asked for: the emulator's camera never does)."""
    try:
        from mavsearch.world import _compiled
    except ImportError:
        return None
    return _compiled.uniforms


def _uniforms(seed: int, step: int, vehicles: np.ndarray, inside: np.ndarray,
              compiled: bool) -> np.ndarray:
    """(n, s): vehicle i's stream (module doc), one uniform per cell it looks at, in order,
    at its ``inside`` cells (1 elsewhere).  ``compiled``: numpy's generator's algorithms
    in one numba call for all vehicles (:mod:`mavsearch.world._compiled`; the same
    numbers), when the entropy words are 32-bit."""
    n, s = inside.shape
    whole = bool(inside.all())  # every footprint inside the area: no masks to apply
    fast = _compiled_draws() if compiled and 0 <= seed < 2**32 and 0 <= step < 2**32 and (
        not n or (int(vehicles.min()) >= 0 and int(vehicles.max()) < 2**32)) else None
    if fast is not None:
        words = np.empty((n, 4), dtype=np.uint32)
        words[:, 0], words[:, 1], words[:, 2], words[:, 3] = seed, 1, step, vehicles
        draws = np.empty((n, s))
        fast(words, draws)
        if whole:
            return draws
        # The k-th cell inside takes the k-th draw.
        k = np.maximum(np.cumsum(inside, axis=1) - 1, 0)
        return np.where(inside, np.take_along_axis(draws, k, axis=1), 1.0)
    u = np.empty(inside.shape) if whole else np.ones(inside.shape)
    for i, v in enumerate(vehicles.tolist()):
        rng = np.random.default_rng(_entropy(seed, step, v))
        if whole:
            rng.random(out=u[i])
        else:
            u[i, inside[i]] = rng.random(int(inside[i].sum()))
    return u


def observe_all(truth: TargetTruth, sensor: SensorSpec, seed: int, vehicles: np.ndarray,
                step: int, cells: np.ndarray, inside: np.ndarray,
                compiled: bool = False) -> list[Observation]:
    """Readings of 1-based ``vehicles`` (n,) at step ``step``: vehicle i looks at
    ``cells[i][inside[i]]`` (``cells`` (n, s, 2), ``inside`` (n, s) bool, the form of
    :func:`mavsearch.geo.footprints`).  ``compiled``: the draws compiled (numba; the
    same numbers, see :func:`_uniforms`)."""
    vehicles = np.asarray(vehicles, dtype=np.int64).reshape(-1)
    cells = np.asarray(cells, dtype=np.int64).reshape(len(vehicles), -1, 2)
    inside = np.asarray(inside, dtype=bool).reshape(cells.shape[:2])
    # Every footprint inside the area (the common case): no masks to apply, per
    # vehicle or per cell; the same numbers, a few calls fewer per vehicle.
    whole = bool(inside.all())
    # Each vehicle's own stream, one uniform per cell it looks at, in order (module doc).
    u = _uniforms(int(seed), int(step), vehicles, inside, compiled)
    tcell, alive = truth.target_cells(step)
    ids = np.flatnonzero(alive)
    # hit[i, c, j]: live target ids[j] is in cells[i, c]; (n, s, targets), all at once.
    hit = np.all(cells[:, :, None, :] == tcell[ids][None, None, :, :], axis=3)
    if not whole:
        hit &= inside[:, :, None]
    occupied = hit.any(axis=2)
    detected = np.where(occupied, u < sensor.pd, u < sensor.pf)
    if not whole:
        detected &= inside
    false_alarm = detected & ~occupied
    seen = hit & detected[:, :, None]
    # Most steps see no target: nonzero's empty answer (its dtype) without a call per vehicle.
    none = np.zeros(0, dtype=np.intp) if not seen.any() else None
    out = []
    for i, v in enumerate(vehicles.tolist()):
        if whole:
            c_idx, j_idx = (none, none) if none is not None else np.nonzero(seen[i])
            vc, det, fa = cells[i].copy(), detected[i].copy(), false_alarm[i].copy()
        else:
            keep = inside[i]
            c_idx, j_idx = np.nonzero(seen[i][keep])
            vc, det, fa = cells[i][keep], detected[i][keep], false_alarm[i][keep]
        out.append(Observation(
            vehicle=v,
            step=int(step),
            cells=vc,
            detected=det,
            false_alarm=fa,
            target_ids=ids[j_idx],
            target_cells=c_idx,
        ))
    return out
