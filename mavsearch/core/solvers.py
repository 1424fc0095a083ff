"""Solvers for the horizon problem and the baseline policies (paper §2.3, Eq. 10 and 14).

- :func:`exhaustive`: all (2m+1)^q sequences at once, exact.
- :func:`differential_evolution`: the paper's solver, a small vectorised
  DE/rand/1/bin over integer turn sequences, seeded.
- baselines: :class:`Lawnmower`, :func:`random_move`, and greedy (the
  exhaustive solver with q = 1, same objective).

Tie-breaking is deterministic: the sequence table is ordered by total
turning sum |u| first (straight flight wins ties), then lexicographically,
and every argmax takes the first row.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np

from mavsearch.core.grid import DX, DY, UavState, turn_choices
from mavsearch.core.objective import Evaluation, HorizonProblem

__all__ = ["MAX_EXHAUSTIVE", "Lawnmower", "Solution", "differential_evolution", "exhaustive",
           "n_sequences", "random_move", "sequence_table"]


# Beyond this many sequences the horizon policy switches to DE (3^9 = 19683
# takes about 20 ms per decision; 5^7 = 78125 would take several times that).
MAX_EXHAUSTIVE = 20_000
CHUNK_CELLS = 1 << 20  # footprint cells evaluated at once (~ 8 MB per float array)


@dataclass(frozen=True)
class Solution:
    sequence: tuple[int, ...]
    score: float          # -inf when no sequence was legal (fallback)
    fallback: bool
    evaluated: int        # sequences evaluated


def _table_order(seqs: np.ndarray) -> np.ndarray:
    """Row order: total turning sum|u| first, then lexicographic (first column most significant)."""
    keys = [seqs[:, j] for j in range(seqs.shape[1] - 1, -1, -1)]
    return np.lexsort((*keys, np.abs(seqs).sum(axis=1)))


@lru_cache(maxsize=64)
def sequence_table(m: int, q: int) -> np.ndarray:
    """All (2m+1)^q turn sequences, (n, q) int64, ordered by sum|u| then lexicographically."""
    if n_sequences(m, q) > MAX_EXHAUSTIVE:
        raise ValueError(f"{2 * m + 1}^{q} sequences are too many to enumerate "
                         f"(limit {MAX_EXHAUSTIVE}); use differential evolution")
    seqs = np.array(list(itertools.product(turn_choices(m).tolist(), repeat=q)), dtype=np.int64)
    table = seqs[_table_order(seqs)]
    table.setflags(write=False)
    return table


def _pick(problem: HorizonProblem, ev: Evaluation, scores: np.ndarray) -> tuple[int, bool]:
    if np.isfinite(scores).any():
        return problem.best_index(ev, scores), False
    return problem.fallback_index(ev), True


def n_sequences(m: int, q: int) -> int:
    return (2 * m + 1) ** q


def _evaluate_chunked(problem: HorizonProblem, table: np.ndarray) -> Evaluation:
    """Evaluate in chunks so memory stays bounded (footprint x horizon x sequences)."""
    rows = max(1, CHUNK_CELLS // (table.shape[1] * len(problem.offsets)))
    if len(table) <= rows:
        return problem.evaluate(table)
    parts = [problem.evaluate(table[i:i + rows]) for i in range(0, len(table), rows)]
    return Evaluation(*(np.concatenate([getattr(p, f.name) for p in parts])
                        for f in fields(Evaluation)))


def exhaustive(problem: HorizonProblem, m: int, q: int) -> Solution:
    """Evaluate every sequence; exact argmax of Eq. 10 / 14 over the normalised objective."""
    table = sequence_table(m, q)
    free = problem.free_scores(table)  # a UAV that hears nobody: one compiled call
    if free is not None:
        scores, end, ties = free
        i = problem.best_at(end, scores, ties)
        return Solution(tuple(int(u) for u in table[i]), float(scores[i]), False, len(table))
    ev = problem.relax(_evaluate_chunked(problem, table))
    scores = problem.scores(ev)
    i, fb = _pick(problem, ev, scores)
    return Solution(tuple(int(u) for u in table[i]), float(scores[i]), fb, len(table))


def differential_evolution(problem: HorizonProblem, m: int, q: int, rng: np.random.Generator,
                           pop_size: int = 20, generations: int = 30, f: float = 0.7,
                           cr: float = 0.9) -> Solution:
    """DE/rand/1/bin on the continuous relaxation [-m-0.5, m+0.5]^q, rounded to turns.

    The candidate set DE sees is its own populations, so the normalisation
    range is fixed once from the initial population (and never changes, so
    selection compares like with like); the straight sequence is seeded into
    that population so a legal reference exists in the common case.
    """
    lo, hi = -m - 0.5, m + 0.5
    pop = rng.uniform(lo, hi, size=(pop_size, q))
    pop[0] = 0.0

    def as_seq(xs: np.ndarray) -> np.ndarray:
        return np.clip(np.rint(xs), -m, m).astype(np.int64)

    ev0 = problem.relax(problem.evaluate(as_seq(pop)))
    if ev0.legal.any():
        bounds = (ev0.terms[ev0.legal].min(axis=0), ev0.terms[ev0.legal].max(axis=0))
    else:
        bounds = (ev0.terms.min(axis=0), ev0.terms.max(axis=0))
    fit = problem.scores(ev0, bounds)
    evaluated = pop_size
    idx = np.arange(pop_size)
    # others[i]: every member but i; partners are drawn from these.
    others = (idx[None, :-1] + (idx[None, :-1] >= idx[:, None])).astype(np.int64)
    for _ in range(generations):
        if fit.min() == fit.max() and np.isfinite(fit[0]):
            break  # converged: every member scores the same, selection has nothing to do
        # Three distinct partners per member, none equal to the member itself.
        r = np.argsort(rng.random((pop_size, pop_size - 1)), axis=1)[:, :3]
        a, b, c = (others[idx, r[:, j]] for j in range(3))
        mutant = np.clip(pop[a] + f * (pop[b] - pop[c]), lo, hi)
        cross = rng.random((pop_size, q)) < cr
        cross[idx, rng.integers(0, q, pop_size)] = True
        trial = np.where(cross, mutant, pop)
        ev = problem.evaluate(as_seq(trial))
        ev.legal = ev.area_ok & (ev.tier <= _max_tier(ev0))
        tfit = problem.scores(ev, bounds)
        evaluated += pop_size
        better = tfit >= fit
        pop[better] = trial[better]
        fit[better] = tfit[better]
    seqs = as_seq(pop)
    if np.isfinite(fit).any():
        # Among the best, the table order's tie-break: fewest turns, then lexicographic.
        best = fit == fit.max()
        cand = seqs[best]
        order = _table_order(cand)
        return Solution(tuple(int(u) for u in cand[order[0]]), float(fit.max()), False, evaluated)
    ev = problem.relax(problem.evaluate(seqs))
    i = problem.fallback_index(ev)
    return Solution(tuple(int(u) for u in seqs[i]), -math.inf, True, evaluated)


def _max_tier(ev: Evaluation) -> int:
    """The safety tier the relaxed ``ev`` admits (-1 when it admits none)."""
    return int(ev.tier[ev.legal].max()) if ev.legal.any() else -1


def random_move(problem: HorizonProblem, m: int, rng: np.random.Generator) -> Solution:
    """A uniformly random legal (in area, viable, safe) turn; fallback rule when none is."""
    table = sequence_table(m, 1)
    ev = problem.relax(problem.evaluate(table))
    legal = np.flatnonzero(ev.legal)
    if len(legal):
        i = int(legal[rng.integers(0, len(legal))])
        return Solution((int(table[i, 0]),), 0.0, False, len(table))
    return Solution((int(table[problem.fallback_index(ev), 0]),), -math.inf, True, len(table))


class Lawnmower:
    """Boustrophedon strips, split among the UAVs by index, flown under the turn limit.

    UAV i of n sweeps the rows of band i (rows ``i*H/n .. (i+1)*H/n - 1``),
    row by row ``2r+1`` apart (r = footprint radius), alternating east and
    west ends, then repeats the pattern.  The turn limit makes exact U-turns
    impossible, so it steers: each step it takes the legal move whose cell is
    closest to the current waypoint (ties: smaller |u|), and a waypoint counts
    as reached within one cell (Chebyshev).
    """

    def __init__(self, index: int, n_uavs: int, width: int, height: int, radius: int) -> None:
        lo = index * height // n_uavs
        hi = max((index + 1) * height // n_uavs, lo + 1)
        rows = list(range(min(lo + radius, hi - 1), hi, 2 * radius + 1))
        pts: list[tuple[int, int]] = []
        for j, yr in enumerate(rows):
            ends = [(0, yr), (width - 1, yr)]
            pts += ends if j % 2 == 0 else ends[::-1]
        self.waypoints = pts
        self.next = 0

    def _current(self, state: UavState) -> tuple[int, int]:
        # Skip every waypoint already reached (within one cell).
        for _ in range(len(self.waypoints)):
            wx, wy = self.waypoints[self.next]
            if max(abs(wx - state.x), abs(wy - state.y)) > 1:
                break
            self.next = (self.next + 1) % len(self.waypoints)
        return self.waypoints[self.next]

    def decide(self, problem: HorizonProblem, m: int) -> Solution:
        wx, wy = self._current(problem.state)
        table = sequence_table(m, 1)
        ev = problem.relax(problem.evaluate(table))
        h = (problem.state.heading + table[:, 0]) % 8
        nx, ny = problem.state.x + DX[h], problem.state.y + DY[h]
        dist = np.hypot(nx - wx, ny - wy)
        cost = np.where(ev.legal, dist, np.inf)
        if np.isfinite(cost).any():
            i = int(np.argmin(cost))  # table order puts smaller |u| first
            return Solution((int(table[i, 0]),), float(-cost[i]), False, len(table))
        return Solution((int(table[problem.fallback_index(ev), 0]),), -math.inf, True, len(table))
