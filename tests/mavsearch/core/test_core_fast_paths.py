"""The planner's fast paths give the very same numbers as the plain whole-map numpy ones.

The fast paths (docs/performance.md, "At scale"): the Bayesian update and decay touch
only the cells seen, decide() computes p and psi only where the horizon can look, and
the 'unsearched' tie-break computes distances only at the tied cells.  The references
here are the whole-map computations they replace, written as they were; results must
be equal bit for bit (np.array_equal, not approx), and so must whole simulate runs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from core_helpers import assert_same_run, make_scenario, wide_evidence_scenario
from scipy.special import erf

from mavsearch.core import kernels
from mavsearch.core.agent import Agent
from mavsearch.core.grid import UavState
from mavsearch.core.maps import COUNT_MAX, LLR_MAX, BeliefMaps
from mavsearch.core.priors import ERF_SATURATED, PriorModel, ring_headings
from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate
from mavsearch.swarm import engine


class DenseMaps(BeliefMaps):
    """The whole-map update and decay (the reference for BeliefMaps' sparse ones)."""

    def decay_to(self, t_s: float) -> None:
        dt = t_s - self.t_s
        if dt <= 0:
            return
        factor = self._decay_factor(dt)
        if factor != 1.0:
            self.llr *= factor
        self.t_s = t_s

    def observe(self, t_s: float, cells: np.ndarray, detected: np.ndarray) -> None:
        self.decay_to(t_s)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        det = np.asarray(detected, dtype=bool).reshape(-1)
        if len(cells) == 0:
            return
        w, h = self.shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        cells, det = cells[ok], det[ok]
        flat = cells[:, 0] * h + cells[:, 1]
        n = np.bincount(flat, minlength=w * h).reshape(self.shape)
        self.counts = np.minimum(self.counts.astype(np.int64) + n, COUNT_MAX).astype(np.uint16)
        gain = np.where(det, self.log_hit, self.log_miss)
        np.add.at(self.llr.reshape(-1), flat, gain)
        np.clip(self.llr, -LLR_MAX, LLR_MAX, out=self.llr)


class ReferenceAgent(Agent):
    """An agent on the whole-map paths: dense maps, full p and psi, the full frontier map."""

    made = 0  # how many were made (so a test knows the reference path really ran)

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.maps = DenseMaps.for_scenario(self.scenario)
        if self.seek is not None:  # target_map "misses": its evidence on the dense path too
            self.seek = DenseMaps.for_scenario(self.scenario)
        ReferenceAgent.made += 1

    def _horizon_maps(self, step: int, full: bool = False,
                      extra: int = 0) -> tuple[np.ndarray, np.ndarray]:
        return self._target_map(step), self.psi_map()

    def _terminal(self, p: np.ndarray, psi: np.ndarray, weights: tuple[float, ...],
                  windowed: bool = False) -> np.ndarray:
        return super()._terminal(p, psi, weights, False)  # the whole map's Gaussian

    def _frontier_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray | None:
        full = self._frontier()
        return None if full is None else full[xs, ys]


def _same_maps(a: BeliefMaps, b: BeliefMaps) -> None:
    assert np.array_equal(a.counts, b.counts)
    assert np.array_equal(a.llr, b.llr)
    assert a.t_s == b.t_s


@pytest.mark.parametrize("tau", [math.inf, 37.0])
def test_sparse_update_and_decay_equal_the_dense_ones(tau: float) -> None:
    rng = np.random.default_rng(7)
    w, h = 23, 17
    fast = BeliefMaps(w, h, eta=0.4, pd=0.85, pf=0.1, tau_s=tau)
    slow = DenseMaps(w, h, eta=0.4, pd=0.85, pf=0.1, tau_s=tau)
    for k in range(120):
        t = 5.0 * k
        # Some cells twice, some outside the grid, sometimes none at all.
        cells = rng.integers(-2, max(w, h) + 2, size=(int(rng.integers(0, 12)), 2))
        det = rng.random(len(cells)) < 0.3
        fast.observe(t, cells, det)
        slow.observe(t, cells, det)
        _same_maps(fast, slow)
        assert np.array_equal(fast.psi_window(slice(3, 9), slice(0, 5)),
                              slow.psi()[3:9, 0:5])
        prior = rng.random((w, h))
        for later in (t, t + 12.5):
            assert np.array_equal(fast.p_window(prior, later, slice(0, 7), slice(10, 17)),
                                  slow.p(prior, later)[0:7, 10:17])
        if k % 17 == 5:  # a neighbour's counts, and evidence beyond LLR_MAX now and then
            counts = rng.integers(0, 4, size=(w, h)).astype(np.uint16)
            llr = rng.normal(0.0, 30.0 if k % 2 else 90.0, size=(w, h))
            fast.fuse(counts, llr, t - 3.0)
            slow.fuse(counts, llr, t - 3.0)
            _same_maps(fast, slow)


@pytest.mark.parametrize("target_map", ["posterior", "misses"])
def test_the_window_maps_are_the_full_maps_where_the_horizon_looks(target_map: str) -> None:
    sc = make_scenario(sensor={"footprint_radius": 1},
                       planner={"algorithm": "improved", "target_map": target_map})
    a = Agent(0, sc)
    rng = np.random.default_rng(3)
    for k in range(30):
        cells = rng.integers(0, 10, size=(6, 2))
        a.observe(k, cells, rng.random(6) < 0.2)
        a.state = UavState(int(rng.integers(0, 12)), int(rng.integers(0, 10)), 0)
        p, psi = a._horizon_maps(k)
        look = ~np.isnan(p)
        reach = a.q + sc.sensor.footprint_radius
        gx, gy = np.meshgrid(np.arange(12), np.arange(10), indexing="ij")
        near = np.maximum(abs(gx - a.state.x), abs(gy - a.state.y)) <= reach
        assert np.array_equal(look, near) and np.array_equal(~np.isnan(psi), near)
        assert np.array_equal(p[near], a._target_map(k)[near])  # the map J1 and J3 read
        assert np.array_equal(psi[near], a.psi_map()[near])


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("split", ["voronoi", "tiles", "tiles-solo"])
@pytest.mark.parametrize("shape", [(40, 30), (150, 110)])
def test_the_look_ahead_in_its_window_is_the_whole_maps_one(shape: tuple[int, int],
                                                             split: str, compiled: bool) -> None:
    """The look-ahead's value where a sequence can end, from p and psi on the window
    widened by the Gaussian's reach (the compiled kernel or numpy's passes), against the
    whole maps' (near the border, in the middle of a grid wider than the reach,
    neighbours heard or not), decision after decision in the agent's buffer."""
    if compiled:
        pytest.importorskip("numba")
    old = kernels.set_enabled(compiled)
    try:
        _look_ahead_in_window(shape, split)
    finally:
        kernels.set_enabled(old)


def _look_ahead_in_window(shape: tuple[int, int], split: str) -> None:
    w, h = shape
    sc = make_scenario(area={"width": w, "height": h},
                       vehicles=[{"start": [i, 0], "heading_deg": 90, "speed_mps": 29.0}
                                 for i in range(4)],
                       planner={"algorithm": "improved", "share_split": split,
                                "lookahead_weight": 1.0, "lookahead_cells": 6.0})
    a = Agent(0, sc)
    rng = np.random.default_rng(w + len(split))
    for k in range(24):
        cells = rng.integers(0, min(w, h), size=(40, 2))
        a.observe(k, cells, rng.random(40) < 0.3)
        a.state = UavState(int(rng.integers(0, w)), int(rng.integers(0, h)), 0)
        a._last_seen = ({} if k % 3 == 0 else
                        {i: (k, (int(rng.integers(0, w)), int(rng.integers(0, h))))
                         for i in range(1, 3)})
        weights = tuple(sc.planner.autonomous_weights)
        p, psi = a._horizon_maps(k, extra=a._lookahead_reach())
        got = a._terminal(p, psi, weights, True)
        want = a._terminal(a._target_map(k), a.psi_map(), weights, False)
        v = a.q + sc.sensor.footprint_radius
        gx, gy = np.meshgrid(np.arange(w), np.arange(h), indexing="ij")
        near = np.maximum(abs(gx - a.state.x), abs(gy - a.state.y)) <= v
        assert np.array_equal(~np.isnan(got), near)
        assert np.array_equal(got[near], want[near])


@pytest.mark.parametrize("split", ["voronoi", "tiles", "tiles-solo"])
@pytest.mark.parametrize("shape", [(40, 30), (120, 90), (64, 9)])
def test_frontier_at_cells_equals_the_frontier_map(shape: tuple[int, int], split: str) -> None:
    w, h = shape
    sc = make_scenario(area={"width": w, "height": h},
                       vehicles=[{"start": [i, 0], "heading_deg": 90, "speed_mps": 29.0}
                                 for i in range(4)], planner={"share_split": split})
    a = Agent(0, sc)
    rng = np.random.default_rng(w)
    for trial in range(40):
        seen = [0.02, 0.5, 0.97, 0.999, 1.0][trial % 5]
        a.maps.counts = (rng.random((w, h)) < seen).astype(np.uint16)
        a.state = UavState(int(rng.integers(0, w)), int(rng.integers(0, h)), 0)
        a.step = 100
        a._last_seen = {i: (int(rng.integers(30, 101)),
                            (int(rng.integers(0, w)), int(rng.integers(0, h))))
                        for i in range(1, int(rng.integers(1, 4)))}
        if trial % 3 == 0:  # nobody heard: the whole area, or this UAV's tile only
            a._last_seen = {}
        xs = np.clip(a.state.x + rng.integers(-3, 4, 20), 0, w - 1)
        ys = np.clip(a.state.y + rng.integers(-3, 4, 20), 0, h - 1)
        full = a._frontier()
        got = a._frontier_at(xs, ys)
        if full is None:
            assert got is None
        else:
            assert got is not None and np.array_equal(full[xs, ys], got)


def test_erf_is_exactly_one_beyond_where_the_prior_stops_evaluating_it() -> None:
    z = np.concatenate([np.linspace(ERF_SATURATED, 60.0, 200_001), [1e10, np.inf]])
    assert (erf(z) == 1.0).all() and (erf(-z) == -1.0).all()


def _reference_mass(pm: PriorModel, j: int, t_s: float) -> np.ndarray:
    """PriorModel.target_mass as it was: erf at every edge, one matrix product, / k."""
    tgt, area = pm.targets[j], pm.area
    if tgt.target_class == 1:
        return np.full(pm.shape, 1.0 / (area.width * area.height))
    c = area.cell_m
    x0 = np.array([tgt.start[0] * c, tgt.start[1] * c])
    sigma = math.sqrt(tgt.sigma0_m**2 + tgt.sigma_e_m**2 * max(t_s, 0.0))
    r = tgt.speed_mps * max(t_s, 0.0)
    if tgt.target_class == 2 or r == 0.0:
        centres = x0[None, :]
    elif tgt.target_class == 4:
        th = math.radians(tgt.heading_deg or 0.0)
        centres = (x0 + r * np.array([math.cos(th), math.sin(th)]))[None, :]
    else:
        k = ring_headings(r, sigma, c)
        ring = (np.arange(k) + 0.5) * (2.0 * math.pi / k)
        centres = x0[None, :] + r * np.stack([np.cos(ring), np.sin(ring)], axis=1)

    def axis(edges: np.ndarray, mu: np.ndarray) -> np.ndarray:
        return 0.5 * np.diff(erf((edges[None, :] - mu[:, None]) / (sigma * math.sqrt(2.0))),
                             axis=1)

    mx = axis(np.arange(area.width + 1, dtype=float) * c, centres[:, 0])
    my = axis(np.arange(area.height + 1, dtype=float) * c, centres[:, 1])
    return (mx.T @ my) / len(centres)


@pytest.mark.parametrize("name", ["paper-5.2-moving-targets", "paper-5.3-comm-dynamics",
                                  "bench-hard-6uav-30targets", "demo"])
def test_the_prior_is_the_product_over_every_target(name: str) -> None:
    """Masked erf, the one-component product without BLAS and the cached class-1 factors
    give the very maps of the plain computation, at every step of the mission."""
    sc = load_scenario(name)
    pm = PriorModel(sc.area, sc.targets)
    for t in np.arange(0, sc.steps, 7) * sc.step_s:
        ref = np.stack([_reference_mass(pm, j, t) for j in range(len(sc.targets))])
        assert np.array_equal(pm.masses(t), ref)
        m = np.clip(ref, 0.0, 1.0)
        assert np.array_equal(pm.existence(t), 1.0 - np.prod(1.0 - m, axis=0))


def _runs() -> list[tuple[str, object, int, str]]:
    demo = load_scenario("demo")
    paper = load_scenario("paper-5.2-moving-targets")
    wide = wide_evidence_scenario(40)
    return [("demo", demo, 0, "horizon"), ("demo", demo, 1, "horizon"),
            ("demo", demo, 2, "greedy"), ("demo-40", dataclasses.replace(demo, steps=40), 0, "de"),
            ("paper-5.2", dataclasses.replace(paper, steps=80), 1, "horizon"),
            ("evidence+r1", wide, 0, "horizon"), ("evidence+r1", wide, 2, "horizon")]


@pytest.mark.parametrize("name,scenario,seed,policy", _runs(),
                         ids=[f"{n}-{s}-{p}" for n, _, s, p in _runs()])
def test_whole_runs_equal_the_whole_map_paths(monkeypatch: pytest.MonkeyPatch, name: str,
                                              scenario: object, seed: int,
                                              policy: str) -> None:
    fast = simulate(scenario, seed, policy)  # type: ignore[arg-type]
    made = ReferenceAgent.made
    monkeypatch.setattr(engine, "Agent", ReferenceAgent)  # the one place agents are made
    slow = simulate(scenario, seed, policy)  # type: ignore[arg-type]
    assert ReferenceAgent.made - made == len(scenario.vehicles)  # type: ignore[attr-defined]
    assert_same_run(fast, slow)
