"""J1..J4, legality and normalisation on a tiny grid, by hand (Eq. 6-14)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavsearch.core.grid import UavState, footprint_offsets, viable_states
from mavsearch.core.objective import HorizonProblem, normalise, reach_cells, rollout

# 4 x 3 grid, maps indexed [x, y].
P = np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6], [0.05, 0.15, 0.25], [0.7, 0.8, 0.9]])
PSI = np.array([[1.0, 0.5, 1.0], [1.0, 0.25, 0.5], [1.0, 1.0, 0.5], [0.5, 1.0, 1.0]])
START = UavState(0, 1, 0)  # west edge, heading east


def problem(radius: int = 0, weights: tuple[float, ...] = (0.3, 0.3, 0.4), **kw) -> HorizonProblem:
    return HorizonProblem(state=START, p=P, psi=PSI, eta=0.5, offsets=footprint_offsets(radius),
                          cell_m=100.0, weights=weights, **kw)


def test_rollout_eq4_5() -> None:
    x, y, h = rollout(START, np.array([[0, 0], [1, 0], [-1, 1]]))
    assert x.tolist() == [[1, 2], [1, 2], [1, 2]]
    assert y.tolist() == [[1, 1], [2, 3], [0, 0]]
    assert h.tolist() == [[0, 0], [1, 1], [7, 0]]


def test_terms_by_hand() -> None:
    ev = problem().evaluate(np.array([[0, 0], [1, 0], [-1, 1]]))
    # Straight: cells (1,1), (2,1).
    assert ev.terms[0, 0] == pytest.approx(0.5 + 0.15)                       # J1, Eq. 7
    assert ev.terms[0, 1] == pytest.approx(0.5 * (0.25 + 1.0))               # J2, Eq. 8
    assert ev.terms[0, 2] == pytest.approx(0.5 * (0.5 * 0.25 + 0.15 * 1.0))  # J3, Eq. 9
    # Left then straight leaves the area at (2, 3): illegal.
    assert ev.legal.tolist() == [True, False, True]
    assert ev.inside_steps.tolist() == [2, 1, 2]
    # Right then left: (1,0), (2,0).
    assert ev.terms[2, 0] == pytest.approx(0.4 + 0.05)
    assert ev.terms[2, 1] == pytest.approx(0.5 * (1.0 + 1.0))
    assert ev.terms[:, 3].tolist() == [0.0, 0.0, 0.0]  # no neighbours, no J4


def test_cell_seen_twice_counts_once() -> None:
    # Footprint radius 1 around (1,1) and (2,1) covers the whole 4 x 3 grid once.
    ev = problem(radius=1).evaluate(np.array([[0, 0]]))
    assert ev.terms[0, 0] == pytest.approx(P.sum())
    assert ev.terms[0, 1] == pytest.approx(0.5 * PSI.sum())
    assert ev.terms[0, 2] == pytest.approx(0.5 * (P * PSI).sum())


def test_j4_eq11_12_by_hand() -> None:
    nb = np.array([[3, 1], [0, 0]])
    ev = problem(weights=(0.2, 0.2, 0.2, 0.4), neighbours=nb).evaluate(np.array([[0, 0]]))
    # Step 1 at (1,1): distances 200 and sqrt(2)*100; step 2 at (2,1): 100 and sqrt(5)*100.
    s1 = math.log10((200 + math.sqrt(2) * 100) / 2)
    s2 = math.log10((100 + math.sqrt(5) * 100) / 2)
    assert ev.terms[0, 3] == pytest.approx((s1 + s2) / 2)
    assert ev.separation_m[0] == pytest.approx(math.sqrt(2) * 100)


def test_min_safe_distance_makes_sequences_illegal() -> None:
    seqs = np.array([[0, 0], [1, -1], [-1, 1]])
    # A neighbour at (2, 2) may be anywhere in x 1..3, y 1..3 next step: the
    # first cells (1, 1) and (1, 2) could collide, (1, 0) is 100 m from its reach.
    pr = problem(neighbours=np.array([[2, 2]]), min_safe_m=50.0)
    ev = pr.evaluate(seqs)
    assert ev.legal.tolist() == [False, False, True]
    assert ev.area_ok.all()
    assert ev.reach_m.tolist() == [0.0, 0.0, 100.0]
    assert ev.separation_m[2] == pytest.approx(math.sqrt(5) * 100)
    assert np.isneginf(pr.scores(ev)[:2]).all()
    # 100 m from the reach is not enough for 150 m of safety.
    assert not problem(neighbours=np.array([[2, 2]]), min_safe_m=150.0).evaluate(seqs).legal.any()


def test_fallback_when_everything_is_illegal_maximises_separation() -> None:
    seqs = np.array([[0, 0], [1, -1], [-1, 1]])
    # Neighbours at (1,1) and (1,2) can reach every first cell: nothing is legal, and
    # (1, 0) keeps the most distance from their current cells.
    pr = problem(neighbours=np.array([[1, 1], [1, 2]]), min_safe_m=150.0)
    ev = pr.evaluate(seqs)
    assert not ev.legal.any()
    assert pr.fallback_index(ev) == 2  # (1, 0): 100 m from (1, 1), the largest minimum


def test_normalise_columns_over_legal_rows() -> None:
    v = np.array([[1.0, 5.0], [3.0, 5.0], [2.0, 5.0], [100.0, -7.0]])
    out = normalise(v, np.array([True, True, True, False]))
    np.testing.assert_allclose(out[:3], [[0, 0], [1, 0], [0.5, 0]])  # constant column -> 0


def test_weighted_score_eq6_by_hand() -> None:
    seqs = np.array([[0, 0], [-1, 1]])
    pr = problem()
    ev = pr.evaluate(seqs)
    # Straight: J1 0.65, J2 0.625, J3 0.1375; right-left: J1 0.45, J2 1.0, J3 0.5*(0.4+0.05).
    # Normalised over the two: straight (1, 0, 0); right-left (0, 1, 1).
    s = pr.scores(ev)
    assert s[0] == pytest.approx(0.3)
    assert s[1] == pytest.approx(0.3 + 0.4)


def test_viability_rejects_traps_beyond_the_horizon() -> None:
    # On a 6 x 6 grid, (5, 3) heading east is a trap: all three moves leave the
    # area with a 45-degree turn limit.  From (4, 3) heading east, going
    # straight is in the area for one step but not viable; turning left leads
    # to (5, 4) heading north-east, from which (5, 5) north then (4, 5)... is
    # also doomed; turning right is the mirror image.
    v = viable_states(6, 6, 1)
    assert not v[5, 3, 0]
    assert v[2, 2, 0] and v[0, 0, 1]
    p = np.full((6, 6), 0.1)
    pr = HorizonProblem(state=UavState(4, 3, 0), p=p, psi=np.ones((6, 6)), eta=0.5,
                        offsets=footprint_offsets(0), cell_m=100.0, weights=(0.3, 0.3, 0.4),
                        viable=v)
    ev = pr.evaluate(np.array([[0], [1], [-1]]))
    assert ev.inside_steps.tolist() == [1, 1, 1]
    assert ev.viable_steps.tolist() == [0, int(v[5, 4, 1]), int(v[5, 2, 7])]
    # With nothing legal, the fallback stays in the area longest: straight
    # leaves at step 2, left-left-straight runs up the east edge to leave at step 3.
    ev2 = pr.evaluate(np.array([[0, 0, 0], [1, 1, 0]]))
    assert not ev2.legal.any()
    assert ev2.inside_steps.tolist() == [1, 2]
    assert pr.fallback_index(ev2) == 1


def test_viable_states_invariant() -> None:
    # Every viable state is in the area and has a move into another viable state.
    from mavsearch.core.grid import DX, DY
    for w, h, m in [(6, 6, 1), (9, 5, 1), (4, 3, 2), (12, 10, 2)]:
        v = viable_states(w, h, m)
        for x, y, hd in zip(*np.nonzero(v), strict=True):
            ok = False
            for u in range(-m, m + 1):
                h2 = (hd + u) % 8
                x2, y2 = x + DX[h2], y + DY[h2]
                ok |= bool(0 <= x2 < w and 0 <= y2 < h and v[x2, y2, h2])
            assert ok
    assert not viable_states(4, 3, 1).any()  # too small to turn around at 45 degrees


def test_reach_cells_by_heading() -> None:
    block = reach_cells(np.array([[5, 5]]))
    assert {tuple(c) for c in block[0].tolist()} == {(x, y) for x in (4, 5, 6) for y in (4, 5, 6)}
    known = reach_cells(np.array([[5, 5], [2, 2]]), np.array([0, -1]), np.array([1, 1]))
    assert {tuple(c) for c in known[0].tolist()} == {(5, 5), (6, 4), (6, 5), (6, 6)}
    assert {tuple(c) for c in known[1].tolist()} == {(x, y) for x in (1, 2, 3) for y in (1, 2, 3)}
    wide = reach_cells(np.array([[5, 5]]), np.array([2]), np.array([4]))
    assert len({tuple(c) for c in wide[0].tolist()}) == 9  # all 8 moves and the cell


def test_known_heading_frees_cells_behind_the_neighbour() -> None:
    # Neighbour at (2, 2) heading east: it can reach (3, 1..3) only, so (1, 2)
    # and (1, 1) become legal; its current cell (2, 2) stays forbidden.
    seqs = np.array([[0, 0], [1, -1], [-1, 1]])
    nb = np.array([[2, 2]])
    pr = problem(neighbours=nb, min_safe_m=50.0, reach=reach_cells(nb, np.array([0]), 1))
    ev = pr.evaluate(seqs)
    assert (ev.tier <= 1).tolist() == [True, True, True]  # the first move is safe for all
    # Over the whole horizon, (1, -1) ends its second move in the neighbour's cell.
    assert ev.legal.tolist() == [True, False, True]
    pr = problem(neighbours=np.array([[1, 2]]), min_safe_m=50.0,
                 reach=reach_cells(np.array([[1, 2]]), np.array([0]), 1))
    assert (pr.evaluate(seqs).tier <= 1).tolist() == [True, False, True]
