"""Motion model: headings, turn limits, borders (Eq. 2-5), footprints."""

from __future__ import annotations

import numpy as np
from core_helpers import make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core import solvers
from mavsearch.core.agent import Agent
from mavsearch.core.grid import UavState, footprint_offsets, in_area, turn_choices


def test_step_eq4_5_by_hand() -> None:
    s = UavState(5, 5, 0)
    assert s.step(0) == UavState(6, 5, 0)
    assert s.step(1) == UavState(6, 6, 1)
    assert s.step(-1) == UavState(6, 4, 7)
    assert UavState(5, 5, 7).step(1) == UavState(6, 5, 0)  # wraps modulo 8
    assert UavState(5, 5, 2).step(2) == UavState(4, 5, 4)


def test_turn_choices_from_turn_limit() -> None:
    assert turn_choices(1).tolist() == [-1, 0, 1]
    assert turn_choices(2).tolist() == [-2, -1, 0, 1, 2]
    sc = make_scenario(vehicles=[{"start": [5, 5], "heading_deg": 0, "max_turn_deg": 90,
                                  "speed_mps": 29.0}])
    a = Agent(0, sc)
    assert a.m == 2
    seen = set()
    for k in range(30):
        a.observe(k, np.array([[a.state.x, a.state.y]]), np.array([False]))
        d = a.decide(k, np.zeros((0, 2), int))
        assert abs(d.u) <= 2 and all(abs(u) <= 2 for u in d.sequence)
        seen.add(d.u)
        a.advance(d)
    assert len(seen) > 1


def test_in_area_borders() -> None:
    x = np.array([-1, 0, 11, 12, 5])
    y = np.array([0, 0, 9, 9, 10])
    assert in_area(x, y, 12, 10).tolist() == [False, True, True, False, False]


def test_footprint_offsets_are_the_square() -> None:
    assert footprint_offsets(0).tolist() == [[0, 0]]
    f = footprint_offsets(2)
    assert len(f) == 25 and {tuple(o) for o in f.tolist()} == {
        (dx, dy) for dx in range(-2, 3) for dy in range(-2, 3)}


@settings(max_examples=25, deadline=None)
@given(x=st.integers(0, 11), y=st.integers(0, 9), h=st.integers(0, 7), seed=st.integers(0, 99))
def test_agents_never_leave_the_area_from_any_start(x: int, y: int, h: int, seed: int) -> None:
    sc = make_scenario(vehicles=[{"start": [x, y], "heading_deg": 45 * h, "speed_mps": 29.0}])
    for policy in ("horizon", "random"):
        a = Agent(0, sc, policy, seed)
        for k in range(25):
            a.observe(k, np.array([[a.state.x, a.state.y]]), np.array([False]))
            d = a.decide(k, np.zeros((0, 2), int))
            a.advance(d)
            assert 0 <= a.state.x < 12 and 0 <= a.state.y < 10


def test_long_horizons_switch_to_de() -> None:
    sc = make_scenario(planner={"horizon": 12},
                       vehicles=[{"start": [5, 5], "heading_deg": 0, "max_turn_deg": 90,
                                  "speed_mps": 29.0}])
    a = Agent(0, sc, "horizon")
    assert a.solver == "de"
    d = a.decide(0, np.zeros((0, 2), int))
    assert len(d.sequence) == 12 and not d.fallback
    assert Agent(0, make_scenario(), "horizon").solver == "exhaustive"


def test_chunked_exhaustive_equals_one_pass(monkeypatch) -> None:
    sc = make_scenario(planner={"horizon": 5}, sensor={"footprint_radius": 1})
    a = Agent(0, sc)
    a.observe(0, np.array([[1, 0]]), np.array([False]))
    whole = a.decide(0, np.array([[3, 2]]))
    monkeypatch.setattr(solvers, "CHUNK_CELLS", 100)
    assert a.decide(0, np.array([[3, 2]])) == whole
