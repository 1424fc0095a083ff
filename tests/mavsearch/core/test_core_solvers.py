"""Exhaustive = brute force; DE reaches the optimum; baselines stay legal."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core.grid import UavState, footprint_offsets, viable_states
from mavsearch.core.objective import HorizonProblem
from mavsearch.core.solvers import (
    Lawnmower,
    differential_evolution,
    exhaustive,
    random_move,
    sequence_table,
)


def brute_force(pr: HorizonProblem, m: int, q: int) -> tuple[float, dict[tuple[int, ...], float]]:
    """The objective in plain Python, one sequence at a time (the reference)."""
    w, h = pr.p.shape
    rows = []
    for seq in itertools.product(range(-m, m + 1), repeat=q):
        s, path, ok = pr.state, [], True
        for u in seq:
            s = s.step(u)
            path.append(s)
            inside = 0 <= s.x < w and 0 <= s.y < h
            ok = ok and inside and (pr.viable is None or bool(pr.viable[s.x, s.y, s.heading]))
        seen = set()
        for s in path:
            for dx, dy in pr.offsets.tolist():
                if 0 <= s.x + dx < w and 0 <= s.y + dy < h:
                    seen.add((s.x + dx, s.y + dy))
        j1 = sum(pr.p[c] for c in seen)
        j2 = sum((1 - pr.eta) * pr.psi[c] for c in seen)
        j3 = sum((1 - pr.eta) * pr.p[c] * pr.psi[c] for c in seen)
        j4 = 0.0
        nb = pr.neighbours.tolist()
        if nb:
            for s in path:
                ds = [math.hypot(s.x - a, s.y - b) * pr.cell_m for a, b in nb]
                j4 += math.log10(max(sum(ds) / len(ds), 1.0)) / q
        # Safety tier 1: the first move clear of the 3 x 3 block each neighbour
        # may reach; tier 0 also keeps every horizon step clear of its cell.
        tier = 0
        first = path[0]
        for a, b in nb:
            for ra in (a - 1, a, a + 1):
                for rb in (b - 1, b, b + 1):
                    if math.hypot(first.x - ra, first.y - rb) * pr.cell_m < pr.min_safe_m:
                        tier = 2
            if tier == 0 and any(math.hypot(s.x - a, s.y - b) * pr.cell_m < pr.min_safe_m
                                 for s in path):
                tier = 1
        rows.append((seq, ok, [j1, j2, j3, j4][: len(pr.weights)], tier))
    best = min((r[3] for r in rows if r[1]), default=2)
    rows = [(seq, ok and tier <= best <= 1, t) for seq, ok, t, tier in rows]
    legal = [r for r in rows if r[1]]
    k = len(pr.weights)
    lo = [min(r[2][i] for r in legal) for i in range(k)]
    hi = [max(r[2][i] for r in legal) for i in range(k)]
    # J4's span is floored at one decade (objective.J4_SPAN_FLOOR).
    span = [max(hi[i] - lo[i], 1.0 if i == 3 else 0.0) if hi[i] > lo[i] else 0.0
            for i in range(k)]
    scores = {}
    for seq, ok, t in rows:
        if ok:
            scores[seq] = sum(pr.weights[i] * ((t[i] - lo[i]) / span[i] if span[i] > 0
                                               else 0.0) for i in range(k))
    return max(scores.values()), scores


def random_problem(seed: int, q: int, n_nb: int, radius: int, m: int = 1) -> HorizonProblem:
    rng = np.random.default_rng(seed)
    w, h = 9, 7
    v = viable_states(w, h, m)
    # A viable start, so that some sequence is legal.
    states = np.argwhere(v)
    x, y, hd = states[rng.integers(len(states))]
    nb = rng.integers(0, [w, h], size=(n_nb, 2))
    weights = (0.2, 0.2, 0.2, 0.4) if n_nb else (0.3, 0.3, 0.4)
    return HorizonProblem(state=UavState(int(x), int(y), int(hd)), p=rng.random((w, h)) * 0.3,
                          psi=0.5 ** rng.integers(0, 4, (w, h)), eta=0.5,
                          offsets=footprint_offsets(radius), cell_m=100.0, weights=weights,
                          neighbours=nb, min_safe_m=50.0, viable=v)


def test_sequence_table_order_and_cache() -> None:
    t = sequence_table(1, 3)
    assert t.shape == (27, 3)
    assert len({tuple(r) for r in t.tolist()}) == 27
    assert t[0].tolist() == [0, 0, 0]  # straight wins ties
    turns = np.abs(t).sum(axis=1)
    assert (np.diff(turns) >= 0).all()
    assert sequence_table(1, 3) is t
    assert sequence_table(2, 2).shape == (25, 2)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), q=st.integers(1, 4), n_nb=st.integers(0, 2),
       radius=st.integers(0, 1), m=st.integers(1, 2))
def test_exhaustive_equals_brute_force(seed: int, q: int, n_nb: int, radius: int, m: int) -> None:
    pr = random_problem(seed, q, n_nb, radius, m)
    sol = exhaustive(pr, m, q)
    try:
        best, scores = brute_force(pr, m, q)
    except ValueError:  # nothing legal (a neighbour's reach blocks every first move)
        assert sol.fallback
        return
    assert not sol.fallback
    assert sol.score == pytest.approx(best, abs=1e-9)
    assert scores[sol.sequence] == pytest.approx(best, abs=1e-9)


def test_de_reaches_the_exact_optimum_in_most_runs() -> None:
    hits = runs = 0
    for q in (3, 4):
        for case in range(5):
            pr = random_problem(100 + case, q, case % 2, 0)
            _, scores = brute_force(pr, 1, q)
            best = max(scores.values())
            for seed in range(4):
                sol = differential_evolution(pr, 1, q, np.random.default_rng(seed))
                runs += 1
                hits += scores.get(sol.sequence, -1.0) >= best - 1e-9
    assert hits >= 0.8 * runs, f"DE found the optimum in {hits}/{runs} runs"


def test_de_is_seeded() -> None:
    pr = random_problem(7, 5, 0, 0)
    a = differential_evolution(pr, 1, 5, np.random.default_rng(3))
    b = differential_evolution(pr, 1, 5, np.random.default_rng(3))
    assert a == b


def test_random_move_is_legal_and_seeded() -> None:
    pr = random_problem(11, 1, 0, 0)
    legal = {tuple(r) for r, ok in zip(sequence_table(1, 1).tolist(),
                                       pr.evaluate(sequence_table(1, 1)).legal, strict=True) if ok}
    a = [random_move(pr, 1, np.random.default_rng(5)).sequence for _ in range(3)]
    rng = np.random.default_rng(9)
    moves = {random_move(pr, 1, rng).sequence for _ in range(60)}
    assert moves == legal  # every legal move, and only those, gets drawn
    assert len(set(a)) == 1


def test_lawnmower_strips_and_flight() -> None:
    w, h = 16, 12
    lm = Lawnmower(1, 3, w, h, 0)  # band of rows 4..7
    assert lm.waypoints[:4] == [(0, 4), (15, 4), (15, 5), (0, 5)]
    assert {y for _, y in lm.waypoints} == {4, 5, 6, 7}
    wide = Lawnmower(0, 1, w, h, 1)
    assert sorted({y for _, y in wide.waypoints}) == [1, 4, 7, 10]
    v = viable_states(w, h, 1)
    s = UavState(2, 0, 2)
    seen = set()
    for _ in range(200):
        pr = HorizonProblem(state=s, p=np.zeros((w, h)), psi=np.ones((w, h)), eta=0.5,
                            offsets=footprint_offsets(0), cell_m=100.0, weights=(0.3, 0.3, 0.4),
                            viable=v)
        sol = lm.decide(pr, 1)
        assert not sol.fallback and abs(sol.sequence[0]) <= 1
        s = s.step(sol.sequence[0])
        assert 0 <= s.x < w and 0 <= s.y < h
        seen.add((s.x, s.y))
    band = {(x, y) for x in range(w) for y in range(4, 8)}
    assert len(band & seen) >= 0.7 * len(band)
