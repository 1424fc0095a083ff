"""Evidence, Bayesian update, decay, uncertainty and fusion (SPEC §1, Eq. 22-25)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from core_helpers import make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core.maps import BeliefMaps, bayes_update, evidence_tau, fuse_evidence, posterior
from mavsearch.core.priors import prior_model


def maps(tau: float = math.inf, eta: float = 0.5) -> BeliefMaps:
    return BeliefMaps(4, 3, eta=eta, pd=0.9, pf=0.05, tau_s=tau)


def test_bayes_update_by_hand() -> None:
    # p = 0.2: hit 0.9*0.2 / (0.9*0.2 + 0.05*0.8) = 0.18/0.22; miss 0.02/(0.02+0.76).
    assert bayes_update(0.2, True, 0.9, 0.05) == pytest.approx(0.18 / 0.22)
    assert bayes_update(0.2, False, 0.9, 0.05) == pytest.approx(0.02 / 0.78)


def test_maps_update_matches_the_formulas_both_ways() -> None:
    b = maps()
    prior = np.full((4, 3), 0.2)
    b.observe(0.0, np.array([[1, 2], [3, 0]]), np.array([True, False]))
    p = b.p(prior, 0.0)
    assert p[1, 2] == pytest.approx(0.18 / 0.22)
    assert p[3, 0] == pytest.approx(0.02 / 0.78)
    assert p[0, 0] == pytest.approx(0.2)


@settings(max_examples=50, deadline=None)
@given(p0=st.floats(0.001, 0.999), outcomes=st.lists(st.booleans(), min_size=1, max_size=6))
def test_sequential_updates_compose_in_any_order(p0: float, outcomes: list[bool]) -> None:
    expect = p0
    for d in outcomes:
        expect = float(bayes_update(expect, d, 0.9, 0.05))
    b = maps()
    # All at once, in reverse order, in one step: the evidence adds up the same.
    cells = np.array([[2, 1]] * len(outcomes))
    b.observe(0.0, cells, np.array(outcomes[::-1]))
    assert b.p(np.full((4, 3), p0), 0.0)[2, 1] == pytest.approx(expect, rel=1e-9, abs=1e-12)


def test_no_evidence_is_the_prior_including_border_loss() -> None:
    sc = make_scenario(targets=[{"class": 2, "start": [0.0, 0.0], "sigma0_m": 100.0}])
    prior = prior_model(sc).existence(50.0)
    b = BeliefMaps.for_scenario(sc)
    np.testing.assert_allclose(b.p(prior, 50.0), prior, rtol=1e-12, atol=1e-15)
    assert b.p(prior, 50.0).sum() == pytest.approx(prior.sum())
    assert prior.sum() < 0.26  # a quarter of the Gaussian is gone (corner)


def test_decay_toward_prior() -> None:
    b = maps(tau=100.0)
    prior = np.full((4, 3), 0.3)
    b.observe(0.0, np.array([[0, 0]]), np.array([False]))
    l0 = b.llr[0, 0]
    assert l0 == pytest.approx(math.log(0.1 / 0.95))
    lost = prior.sum() - b.p(prior, 0.0).sum()
    assert lost > 0  # a miss removes probability mass ...
    b.decay_to(100.0)
    assert b.llr[0, 0] == pytest.approx(l0 * math.exp(-1.0))
    # ... which comes back as the evidence goes stale.
    assert prior.sum() - b.p(prior, 100.0).sum() < lost
    np.testing.assert_allclose(b.p(prior, 1e5), prior, atol=1e-12)
    assert b.t_s == 100.0  # looking ahead does not age the evidence
    # Time does not run backwards.
    b.decay_to(50.0)
    assert b.t_s == 100.0 and b.llr[0, 0] == pytest.approx(l0 * math.exp(-1.0))


def test_evidence_tau_from_the_fastest_target() -> None:
    sc = make_scenario()  # class 4 at 1 m/s, class 2 with sigma_e 2 m / sqrt(s), step 5 s
    assert evidence_tau(sc) == pytest.approx(100.0 / 1.0)
    fast = make_scenario(targets=[{"class": 2, "start": [1.0, 1.0], "sigma_e_m": 20.0}])
    assert evidence_tau(fast) == pytest.approx(100.0 / (20.0 / math.sqrt(5.0)))
    static = make_scenario(targets=[{"class": 2, "start": [1.0, 1.0]}])
    assert evidence_tau(static) == math.inf
    # A class-1 target's speed is the world's secret: the prior knows nothing of it.
    unknown = make_scenario(targets=[
        {"class": 1, "start": [1.0, 1.0], "speed_mps": 50.0, "heading_deg": 0.0},
        {"class": 3, "start": [1.0, 1.0], "speed_mps": 2.0},
    ])
    assert evidence_tau(unknown) == pytest.approx(100.0 / 2.0)


def test_psi_eq23_n_observations_in_one_step() -> None:
    b = maps(eta=0.5)
    b.observe(0.0, np.array([[1, 1], [1, 1], [2, 2]]), np.zeros(3, bool))
    psi = b.psi()
    assert psi[1, 1] == 0.25 and psi[2, 2] == 0.5 and psi[0, 0] == 1.0
    b.observe(5.0, np.array([[1, 1]]), np.array([True]))
    assert b.psi()[1, 1] == 0.125


def test_observations_outside_the_grid_are_ignored() -> None:
    b = maps()
    b.observe(0.0, np.array([[-1, 0], [4, 0], [0, 3]]), np.array([True, True, True]))
    assert b.counts.sum() == 0 and not b.llr.any()


def test_fusion_is_min_psi_and_evidence_only_when_asked() -> None:
    a, b = maps(), maps()
    a.observe(0.0, np.array([[0, 0], [0, 0], [1, 1]]), np.array([False, False, True]))
    b.observe(0.0, np.array([[0, 0], [2, 2]]), np.array([False, False]))
    psi_a, psi_b = a.psi(), b.psi()
    ab = maps()
    ab.fuse(a.counts, None, 0.0)
    ab.fuse(b.counts, None, 0.0)
    np.testing.assert_array_equal(ab.psi(), np.minimum(psi_a, psi_b))
    assert not ab.llr.any()  # the paper: no evidence exchanged
    a.fuse(b.counts, b.llr, 0.0)
    assert a.llr[2, 2] == pytest.approx(math.log(0.1 / 0.95))  # b's miss now lowers a's p
    assert a.llr[0, 0] == pytest.approx(2 * math.log(0.1 / 0.95))  # a's stronger evidence kept


def test_fusion_brings_stale_evidence_to_the_same_time() -> None:
    a, b = maps(tau=10.0), maps(tau=10.0)
    b.observe(0.0, np.array([[3, 2]]), np.array([True]))
    a.decay_to(10.0)
    a.fuse(b.counts, b.llr, 0.0)
    assert a.llr[3, 2] == pytest.approx(math.log(0.9 / 0.05) * math.exp(-1.0))


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=6, max_size=6),
       st.lists(st.floats(-20, 20), min_size=6, max_size=6))
def test_evidence_fusion_commutative_idempotent(a: list[float], b: list[float]) -> None:
    x, y = np.array(a), np.array(b)
    np.testing.assert_array_equal(fuse_evidence(x, y), fuse_evidence(y, x))
    np.testing.assert_array_equal(fuse_evidence(x, x), x)
    f = fuse_evidence(x, y)
    np.testing.assert_array_equal(fuse_evidence(f, y), f)


def test_posterior_keeps_certain_priors() -> None:
    prior = np.array([0.0, 1.0, 0.5])
    out = posterior(prior, np.array([5.0, -5.0, 0.0]))
    assert out[0] == 0.0 and out[1] == 1.0 and out[2] == pytest.approx(0.5)


def test_extreme_sensor_stays_finite() -> None:
    b = BeliefMaps(2, 2, eta=0.5, pd=1.0, pf=0.0, tau_s=math.inf)
    b.observe(0.0, np.array([[0, 0], [0, 0], [1, 1]]), np.array([True, False, False]))
    assert np.isfinite(b.llr).all()
    p = b.p(np.full((2, 2), 0.5), 0.0)
    assert np.isfinite(p).all() and p[1, 1] < 1e-9
