"""The Agent API of docs/architecture.md: determinism, isolation, sharing, legality."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core import policies
from mavsearch.core.agent import POLICIES, Agent, Decision, SharedState, SharedStateError
from mavsearch.core.comm import comm_matrix
from mavsearch.scenario import Scenario

Log = list[list[Decision]]


def run(sc: Scenario, policy: str, seed: int, steps: int,
        detect: frozenset[tuple[int, int, int]] = frozenset()) -> tuple[list[Agent], Log]:
    """The synchronous step of docs/architecture.md, with a scripted sensor."""
    agents = [Agent(i, sc, policy, seed) for i in range(len(sc.vehicles))]
    log: list[list[Decision]] = []
    for k in range(steps):
        cells = np.array([[a.state.x, a.state.y] for a in agents])
        for a in agents:
            c = np.array([[a.state.x, a.state.y]])
            a.observe(k, c, np.array([(k, a.state.x, a.state.y) in detect]))
        link = comm_matrix(cells, sc.range_at(k * sc.step_s), sc.area.cell_m)
        snaps = [a.share() for a in agents]
        for i, a in enumerate(agents):
            for j in np.flatnonzero(link[i]):
                a.fuse(snaps[j])
        ds = [a.decide(k, cells[link[i]]) for i, a in enumerate(agents)]
        for a, d in zip(agents, ds, strict=True):
            a.advance(d)
        log.append(ds)
    return agents, log


@pytest.mark.parametrize("policy", POLICIES)
def test_every_policy_flies_legal_moves_deterministically(policy: str) -> None:
    sc = make_scenario()
    agents, log = run(sc, policy, seed=4, steps=40)
    _, again = run(sc, policy, seed=4, steps=40)
    assert log == again
    for k, ds in enumerate(log):
        for d in ds:
            # Beyond the turn limit only to keep the safe distance (docs/algorithm.md).
            assert (abs(d.u) <= 1 or (d.evasive and d.fallback)) and d.u == d.sequence[0]
            assert 0 <= d.next_state.x < 12 and 0 <= d.next_state.y < 10
            # Only a neighbour too close leaves no legal move; alone, viability
            # always leaves one.
            assert not d.fallback or d.mode == "interactive", (policy, k, d)
            assert len(d.sequence) == (3 if policy in ("horizon", "de") else 1)
        # UAVs that hear each other never step into one cell.
        a, b = ds[0].next_state, ds[1].next_state
        assert (a.x, a.y) != (b.x, b.y) or ds[0].mode == "autonomous"
    assert agents[0].psi_map().shape == (12, 10)


def test_a_policy_is_one_registry_entry(monkeypatch: pytest.MonkeyPatch) -> None:
    """A new policy is one entry of core/policies.POLICIES: the agent takes it, and its
    entry alone says whether it plans one move and enumerates every sequence."""
    monkeypatch.setitem(policies.POLICIES, "exact-one-move", policies.Policy(
        one_step=True, needs_maps=True, solve=policies.POLICIES["greedy"].solve,
        exhaustive=True))
    sc = make_scenario()
    new, greedy = Agent(0, sc, "exact-one-move"), Agent(0, sc, "greedy")
    assert (new.q, new.solver) == (1, "exhaustive")
    _, log_new = run(sc, "exact-one-move", 3, 6)
    _, log_greedy = run(sc, "greedy", 3, 6)
    assert [[d.u for d in ds] for ds in log_new] == [[d.u for d in ds] for ds in log_greedy]
    assert greedy.solver == "exhaustive"


def test_random_policy_depends_on_seed() -> None:
    sc = make_scenario()
    _, a = run(sc, "random", seed=1, steps=30)
    _, b = run(sc, "random", seed=2, steps=30)
    assert [d.u for ds in a for d in ds] != [d.u for ds in b for d in ds]


def test_agents_that_never_meet_share_nothing() -> None:
    # 30 cells apart with R = 0: they cannot meet within 14 steps.
    sc = make_scenario(area={"width": 31}, radio={"schedule": [{"t_s": 0.0, "range_m": 0.0}]},
                       planner={"share_evidence": True},
                       vehicles=[{"start": [0, 4], "heading_deg": 0, "speed_mps": 29.0},
                                 {"start": [30, 5], "heading_deg": 180, "speed_mps": 29.0}])
    agents, log = run(sc, "horizon", seed=0, steps=14)
    for a in agents:
        assert a.fusions == 0
        # Its counts and evidence are exactly its own track.
        own = track_counts(a, log)
        np.testing.assert_array_equal(a.maps.counts, own)
        assert ((a.maps.llr != 0) == (own > 0)).all()
    assert all(d.mode == "autonomous" for ds in log for d in ds)


def test_agents_in_range_fuse_and_decide_interactively() -> None:
    sc = make_scenario(radio={"schedule": [{"t_s": 0.0, "range_m": 1e6}]})
    agents, log = run(sc, "horizon", seed=0, steps=10)
    assert all(a.fusions == 10 for a in agents)
    assert all(d.mode == "interactive" for ds in log for d in ds)
    # After fusing, both know both tracks: psi is the element-wise minimum.
    np.testing.assert_array_equal(agents[0].psi_map(), agents[1].psi_map())


def test_evidence_is_fused_only_when_switched_on() -> None:
    far = {"schedule": [{"t_s": 0.0, "range_m": 1e6}]}
    off, log_off = run(make_scenario(radio=far), "horizon", 0, 6)
    on, log_on = run(make_scenario(radio=far, planner={"share_evidence": True}), "horizon", 0, 6)
    # Without evidence sharing an agent's evidence covers exactly its own cells
    # (though its psi knows the other's track); with it, both tracks.
    mine, theirs = track_counts(off[0], log_off), track_counts(off[1], log_off)
    assert ((off[0].maps.llr != 0) == (mine > 0)).all()
    np.testing.assert_array_equal(off[0].maps.counts, np.maximum(mine, theirs))
    both = (track_counts(on[0], log_on) + track_counts(on[1], log_on)) > 0
    assert ((on[0].maps.llr != 0) == both).all()
    assert off[0].share().llr is None and on[0].share().llr is not None


def track_counts(agent: Agent, log: list[list[Decision]]) -> np.ndarray:
    """How often the agent itself observed each cell: its start and every cell it flew
    to, except the last move (made after the last observation)."""
    own = np.zeros(agent.maps.shape, int)
    own[agent.scenario.vehicles[agent.index].start] += 1
    for ds in log[:-1]:
        s = ds[agent.index].next_state
        own[s.x, s.y] += 1
    return own


def test_detection_raises_own_p_and_is_predicted_forward() -> None:
    sc = make_scenario()
    a = Agent(0, sc)
    before = a.p_map(0)[1, 0]
    a.observe(0, np.array([[1, 0]]), np.array([True]))
    assert a.p_map(0)[1, 0] > before
    # Later the evidence has decayed toward the prior (tau = 100 s here).
    assert a.p_map(100)[1, 0] - a.priors.existence(500.0)[1, 0] < a.p_map(0)[1, 0] - before


def test_neighbour_in_the_next_cell_is_avoided() -> None:
    sc = make_scenario()
    a = Agent(0, sc)  # (1, 0) heading north
    a.observe(0, np.array([[1, 0]]), np.array([False]))
    d = a.decide(0, np.array([[1, 1]]))
    assert (d.next_state.x, d.next_state.y) != (1, 1)
    assert d.mode == "interactive"


def test_shared_state_round_trip() -> None:
    sc = make_scenario(planner={"share_evidence": True})
    agents, _ = run(sc, "horizon", 0, 5, detect=frozenset({(2, 1, 2)}))
    snap = agents[0].share()
    data = snap.to_bytes()
    back = SharedState.from_bytes(data)
    assert (back.index, back.step, back.cell) == (snap.index, snap.step, snap.cell)
    np.testing.assert_array_equal(back.counts, snap.counts)
    np.testing.assert_array_equal(back.llr, snap.llr)
    assert len(data) < 400  # 12 x 10 maps, compressed
    b = Agent(1, sc)
    b.fuse(back)
    assert b.fusions == 1 and (b.maps.counts >= snap.counts).all()
    b.fuse(agents[1].share())  # its own index: ignored
    assert b.fusions == 1


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=200))
def test_garbage_bytes_raise_shared_state_error(data: bytes) -> None:
    with pytest.raises(SharedStateError):
        SharedState.from_bytes(data)


def test_corrupted_shared_state_is_rejected() -> None:
    data = bytearray(Agent(0, make_scenario()).share().to_bytes())
    for cut in (len(data) - 1, 10):
        with pytest.raises(SharedStateError):
            SharedState.from_bytes(bytes(data[:cut]))
    data[-3] ^= 0xFF
    with pytest.raises(SharedStateError):
        SharedState.from_bytes(bytes(data))


def test_bad_arguments() -> None:
    with pytest.raises(ValueError, match="policy"):
        Agent(0, make_scenario(), policy="zigzag")
    with pytest.raises(ValueError, match="index"):
        Agent(5, make_scenario())


def test_tiny_grid_without_viable_states_still_flies() -> None:
    sc = make_scenario(area={"width": 4, "height": 3},
                       vehicles=[{"start": [0, 1], "heading_deg": 0, "speed_mps": 29.0}],
                       targets=[])
    _, log = run(sc, "horizon", 0, 20)
    assert all(0 <= d.next_state.x < 4 and 0 <= d.next_state.y < 3 for ds in log for d in ds)
