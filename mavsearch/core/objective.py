"""The horizon objective J1..J4 for many candidate sequences at once (paper §2.3-2.4, Eq. 6-14).

A candidate is a sequence of q turn decisions u_1..u_q.  Rolling the UAV
forward (Eq. 4-5) gives q cells; the sensor footprint around each is what
the sequence would observe.  A cell that one sequence observes more than
once counts once (SPEC §1).  Over those cells, with the agent's current maps
(the horizon is short, so p is not re-predicted inside it):

- J1 (Eq. 7): the target-probability mass observed, sum p;
- J2 (Eq. 8): the drop of uncertainty, sum (1 - eta) psi, since one look
  takes psi to eta * psi (Eq. 23);
- J3 (Eq. 9): the drop of p * psi, sum (1 - eta) p psi: the expected
  posterior equals the prior (law of total expectation), so in expectation
  only psi changes;
- J4 (Eq. 11-12): lg(sum_j l_ij / N_comu), the log10 of the mean distance in
  metres to the neighbours in range, evaluated at each of the q horizon
  positions against the neighbours' current (step-k) cells (their plans are
  not known) and averaged over the horizon.  Distances below 1 m count as
  1 m so the log stays finite.

Legality: every state along the sequence must lie in the area and be viable
(:func:`mavsearch.core.grid.viable_states`, so the UAV never flies into a
corner it cannot turn out of).  Safety against the neighbours heard is a
hard constraint in tiers (:data:`SAFETY_TIERS`): over the whole horizon
against each neighbour's planned cells (``plans``, from the neighbours that
decided first this step) or its current cell, and for the first move against
every cell an undecided neighbour can reach (:func:`reach_cells`: its cell and
the 2m+1 moves its heading allows, or the 3 x 3 block).  The objective picks
among the strictest tier some sequence meets (0 or 1); below that the
conflict resolution of :meth:`HorizonProblem.fallback_index` decides
(docs/algorithm.md, "Minimum safe distance and conflict resolution").

Normalisation (docs/algorithm.md): each term is mapped to [0, 1] by its min
and max over the legal candidate set, then weighted: autonomous w1 J1 + w2 J2
+ w3 J3 (Eq. 6), interactive adds w4 J4 (Eq. 13).  A term constant over the
set contributes 0.  Each span is floored (``span_floors``, raw units), so a
term that hardly varies stays small instead of being stretched to [0, 1].
J4's floor of one decade (:data:`J4_SPAN_FLOOR`) is in both settings:
without it the 0.01-decade differences a few moves make to neighbours 30 km
away would weigh as much as at 1 km.  ``j4_reach_m`` leaves neighbours
farther than that out of J4.  Ties are broken by ``tie_break``
(:meth:`HorizonProblem.best_index`).
Everything is vectorised over sequences and cells.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mavsearch.core import kernels
from mavsearch.core.grid import DX, DY, UavState

__all__ = ["SAFETY_TIERS", "Evaluation", "HorizonProblem", "normalise", "reach_cells", "rollout"]

_MIN_DIST_M = 1.0
J4_SPAN_FLOOR = 1.0  # decades of mean neighbour distance (see module docstring)
TIE_TOLERANCE = 1e-9  # scores this close to the best count as tied
_BLOCK = np.array([(dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1)], dtype=np.int64)


def reach_cells(cells: np.ndarray, headings: np.ndarray | None = None,
                max_turn_steps: np.ndarray | int = 1) -> np.ndarray:
    """(m, k, 2): the cells each neighbour is in now or may be in after one step.

    ``headings`` (m,) with -1 for unknown; a known heading h with turn limit
    m_j gives the current cell plus the moves along h-m_j..h+m_j (the rest
    padded with the current cell); unknown gives the 3 x 3 block.
    """
    c = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    block = np.repeat(c[:, None, :], len(_BLOCK), axis=1) + _BLOCK[None, :, :]
    if headings is None:
        return block
    hd = np.asarray(headings, dtype=np.int64).reshape(-1)
    mt = np.broadcast_to(np.asarray(max_turn_steps, dtype=np.int64), hd.shape)
    k = max(len(_BLOCK), 2 * int(mt.max(initial=0)) + 2)
    out = np.repeat(c[:, None, :], k, axis=1)
    out[:, : len(_BLOCK)] = block
    for j in np.flatnonzero(hd >= 0):
        row = np.repeat(c[j][None, :], k, axis=0)
        for i, u in enumerate(range(-int(mt[j]), int(mt[j]) + 1)):
            h2 = (hd[j] + u) % 8
            row[i + 1] = c[j] + (DX[h2], DY[h2])
        out[j] = row
    return out


def rollout(state: UavState, seqs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, heading), each (n, q): the cells after each of the q decisions (Eq. 4-5)."""
    seqs = np.asarray(seqs, dtype=np.int64)
    h = (state.heading + np.cumsum(seqs, axis=1)) % 8
    x = state.x + np.cumsum(DX[h], axis=1)
    y = state.y + np.cumsum(DY[h], axis=1)
    return x, y, h


def normalise(values: np.ndarray, mask: np.ndarray,
              bounds: tuple[np.ndarray, np.ndarray] | None = None,
              floors: np.ndarray | None = None) -> np.ndarray:
    """Columns of ``values`` (n, k) mapped to [0, 1] by their min/max over ``mask`` rows.

    ``bounds`` (lo, hi) overrides the set's own range (DE normalises by a
    reference population it fixes once); ``floors`` (k,) are the smallest
    spans a column is divided by, so a column that hardly varies stays small.
    """
    if bounds is None:
        if not mask.any():
            return np.zeros_like(values)
        if floors is not None and kernels.enabled():
            return kernels.normalise(values, mask, floors)
        lo = values[mask].min(axis=0)
        hi = values[mask].max(axis=0)
    else:
        lo, hi = bounds
    span = hi - lo
    if floors is not None:
        span = np.where(span > 0, np.maximum(span, floors), span)
    safe = np.where(span > 0, span, 1.0)
    return np.where(span > 0, (values - lo) / safe, 0.0)


@dataclass
class Evaluation:
    """Raw terms and legality of n candidate sequences."""

    seqs: np.ndarray           # (n, q)
    terms: np.ndarray          # (n, 4): J1, J2, J3, J4 (J4 = 0 without neighbours)
    legal: np.ndarray          # (n,) in area, viable, and in the safest tier any sequence reaches
    area_ok: np.ndarray        # (n,) in area and viable over the horizon
    inside_steps: np.ndarray   # (n,) leading horizon steps in the area
    viable_steps: np.ndarray   # (n,) leading horizon steps in the area and viable
    separation_m: np.ndarray   # (n,) first-step distance to the nearest neighbour (inf: none)
    reach_m: np.ndarray        # (n,) first-step distance to the nearest cell a neighbour can reach
    tier: np.ndarray           # (n,) safety tier met (see SAFETY_TIERS; 0 is the strictest)
    end: np.ndarray            # (n, 2) the last cell of each sequence


# Safety tiers, strictest first (docs/algorithm.md, "Minimum safe distance"):
# 0: every horizon step keeps min_safe_m from each neighbour's planned cell for
#    that step (its current cell when it has not shared a plan), and the first
#    step keeps it from every cell an undecided neighbour can reach;
# 1: only the first step, against reach, current cells and planned cells;
# 2: the first step against current cells and the planned first cells of the
#    neighbours that decided already (undecided ones will yield: they decide
#    after and see this plan);
# 3: the first step against the planned first cells only;
# 4: nothing holds (the fallback rule chooses).
SAFETY_TIERS = 5


@dataclass
class HorizonProblem:
    """Everything the objective needs for one UAV's decision at one step."""

    state: UavState
    p: np.ndarray                       # (W, H) target-existence map
    psi: np.ndarray                     # (W, H) uncertainty map
    eta: float
    offsets: np.ndarray                 # (f, 2) footprint offsets
    cell_m: float
    weights: tuple[float, ...]          # 3 (autonomous) or 4 (interactive)
    neighbours: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    reach: np.ndarray | None = None     # (m', k, 2) of the undecided neighbours; None: 3 x 3 blocks
    min_safe_m: float = 0.0
    viable: np.ndarray | None = None    # (W, H, 8) or None: in-area only
    # (m, q', 2) each neighbour's planned cells after steps 1..q' (-1: not shared)
    plans: np.ndarray | None = None
    span_floors: tuple[float, ...] = (0.0, 0.0, 0.0, J4_SPAN_FLOOR)
    j4_reach_m: float = np.inf          # neighbours farther than this do not enter J4
    tie_break: str = "order"            # order | random | unsearched (docs/algorithm.md)
    rng: np.random.Generator | None = None
    frontier: np.ndarray | None = None  # (W, H) cells to the nearest unsearched cell
    # Or the same distances at given cells only, (xs, ys) -> (n,) (None: no unsearched cell),
    # so a decision without ties never computes the map.
    frontier_at: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None
    # (W, H) value of ending the horizon in each cell (the look-ahead of
    # docs/algorithm.md), added to the score; None: no look-ahead.
    terminal: np.ndarray | None = None

    def _where(self, nb: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
        """(m, q, 2) where each neighbour is at horizon step t, its plan if shared, else
        its cell, and (m, q) whether that is a planned cell."""
        m = len(nb)
        where = np.repeat(nb[:, None, :], q, axis=1)
        planned = np.zeros((m, q), dtype=bool)
        if self.plans is not None and len(self.plans):
            pl = np.asarray(self.plans, dtype=np.int64).reshape(m, -1, 2)
            qq = min(q, pl.shape[1])
            # A plan shorter than our horizon: the neighbour holds its last planned cell.
            pl = np.concatenate([pl, np.repeat(pl[:, -1:], q - qq, axis=1)], axis=1)[:, :q]
            known = (pl >= 0).all(axis=2)
            where = np.where(known[:, :, None], pl, where)
            planned = known
        return where, planned

    def _reach_of(self, nb: np.ndarray, planned: np.ndarray) -> np.ndarray:
        """(k, 2) every cell an undecided neighbour can be in after one step."""
        undecided = ~planned[:, 0]
        return (reach_cells(nb[undecided]) if self.reach is None else self.reach).reshape(-1, 2)

    def _safety(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(tier, first-step separation, first-step reach distance), each (n,)."""
        n, q = x.shape
        nb = np.asarray(self.neighbours, dtype=np.int64).reshape(-1, 2)
        d_min = self.min_safe_m / self.cell_m  # in cells
        where, planned = self._where(nb, q)
        wx, wy = where[:, :, 0].T[None], where[:, :, 1].T[None]        # (1, q, m)
        dh = np.hypot(x[:, :, None] - wx, y[:, :, None] - wy)
        horizon_ok = (dh >= d_min).all(axis=(1, 2))                     # (n,)
        d_cur = np.hypot(x[:, :1] - nb[None, :, 0], y[:, :1] - nb[None, :, 1])  # (n, m)
        sep = d_cur.min(axis=1) * self.cell_m
        first_plan = np.where(planned[None, :, 0], dh[:, 0, :], np.inf)
        plan_ok = (first_plan >= d_min).all(axis=1)
        cur_ok = (d_cur >= d_min).all(axis=1)
        rc = self._reach_of(nb, planned)
        if len(rc):
            rd = np.hypot(x[:, :1] - rc[None, :, 0], y[:, :1] - rc[None, :, 1]).min(axis=1)
            reach = rd * self.cell_m
        else:
            reach = np.full(n, np.inf)
        reach_ok = reach >= self.min_safe_m
        tier = np.full(n, 4, dtype=np.int64)
        tier[plan_ok] = 3
        tier[plan_ok & cur_ok] = 2
        tier[plan_ok & cur_ok & reach_ok] = 1
        tier[plan_ok & cur_ok & reach_ok & horizon_ok] = 0
        return tier, sep, reach

    def evaluate(self, seqs: np.ndarray) -> Evaluation:
        seqs = np.asarray(seqs, dtype=np.int64).reshape(len(seqs), -1)
        n, q = seqs.shape
        w, h = self.p.shape
        if not len(self.neighbours) and self.viable is not None and kernels.enabled():
            # Nobody heard: J1-J3 and legality in one compiled loop (the same numbers).
            s = self.state
            terms, inside_steps, viable_steps, end = kernels.evaluate_free(
                s.x, s.y, s.heading, seqs, self.p, self.psi, self.viable, self.offsets,
                float(self.eta))
            area_ok = viable_steps == q
            inf = np.full(n, np.inf)
            return Evaluation(seqs, terms, area_ok.copy(), area_ok, inside_steps, viable_steps,
                              inf, inf.copy(), np.zeros(n, dtype=np.int64), end)
        if self.viable is not None and kernels.enabled():
            return self._evaluate_near(seqs)
        x, y, hd = rollout(self.state, seqs)
        inside = (x >= 0) & (x < w) & (y >= 0) & (y < h)
        inside_steps = np.cumprod(inside, axis=1).sum(axis=1)
        if self.viable is not None:
            xc, yc = np.clip(x, 0, w - 1), np.clip(y, 0, h - 1)
            viable_steps = np.cumprod(inside & self.viable[xc, yc, hd], axis=1).sum(axis=1)
        else:
            viable_steps = inside_steps
        area_ok = viable_steps == q

        # Footprint cells of every horizon position: (n, q*f) flat indices, -1 outside.
        fx = (x[:, :, None] + self.offsets[None, None, :, 0]).reshape(n, -1)
        fy = (y[:, :, None] + self.offsets[None, None, :, 1]).reshape(n, -1)
        flat = np.where((fx >= 0) & (fx < w) & (fy >= 0) & (fy < h), fx * h + fy, -1)
        # A cell seen twice by one sequence counts once: sort rows, drop repeats.
        flat = np.sort(flat, axis=1)
        keep = flat >= 0
        keep[:, 1:] &= flat[:, 1:] != flat[:, :-1]
        idx = np.where(keep, flat, 0)
        pv = np.where(keep, self.p.reshape(-1)[idx], 0.0)
        sv = np.where(keep, self.psi.reshape(-1)[idx], 0.0)
        terms = np.zeros((n, 4))
        terms[:, 0] = pv.sum(axis=1)                          # Eq. 7
        terms[:, 1] = (1.0 - self.eta) * sv.sum(axis=1)       # Eq. 8
        terms[:, 2] = (1.0 - self.eta) * (pv * sv).sum(axis=1)  # Eq. 9

        nb = np.asarray(self.neighbours, dtype=float).reshape(-1, 2)
        sep = np.full(n, np.inf)
        reach = np.full(n, np.inf)
        tier = np.zeros(n, dtype=np.int64)
        if len(nb):
            dx = x[:, :, None] - nb[None, None, :, 0]
            dy = y[:, :, None] - nb[None, None, :, 1]
            d = np.sqrt(dx**2 + dy**2) * self.cell_m          # (n, q, m), Eq. 12
            near = np.hypot(*(nb - (self.state.x, self.state.y)).T) * self.cell_m <= self.j4_reach_m
            if near.any():
                mean_d = np.maximum(d[:, :, near].mean(axis=2), _MIN_DIST_M)  # sum_j l_ij / N_comu
                terms[:, 3] = np.log10(mean_d).mean(axis=1)   # Eq. 11
            tier, sep, reach = self._safety(x, y)
        legal = area_ok & (tier == 0)
        end = np.stack([x[:, -1], y[:, -1]], axis=1)
        return Evaluation(seqs, terms, legal, area_ok, inside_steps, viable_steps, sep, reach,
                          tier, end)

    def _evaluate_near(self, seqs: np.ndarray) -> Evaluation:
        """:meth:`evaluate` with neighbours in one compiled call (:func:`kernels.
        evaluate_near`), J4's log10 and its mean over the horizon numpy's: the same
        numbers."""
        q = seqs.shape[1]
        s = self.state
        nb = np.asarray(self.neighbours, dtype=np.int64).reshape(-1, 2)
        nbf = nb.astype(float)
        near = np.hypot(*(nbf - (s.x, s.y)).T) * self.cell_m <= self.j4_reach_m
        where, planned = self._where(nb, q)
        terms, inside_steps, viable_steps, end, mean_d, tier, sep, reach = kernels.evaluate_near(
            s.x, s.y, s.heading, seqs, self.p, self.psi, self.viable, self.offsets,
            float(self.eta), nbf, near, nb, where, planned[:, 0].copy(),
            self._reach_of(nb, planned), self.min_safe_m / self.cell_m, float(self.min_safe_m),
            float(self.cell_m))
        if near.any():
            terms[:, 3] = np.log10(mean_d).mean(axis=1)   # Eq. 11
        area_ok = viable_steps == q
        return Evaluation(seqs, terms, area_ok & (tier == 0), area_ok, inside_steps,
                          viable_steps, sep, reach, tier, end)

    def relax(self, ev: Evaluation) -> Evaluation:
        """Legal = in the area and in the strictest of tiers 0-1 some sequence meets.

        When not even tier 1 (a first move clear of every neighbour's reach)
        is possible, nothing is legal: the objective no longer decides, the
        conflict resolution of :meth:`fallback_index` does.
        """
        tiers = ev.tier[ev.area_ok]
        best = int(tiers.min()) if len(tiers) else SAFETY_TIERS - 1
        ev.legal = ev.area_ok & (ev.tier <= best) if best <= 1 else np.zeros_like(ev.area_ok)
        return ev

    def scores(self, ev: Evaluation,
               bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Weighted normalised objective (Eq. 6 / 13); -inf where illegal."""
        k = len(self.weights)
        floors = np.asarray(self.span_floors, dtype=float)[:k]
        norm = normalise(ev.terms[:, :k], ev.legal, None if bounds is None else
                         (bounds[0][:k], bounds[1][:k]), floors)
        s = norm @ np.asarray(self.weights, dtype=float)
        if self.terminal is not None:
            w, h = self.terminal.shape
            s = s + self.terminal[np.clip(ev.end[:, 0], 0, w - 1), np.clip(ev.end[:, 1], 0, h - 1)]
        return np.where(ev.legal, s, -np.inf)

    def free_scores(self, seqs: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """``scores(relax(evaluate(seqs)))``, the rows' end cells (n, 2) and the tied best
        rows for a UAV that hears nobody: the objective, legality and normalisation in one
        compiled call (:func:`kernels.solve_free`; Eq. 6-10), the ties in another, the
        same numbers (with the look-ahead's ``terminal`` added in the second).  None
        where that does not apply (neighbours, no viability table, no kernels) or no row
        is legal: then the whole :class:`Evaluation` is needed (the fallback rule)."""
        if len(self.neighbours) or self.viable is None or not kernels.enabled():
            return None
        seqs = np.asarray(seqs, dtype=np.int64).reshape(len(seqs), -1)
        k = len(self.weights)
        s = self.state
        norm, legal, end = kernels.solve_free(
            s.x, s.y, s.heading, seqs, self.p, self.psi, self.viable, self.offsets,
            float(self.eta), np.asarray(self.span_floors, dtype=float)[:k])
        # The weighted sum stays numpy's (BLAS), as in scores().
        scores, ties, finite = kernels.legal_ties(norm @ np.asarray(self.weights, dtype=float),
                                                  legal, TIE_TOLERANCE, self.terminal, end)
        if not finite:
            return None
        return scores, end, ties

    def best_index(self, ev: Evaluation, scores: np.ndarray) -> int:
        """The argmax of ``scores``, ties broken by ``tie_break``.

        order: the first row (the solver's table order: fewest turns);
        unsearched: the sequence ending nearest an unsearched cell, then as
        random; random: uniform among the tied rows with the agent's seeded rng.
        """
        return self.best_at(ev.end, scores)

    def best_at(self, end: np.ndarray, scores: np.ndarray,
                ties: np.ndarray | None = None) -> int:
        """:meth:`best_index` from the rows' end cells (n, 2) only; ``ties``: the rows
        within the tolerance of the best, when known (:meth:`free_scores`)."""
        if ties is None:
            ties = np.flatnonzero(scores >= scores.max() - TIE_TOLERANCE)
        if self.tie_break == "order" or len(ties) == 1:
            return int(ties[0])
        if self.tie_break == "unsearched":
            w, h = self.p.shape
            ex = np.clip(end[ties, 0], 0, w - 1)
            ey = np.clip(end[ties, 1], 0, h - 1)
            f = (self.frontier[ex, ey] if self.frontier is not None else
                 self.frontier_at(ex, ey) if self.frontier_at is not None else None)
            if f is not None:
                ties = ties[f <= f.min() + TIE_TOLERANCE]
        if self.rng is None or len(ties) == 1:
            return int(ties[0])
        return int(ties[self.rng.integers(len(ties))])

    def fallback_index(self, ev: Evaluation) -> int:
        """When no sequence is legal, the conflict resolution: keep clear, then stay viable.

        In this order: the first move stays in the area (otherwise the
        agent's emergency turn would choose, blind to the neighbours); it
        keeps clear of the cells the neighbours that decided first will fly
        to (tier 3: broken only when every move breaks it); the longest
        viable, then in-area prefix (a non-viable state leads into a corner
        only a sharper turn than the limit gets out of); then the strictest tier.

        Within those, keep apart: maximise the first-step separation from the
        neighbours' reach, then from their current cells.  Ties go to the
        earliest row (the solver's table order).
        """
        order = np.lexsort((-np.arange(len(ev.seqs)), ev.separation_m, ev.reach_m, -ev.tier,
                            ev.inside_steps, ev.viable_steps, ev.tier <= 3, ev.inside_steps > 0))
        return int(order[-1])
