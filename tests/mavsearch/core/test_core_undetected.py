"""The capture-aware target map (mavsearch/core/undetected.py, docs/algorithm.md)."""

from __future__ import annotations

import numpy as np
from core_helpers import make_scenario

from mavsearch.core.agent import Agent
from mavsearch.core.maps import bayes_update
from mavsearch.core.undetected import PARTICLES, UndetectedMass


def _static(pd: float = 0.9) -> UndetectedMass:
    sc = make_scenario(sensor={"pd": pd},
                       targets=[{"class": 2, "start": [6.5, 5.5], "sigma0_m": 150.0,
                                 "sigma_e_m": 0.0}])
    return UndetectedMass(sc, np.random.default_rng(1))


def test_a_look_takes_1_minus_pd_of_the_mass_whatever_the_sensor_said() -> None:
    um = _static(pd=0.9)
    before = um.p()
    assert np.isclose(before.sum(), 1.0, atol=0.05)  # one target, nearly all inside
    um.observe(0.0, np.array([[6, 5]]))
    after = um.p()
    assert np.isclose(after[6, 5], 0.1 * before[6, 5])
    untouched = np.ones(before.shape, dtype=bool)
    untouched[6, 5] = False
    assert np.allclose(after[untouched], before[untouched])


def test_the_hypotheses_carry_the_miss_along_the_known_track() -> None:
    # Class 4 at 10 m/s heading east on 100 m cells: one cell per 10 s.
    sc = make_scenario(targets=[{"class": 4, "start": [2.5, 5.5], "speed_mps": 10.0,
                                 "heading_deg": 0, "sigma0_m": 20.0, "sigma_e_m": 0.0}])
    um = UndetectedMass(sc, np.random.default_rng(2))
    assert um.p()[2, 5] > 0.9
    um.observe(0.0, np.array([[2, 5]]))
    um.advance_to(30.0)
    p = um.p()
    # Three cells on, the target is where its hypotheses went, still 1 - pd undetected.
    assert p[5, 5] == p.max()
    # (the few hypotheses that began outside the cell looked at were not missed)
    assert 0.1 - 2.0 / PARTICLES < p.sum() < 0.15
    assert p[2, 5] == 0.0


def test_the_agent_seeks_undetected_targets_a_detection_does_not_pull_back() -> None:
    sc = make_scenario(planner={"algorithm": "improved", "target_map": "undetected"},
                       targets=[{"class": 2, "start": [6.5, 5.5], "sigma0_m": 150.0,
                                 "sigma_e_m": 0.0}])
    paper = Agent(0, make_scenario(targets=[{"class": 2, "start": [6.5, 5.5],
                                             "sigma0_m": 150.0, "sigma_e_m": 0.0}]))
    ours = Agent(0, sc)
    cell = np.array([[6, 5]])
    p0, u0 = paper._target_map(0)[6, 5], ours._target_map(0)[6, 5]
    assert np.isclose(p0, u0, rtol=0.2)  # before any look: both are the prior
    for a in (paper, ours):
        a.observe(0, cell, np.array([True]))
    assert paper._target_map(0)[6, 5] > 5 * p0  # the posterior: a detection raises p
    assert np.isclose(ours._target_map(0)[6, 5], 0.1 * u0)  # found, no longer sought


def test_a_neighbours_looks_arrive_with_its_counts() -> None:
    sc = make_scenario(planner={"algorithm": "improved", "target_map": "undetected"},
                       targets=[{"class": 2, "start": [6.5, 5.5], "sigma0_m": 150.0,
                                 "sigma_e_m": 0.0}])
    a, b = Agent(0, sc), Agent(1, sc)
    before = a._target_map(0)[6, 5]
    b.observe(0, np.array([[6, 5]]), np.array([False]))
    a.fuse(b.share())
    assert np.isclose(a._target_map(0)[6, 5], 0.1 * before)
    a.fuse(b.share())  # heard twice: counted once
    assert np.isclose(a._target_map(0)[6, 5], 0.1 * before)


def _class2(target_map: str) -> object:
    return make_scenario(planner={"algorithm": "improved", "target_map": target_map},
                         targets=[{"class": 2, "start": [6.5, 5.5], "sigma0_m": 150.0,
                                   "sigma_e_m": 0.0}])


def test_misses_counts_a_detection_as_a_miss_and_keeps_the_papers_p() -> None:
    sc = _class2("misses")
    a = Agent(0, sc)
    pd, pf = sc.sensor.pd, sc.sensor.pf
    p0 = a._target_map(0)[6, 5]
    assert np.isclose(p0, a.p_map(0)[6, 5])  # before any look: both are the prior
    a.observe(0, np.array([[6, 5]]), np.array([True]))
    # J1/J3's map: the miss update (Eq. 22) whatever the sensor said ...
    assert np.isclose(a._target_map(0)[6, 5], bayes_update(p0, False, pd, pf))
    # ... while the Bayesian map the UAV keeps and shows took the detection.
    assert np.isclose(a.p_map(0)[6, 5], bayes_update(p0, True, pd, pf))


def test_misses_takes_no_evidence_from_neighbours() -> None:
    # A neighbour's look lowers psi (its counts are fused, Eq. 25), not the map J1 reads.
    sc = _class2("misses")
    a, b = Agent(0, sc), Agent(1, sc)
    before = a._target_map(0)[6, 5]
    b.observe(0, np.array([[6, 5]]), np.array([False]))
    a.fuse(b.share())
    assert a.psi_map()[6, 5] == sc.planner.eta
    assert a._target_map(0)[6, 5] == before
