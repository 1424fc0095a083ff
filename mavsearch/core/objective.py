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
corner it cannot turn out of); the first cell (the move that is flown) must
be at least ``min_safe_distance_m`` from every cell each neighbour occupies
now or may occupy after the same step (``reach``).  Neighbours move
simultaneously, so comparing with their current cells alone would let two
UAVs step into the same cell.  When a neighbour's heading is known (the
agent learns it from the neighbour's shared snapshot) its reach is its cell
and the 2m+1 cells its turn limit allows; otherwise the 3 x 3 block around
it (:func:`reach_cells`).
Only the first move is flown (receding horizon) and the rest is re-planned,
so safety is enforced where it matters now.

Normalisation (SPEC): each term is mapped to [0, 1] by its min and max over
the legal candidate set, then weighted: autonomous w1 J1 + w2 J2 + w3 J3
(Eq. 6), interactive adds w4 J4 (Eq. 13).  A term constant over the set
contributes 0.  One exception: J4's span is floored at one decade of mean
distance (:data:`J4_SPAN_FLOOR`).  Min-max scaling would otherwise stretch
the 0.01-decade differences a few moves make to neighbours 30 km away into
the full [0, 1], so the anti-collision term would push UAVs apart as hard at
30 km as at 1 km and crowd out the search gains; in the paper's unscaled
Eq. 13 it barely matters at long range.  With the floor, coverage rises with
R as the paper's Fig. 9 reports instead of falling beyond 10 km.
Everything is vectorised over sequences and cells.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mavsearch.core.grid import DX, DY, UavState

__all__ = ["Evaluation", "HorizonProblem", "normalise", "reach_cells", "rollout"]

_MIN_DIST_M = 1.0
J4_SPAN_FLOOR = 1.0  # decades of mean neighbour distance (see module docstring)
_SPAN_FLOORS = np.array([0.0, 0.0, 0.0, J4_SPAN_FLOOR])  # per term J1..J4; only J4 floored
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
    legal: np.ndarray          # (n,) in area, viable, safe
    area_ok: np.ndarray        # (n,) in area and viable over the horizon
    inside_steps: np.ndarray   # (n,) leading horizon steps in the area
    viable_steps: np.ndarray   # (n,) leading horizon steps in the area and viable
    separation_m: np.ndarray   # (n,) first-step distance to the nearest neighbour (inf: none)
    reach_m: np.ndarray        # (n,) first-step distance to the nearest cell a neighbour can reach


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
    reach: np.ndarray | None = None     # (m, k, 2) from reach_cells; None: 3 x 3 blocks
    min_safe_m: float = 0.0
    viable: np.ndarray | None = None    # (W, H, 8) or None: in-area only

    def evaluate(self, seqs: np.ndarray) -> Evaluation:
        seqs = np.asarray(seqs, dtype=np.int64).reshape(len(seqs), -1)
        n, q = seqs.shape
        w, h = self.p.shape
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
        legal = area_ok.copy()
        if len(nb):
            dx = x[:, :, None] - nb[None, None, :, 0]
            dy = y[:, :, None] - nb[None, None, :, 1]
            d = np.sqrt(dx**2 + dy**2) * self.cell_m          # (n, q, m), Eq. 12
            mean_d = np.maximum(d.mean(axis=2), _MIN_DIST_M)  # sum_j l_ij / N_comu
            terms[:, 3] = np.log10(mean_d).mean(axis=1)       # Eq. 11
            sep = d[:, 0, :].min(axis=1)
            rc = (reach_cells(nb) if self.reach is None else self.reach).reshape(-1, 2)
            rd = np.hypot(x[:, :1] - rc[None, :, 0], y[:, :1] - rc[None, :, 1])
            reach = rd.min(axis=1) * self.cell_m
            legal &= reach >= self.min_safe_m
        return Evaluation(seqs, terms, legal, area_ok, inside_steps, viable_steps, sep, reach)

    def scores(self, ev: Evaluation,
               bounds: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """Weighted normalised objective (Eq. 6 / 13); -inf where illegal."""
        k = len(self.weights)
        norm = normalise(ev.terms[:, :k], ev.legal, None if bounds is None else
                         (bounds[0][:k], bounds[1][:k]), _SPAN_FLOORS[:k])
        s = norm @ np.asarray(self.weights, dtype=float)
        return np.where(ev.legal, s, -np.inf)

    def fallback_index(self, ev: Evaluation) -> int:
        """When no sequence is legal: stay viable, then in the area, longest; then keep apart.

        SPEC hands the too-close case to a separate rule; ours is "among the
        sequences that stay in the area, maximise the first-step separation"
        (from the neighbours' reach, then from their current cells).  Ties go
        to the earliest row (the solver's table order).
        """
        order = np.lexsort((-np.arange(len(ev.seqs)), ev.separation_m, ev.reach_m,
                            ev.inside_steps, ev.viable_steps))
        return int(order[-1])
