"""The compiled kernels (numba) give the very numbers of the numpy paths they stand for.

mavsearch/core/kernels.py runs the prior's erf, the objective (of a UAV alone or with
neighbours) and the look-ahead's Gaussian as compiled loops when numba is installed;
the numpy paths stay.  Here both are
run on the same inputs, piece by piece and as whole simulate runs over several
missions, seeds and policies, and compared with np.array_equal (bit for bit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator

import numpy as np
import pytest
from core_helpers import assert_same_run, wide_evidence_scenario

from mavsearch.core import kernels
from mavsearch.core.grid import UavState, footprint_offsets, viable_states
from mavsearch.core.objective import HorizonProblem, normalise
from mavsearch.core.priors import PriorModel
from mavsearch.core.solvers import sequence_table
from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate

pytest.importorskip("numba")


@pytest.fixture
def numpy_path() -> Iterator[None]:
    """The numpy paths for the test's duration."""
    old = kernels.set_enabled(False)
    yield
    kernels.set_enabled(old)


def _both(fn):  # type: ignore[no-untyped-def]
    """fn() with the kernels, then with the numpy paths."""
    old = kernels.set_enabled(True)
    try:
        assert kernels.enabled()
        fast = fn()
        kernels.set_enabled(False)
        slow = fn()
    finally:
        kernels.set_enabled(old)
    return fast, slow


@pytest.mark.parametrize("name", ["paper-5.2-moving-targets", "bench-hard-6uav-30targets",
                                  "demo"])
def test_the_prior_is_the_same_with_the_kernel(name: str) -> None:
    sc = load_scenario(name)
    times = np.arange(0, sc.steps, 11) * sc.step_s

    def prior() -> list[np.ndarray]:
        pm = PriorModel(sc.area, sc.targets)
        return [pm.existence(t) for t in times] + [pm.masses(t) for t in times[::5]]

    fast, slow = _both(prior)
    assert all(np.array_equal(a, b) for a, b in zip(fast, slow, strict=True))


def _random_maps(rng: np.random.Generator, w: int, h: int
                 ) -> tuple[np.ndarray, np.ndarray, UavState]:
    """p over twelve decades, psi in powers of a half, and a start state anywhere."""
    p = rng.random((w, h)) * 10.0 ** rng.integers(-12, 0, (w, h))
    psi = 0.5 ** rng.integers(0, 6, (w, h)).astype(float)
    state = UavState(int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(0, 8)))
    return p, psi, state


@pytest.mark.parametrize("radius,q", [(0, 3), (1, 3), (2, 4), (0, 6), (3, 5)])
def test_the_objective_of_a_uav_alone_is_the_same_with_the_kernel(radius: int, q: int) -> None:
    """Random maps, every start state near and far from the border: rows of 3^q
    sequences and footprints of q (2r+1)² cells (beyond numpy's 128-value sum blocks)."""
    rng = np.random.default_rng(radius * 10 + q)
    w, h = 17, 13
    viable = viable_states(w, h, 1)
    offsets = footprint_offsets(radius)
    table = sequence_table(1, q)
    for _ in range(40):
        p, psi, state = _random_maps(rng, w, h)
        problem = HorizonProblem(state, p, psi, 0.5, offsets, 100.0, (0.3, 0.3, 0.4),
                                 viable=viable)
        fast, slow = _both(lambda pr=problem: pr.evaluate(table))
        for f in dataclasses.fields(fast):
            assert np.array_equal(getattr(fast, f.name), getattr(slow, f.name)), f.name


@pytest.mark.parametrize("radius,q", [(0, 3), (1, 3), (0, 5)])
def test_the_objective_with_neighbours_is_the_same_with_the_kernel(radius: int, q: int) -> None:
    """Neighbours near (closer than the safe distance, in J4's reach or not), far and on
    the UAV's own cell, 1 to 12 of them (J4's mean past numpy's 8-value blocks), plans
    shared by some (shorter than the horizon, or -1: not shared), the reach of undecided
    ones with headings or as 3 x 3 blocks: every field of the Evaluation, and the
    relaxed legality, equal bit for bit."""
    from mavsearch.core.objective import reach_cells

    rng = np.random.default_rng(100 + radius * 10 + q)
    w, h = 23, 19
    viable = viable_states(w, h, 1)
    offsets = footprint_offsets(radius)
    table = sequence_table(1, q)
    for trial in range(60):
        p, psi, state = _random_maps(rng, w, h)
        m = int(rng.integers(1, 13))
        spread = int(rng.choice([2, 6, 25]))
        nb = np.clip(np.array([state.x, state.y]) + rng.integers(-spread, spread + 1, (m, 2)),
                     -1, max(w, h))
        plans = None
        if trial % 3:
            plans = rng.integers(0, 19, (m, int(rng.integers(1, q + 2)), 2))
            plans[rng.random(m) < 0.5] = -1
        reach = (None if trial % 4 == 0 else
                 reach_cells(nb, rng.integers(-1, 8, m), int(rng.integers(1, 3))))
        problem = HorizonProblem(state, p, psi, 0.5, offsets, float(rng.choice([100.0, 1000.0])),
                                 (0.2, 0.2, 0.2, 0.4), neighbours=nb, reach=reach,
                                 min_safe_m=float(rng.choice([0.0, 150.0, 500.0, 2500.0])),
                                 viable=viable, plans=plans,
                                 j4_reach_m=float(rng.choice([np.inf, 5000.0, 300.0])))

        def run(pr: HorizonProblem = problem) -> object:
            return pr.relax(pr.evaluate(table))

        fast, slow = _both(run)
        for f in dataclasses.fields(fast):
            assert np.array_equal(getattr(fast, f.name), getattr(slow, f.name)), f.name


def _runs() -> list[tuple[str, object, int, str]]:
    paper = load_scenario("paper-5.2-moving-targets")
    hard = load_scenario("bench-hard-6uav-30targets")
    wide = wide_evidence_scenario(60)
    demo = load_scenario("demo")
    paper = dataclasses.replace(paper, steps=200)
    return [("paper-5.2", paper, 0, "horizon"), ("paper-5.2", paper, 3, "horizon"),
            ("hard-6", dataclasses.replace(hard, steps=80), 1, "horizon"),
            ("evidence+r1", wide, 0, "horizon"), ("evidence+r1", wide, 2, "horizon"),
            ("demo", demo, 1, "horizon"), ("demo-40", dataclasses.replace(demo, steps=40), 0,
                                          "de")]


@pytest.mark.parametrize("name,scenario,seed,policy", _runs(),
                         ids=[f"{n}-{s}-{p}" for n, _, s, p in _runs()])
def test_whole_runs_are_the_same_with_the_kernels(name: str, scenario: object, seed: int,
                                                  policy: str) -> None:
    fast, slow = _both(lambda: simulate(scenario, seed, policy))  # type: ignore[arg-type]
    assert_same_run(fast, slow)


def test_without_numba_the_numpy_paths_run(numpy_path: None) -> None:
    assert not kernels.enabled()
    sc = dataclasses.replace(load_scenario("demo"), steps=5)
    assert len(simulate(sc, 0).tracks) == 5


def test_normalise_is_the_same_with_the_kernel() -> None:
    """Columns that vary, that are constant, that vary less than their floor; masks with
    one row, some rows, every row."""
    rng = np.random.default_rng(7)
    for _ in range(300):
        n, k = int(rng.integers(1, 60)), int(rng.integers(1, 5))
        values = rng.random((n, k + 1)) * 10.0 ** rng.integers(-9, 2, k + 1)
        values[:, rng.random(k + 1) < 0.2] = 0.25  # constant columns
        mask = rng.random(n) < rng.random()
        mask[rng.integers(n)] = True
        floors = np.where(rng.random(k) < 0.5, 0.0, 10.0 ** rng.integers(-9, 1, k))
        fast, slow = _both(lambda v=values[:, :k], m=mask, f=floors: normalise(v, m, None, f))
        assert np.array_equal(fast, slow)


def test_the_bayesian_update_is_the_same_with_the_kernel() -> None:
    """Footprints inside, across and outside the border, cells seen twice, evidence near
    and past the clip (a fused neighbour's), counts near saturation, the decay's list of
    touched cells growing until it gives way to the whole map."""
    from mavsearch.core.maps import COUNT_MAX, LLR_MAX, BeliefMaps

    def run() -> list[np.ndarray]:
        rng = np.random.default_rng(11)
        maps = BeliefMaps(23, 17, 0.5, 0.9, 0.05, 300.0)
        maps.counts[3, 4] = COUNT_MAX - 1
        out = []
        for k in range(60):
            m = int(rng.integers(1, 12))
            cells = rng.integers(-2, 25, (m, 2))
            if k % 7 == 0:
                cells[-1] = cells[0]  # a cell twice
            if k % 9 == 0:
                cells[0] = (3, 4)
            if k == 30:  # a neighbour's evidence beyond the clip
                maps.fuse(maps.counts.copy(), np.full(maps.shape, 1.5 * LLR_MAX), 10.0 * k)
            maps.observe(10.0 * k, cells, rng.random(m) < 0.5)
            nz = (np.zeros(0, dtype=np.int64) if maps._nonzero is None
                  else np.sort(maps._nonzero))
            out += [maps.counts.copy(), maps.llr.copy(), maps._marked.copy(), nz]
        return out

    fast, slow = _both(run)
    assert all(np.array_equal(a, b) for a, b in zip(fast, slow, strict=True))


def test_the_ties_are_the_same_with_the_kernel() -> None:
    """Scores with exact and near ties (within and just beyond the tolerance), illegal
    rows, none legal, a NaN, with and without a look-ahead's value: the masked scores,
    the tied rows, whether any is finite."""
    from mavsearch.core.objective import TIE_TOLERANCE

    rng = np.random.default_rng(5)
    old = kernels.set_enabled(True)
    try:
        for _ in range(300):
            n = int(rng.integers(1, 40))
            s = np.round(rng.random(n), int(rng.integers(1, 3)))
            s[rng.random(n) < 0.2] += rng.choice([0.5, 1.5, -0.5]) * TIE_TOLERANCE
            if rng.random() < 0.05:
                s[rng.integers(n)] = np.nan
            legal = rng.random(n) < rng.random()
            if rng.random() < 0.5:  # the look-ahead's value at each row's end (clipped)
                terminal = rng.random((7, 5)) * rng.choice([1e-9, 1.0])
                end = rng.integers(-2, 9, (n, 2))
                scores, ties, finite = kernels.legal_ties(s, legal, TIE_TOLERANCE, terminal,
                                                          end)
                s = s + terminal[np.clip(end[:, 0], 0, 6), np.clip(end[:, 1], 0, 4)]
            else:
                scores, ties, finite = kernels.legal_ties(s, legal, TIE_TOLERANCE)
            want = np.where(legal, s, -np.inf)
            assert np.array_equal(scores, want, equal_nan=True)
            assert finite == bool(np.isfinite(want).any())
            assert np.array_equal(ties, np.flatnonzero(want >= want.max() - TIE_TOLERANCE))
    finally:
        kernels.set_enabled(old)


def test_the_look_ahead_passes_are_scipys_gaussian_filter1d() -> None:
    """kernels.terminal_window with a gain of p itself (one weight 1, floors 1, no share)
    is scipy's two gaussian_filter1d passes (mode "constant") on the window, read where
    sequences end: random maps with exact zeros and tiny values, windows at the area's
    border (zeros beyond) and inside, sigmas whose radius is 1 to 32 cells."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(11)
    old = kernels.set_enabled(True)
    try:
        assert kernels.enabled()
        for trial in range(60):
            sigma = float(rng.choice([0.3, 1.0, 2.7, 4.0, 8.0]))
            g = kernels.gaussian_weights(sigma)
            reach = (len(g) - 1) // 2
            w, h = int(rng.integers(5, 90)), int(rng.integers(5, 90))
            p = rng.random((w, h)) * 10.0 ** rng.integers(-9, 1, (w, h))
            p[rng.random((w, h)) < 0.3] = 0.0
            x, y, v = int(rng.integers(0, w)), int(rng.integers(0, h)), int(rng.integers(0, 5))
            ends = (slice(max(x - v, 0), min(x + v + 1, w)),
                    slice(max(y - v, 0), min(y + v + 1, h)))
            win = (slice(max(x - v - reach, 0), min(x + v + reach + 1, w)),
                   slice(max(y - v - reach, 0), min(y + v + reach + 1, h)))
            last = [0, w, 0, h] if trial % 2 else [0, 0, 0, 0]
            boxes = np.array([last] + [[s[0].start, s[0].stop, s[1].start, s[1].stop]
                                       for s in (ends, win)], dtype=np.int64)
            out = np.full((w, h), -1.0)
            kernels.terminal_window(out, boxes, p, p, None, np.zeros(1, dtype=np.int64), x, y,
                                    np.zeros((0, 2), dtype=np.int64),
                                    np.array([1.0, 0, 0, 1, 1, 1, 0.5, 1.0]), g)
            want = gaussian_filter1d(gaussian_filter1d(p[win], sigma, axis=0, mode="constant"),
                                     sigma, axis=1, mode="constant")
            sub = (slice(ends[0].start - win[0].start, ends[0].stop - win[0].start),
                   slice(ends[1].start - win[1].start, ends[1].stop - win[1].start))
            assert np.array_equal(out[ends], want[sub])
            rest = np.ones((w, h), dtype=bool)
            rest[ends] = False
            assert (np.isnan(out[rest]) if trial % 2 else (out[rest] == -1.0)).all()
    finally:
        kernels.set_enabled(old)


def test_numbas_hypot_is_numpys() -> None:
    """The kernels compare distances made with math.hypot where the numpy paths use
    np.hypot: the same double for every cell offset up to 400."""
    import math

    import numba

    @numba.njit(cache=False)
    def hypots(a: np.ndarray, b: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
        out = np.empty(a.shape[0])
        for i in range(a.shape[0]):
            out[i] = math.hypot(float(a[i]), float(b[i]))
        return out

    a, b = np.meshgrid(np.arange(-400, 401), np.arange(-400, 401), indexing="ij")
    a, b = a.ravel(), b.ravel()
    d = np.hypot(a, b)
    assert np.array_equal(hypots(a, b), d)
    # And its order is that of the integer sums of squares wherever those differ (the
    # kernel's share decides on them there): sorted by the sum, hypot rises strictly
    # from one sum to the next.
    s = a * a + b * b
    order = np.argsort(s, kind="stable")
    s, d = s[order], d[order]
    step = s[1:] != s[:-1]
    assert (d[1:][step] > d[:-1][step]).all()
