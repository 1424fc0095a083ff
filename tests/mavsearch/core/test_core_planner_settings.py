"""The planner's search choices: the two algorithm settings, overrides, bad values,
and what each choice does to one decision (docs/algorithm.md)."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
from core_helpers import BASE, make_scenario

from mavsearch.core.agent import Agent
from mavsearch.core.grid import UavState, footprint_offsets
from mavsearch.core.objective import HorizonProblem
from mavsearch.core.solvers import exhaustive
from mavsearch.scenario import PLANNER_ALGORITHMS, ScenarioError, load_scenario, parse_scenario

MISSIONS = sorted((Path(__file__).resolve().parents[3] / "missions").glob("*.toml"))


def test_paper_setting_is_the_papers_algorithm() -> None:
    pl = make_scenario(planner={"algorithm": "paper"}).planner
    assert (pl.horizon, pl.span_floors, pl.j4_reach_m, pl.tie_break) == (
        3, (0.0, 0.0, 0.0, 1.0), math.inf, "order")
    assert (pl.target_map, pl.lookahead_weight, pl.share_split) == ("posterior", 0.0, "voronoi")


def test_improved_is_the_default_and_keys_override_it() -> None:
    data = copy.deepcopy(BASE)
    data["planner"] = {"eta": 0.5}
    pl = parse_scenario(data).planner
    assert pl.algorithm == "improved"
    ref = PLANNER_ALGORITHMS["improved"]
    assert pl.horizon == ref["horizon"] and pl.tie_break == ref["tie_break"]
    assert list(pl.span_floors) == ref["span_floors"] and pl.j4_reach_m == ref["j4_reach_m"]
    data["planner"] = {"algorithm": "improved", "horizon": 2, "tie_break": "random",
                       "j4_reach_m": 1e3}
    over = parse_scenario(data).planner
    assert (over.horizon, over.tie_break, over.j4_reach_m) == (2, "random", 1e3)
    assert over.with_algorithm("paper").horizon == 3


@pytest.mark.parametrize(("key", "value", "field"), [
    ("algorithm", "fastest", "planner.algorithm"),
    ("tie_break", "coin", "planner.tie_break"),
    ("span_floors", [0.1, 0.1], "planner.span_floors"),
    ("span_floors", [0.1, -0.1, 0.0, 1.0], "planner.span_floors"),
    ("j4_reach_m", 0.0, "planner.j4_reach_m"),
    ("target_map", "best", "planner.target_map"),
    ("lookahead_weight", -1.0, "planner.lookahead_weight"),
    ("lookahead_cells", 0.0, "planner.lookahead_cells"),
    ("share_split", "hexes", "planner.share_split"),
])
def test_bad_planner_choices_name_the_field(key: str, value: object, field: str) -> None:
    with pytest.raises(ScenarioError) as exc:
        make_scenario(planner={key: value})
    assert exc.value.field == field


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_every_bundled_mission_says_which_algorithm(path: Path) -> None:
    assert 'algorithm = "' in path.read_text(encoding="utf-8")
    assert load_scenario(path).planner.algorithm in PLANNER_ALGORITHMS


def _open_field(**kw: object) -> HorizonProblem:
    p = np.full((12, 10), 0.01)
    psi = np.zeros((12, 10))  # everything around already searched: every sequence ties
    kw.setdefault("weights", (0.3, 0.3, 0.4))
    return HorizonProblem(state=UavState(5, 5, 0), p=p, psi=psi, eta=0.5,
                          offsets=footprint_offsets(0), cell_m=100.0,
                          **kw)  # type: ignore[arg-type]


def test_tie_break_toward_unsearched_cells() -> None:
    # One unsearched cell north-west; the table order would fly straight east.
    frontier = np.hypot(*np.meshgrid(np.arange(12) - 1.0, np.arange(10) - 9.0, indexing="ij"))
    order = exhaustive(_open_field(), 1, 3)
    assert order.sequence == (0, 0, 0)
    toward = exhaustive(_open_field(tie_break="unsearched", frontier=frontier,
                                    rng=np.random.default_rng(0)), 1, 3)
    assert toward.sequence[0] == 1  # turns left, toward (1, 9)


def test_random_tie_break_is_seeded_and_varies() -> None:
    picks = {exhaustive(_open_field(tie_break="random", rng=np.random.default_rng(s)), 1, 3)
             .sequence for s in range(8)}
    same = {exhaustive(_open_field(tie_break="random", rng=np.random.default_rng(3)), 1, 3)
            .sequence for _ in range(3)}
    assert len(picks) > 1 and len(same) == 1


def test_j4_reach_drops_far_neighbours_from_the_objective() -> None:
    nb = np.array([[11, 9]])  # about 0.7 km away
    near = _open_field(neighbours=nb, weights=(0.2, 0.2, 0.2, 0.4))
    far = _open_field(neighbours=nb, weights=(0.2, 0.2, 0.2, 0.4), j4_reach_m=300.0)
    seqs = np.array([[0, 0, 0], [1, 1, 0], [-1, -1, 0]])
    assert np.ptp(near.evaluate(seqs).terms[:, 3]) > 0
    assert (far.evaluate(seqs).terms[:, 3] == 0).all()


def test_a_neighbour_that_decided_first_keeps_its_cell() -> None:
    # Neighbour east-north-east at (7, 6) heading west has planned (6, 5) then (5, 5):
    # the straight move into (6, 5) is the best for the objective but is taken.
    p = np.full((12, 10), 0.01)
    p[6, 5] = 0.9
    pr = HorizonProblem(state=UavState(5, 5, 0), p=p, psi=np.ones((12, 10)), eta=0.5,
                        offsets=footprint_offsets(0), cell_m=100.0, weights=(0.2, 0.2, 0.2, 0.4),
                        neighbours=np.array([[7, 6]]), min_safe_m=50.0,
                        plans=np.array([[[6, 5], [5, 5], [4, 5]]]))
    sol = exhaustive(pr, 1, 3)
    x, y = UavState(5, 5, 0).step(sol.sequence[0]).x, UavState(5, 5, 0).step(sol.sequence[0]).y
    assert (x, y) != (6, 5) and not sol.fallback
    alone = exhaustive(HorizonProblem(state=UavState(5, 5, 0), p=p, psi=np.ones((12, 10)),
                                      eta=0.5, offsets=footprint_offsets(0), cell_m=100.0,
                                      weights=(0.3, 0.3, 0.4)), 1, 3)
    assert alone.sequence[0] == 0  # without the neighbour it would fly straight into (6, 5)


def test_agents_deciding_in_turn_never_share_a_cell() -> None:
    # Two UAVs nose to nose two cells apart: each one's every move is in the other's
    # reach, so the objective cannot decide; the second yields to the first's plan.
    for alg in ("paper", "improved"):
        sc2 = make_scenario(vehicles=[{"start": [4, 5], "heading_deg": 0, "speed_mps": 29.0},
                                      {"start": [6, 5], "heading_deg": 180, "speed_mps": 29.0}],
                            planner={"algorithm": alg})
        a, b = Agent(0, sc2), Agent(1, sc2)
        da = a.decide(0, np.array([[6, 5]]), [None])
        db = b.decide(0, np.array([[4, 5]]), [da.cells])
        assert (da.next_state.x, da.next_state.y) != (db.next_state.x, db.next_state.y)
        assert da.cells[0] == (da.next_state.x, da.next_state.y)
