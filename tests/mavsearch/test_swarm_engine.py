"""The one swarm step (mavsearch.swarm.engine) as both drivers run it."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mavsearch.geo import footprint_cells
from mavsearch.scenario import load_scenario
from mavsearch.swarm.engine import Reading, SwarmEngine, make_agents, warm_decisions
from mavsearch.swarm.exchange import EXCHANGES, LocalExchange

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "missions" / "demo.toml"


def _engine() -> SwarmEngine:
    sc = load_scenario(DEMO)
    return SwarmEngine(sc, make_agents(sc, "horizon", 0), LocalExchange(sc.area.cell_m))


def _reading(engine: SwarmEngine, i: int, targets: tuple[tuple[int, int, int], ...] = ()
             ) -> Reading:
    x, y = engine.cells()[i]
    a = engine.scenario.area
    fp = footprint_cells(int(x), int(y), engine.scenario.sensor.footprint_radius,
                         a.width, a.height)
    detected = np.array([any((cx, cy) == (tx, ty) for _, tx, ty in targets) for cx, cy in fp])
    return Reading(fp, detected, targets)


def test_agents_are_told_the_scenario_without_the_truth() -> None:
    sc = load_scenario(REPO / "missions" / "paper-5.4-member-failure.toml")
    agents = make_agents(sc, "horizon", 0)
    assert sc.faults and all(a.scenario.faults == () for a in agents)
    assert all(a.scenario == sc.planner_view() for a in agents)


def test_warming_the_planner_leaves_the_agents_as_they_were() -> None:
    """fly warms the compiled kernels with throwaway decisions on copies: the agents'
    own decisions (random tie-breaks included) are those of agents never warmed."""
    sc = load_scenario(REPO / "missions" / "paper-5.2-moving-targets.toml")
    warmed, fresh = make_agents(sc, "horizon", 0), make_agents(sc, "horizon", 0)
    warm_decisions(warmed)
    for a, b in zip(warmed, fresh, strict=True):
        assert a.rng.bit_generator.state == b.rng.bit_generator.state
        nb = np.zeros((0, 2), dtype=np.int64)
        assert a.decide(0, nb).sequence == b.decide(0, nb).sequence
        assert np.array_equal(a.maps.counts, b.maps.counts)


def test_a_capture_is_the_first_detection_at_the_cell_it_was_seen_in() -> None:
    eng = _engine()
    n = eng.n
    alive = np.ones(n, dtype=bool)
    x, y = (int(v) for v in eng.cells()[1])
    first = eng.step(0, alive, {i: _reading(eng, i, ((0, x, y), (99, x, y)) if i == 1 else ())
                                for i in range(n)})
    assert [(c.target, c.step, c.vehicle, c.x, c.y) for c in first.captures] == \
        [(0, 0, 2, x + 0.5, y + 0.5)]  # id 99 names no target: dropped
    x0, y0 = (int(v) for v in eng.cells()[0])
    later = eng.step(1, alive, {i: _reading(eng, i, ((0, x0, y0),) if i == 0 else ())
                                for i in range(n)})
    assert later.captures == []  # seen again later by vehicle 1: still vehicle 2's at step 0
    (cap,) = eng.record.captures.values()
    assert (cap.step, cap.vehicle, cap.target_class) == (0, 2, eng.scenario.targets[0].target_class)


def test_the_step_decides_every_live_agent_and_records_the_row() -> None:
    eng = _engine()
    alive = np.array([True, False, True])
    out = eng.step(0, alive, {i: _reading(eng, i) for i in (0, 2)})
    assert sorted(out.decisions) == [0, 2]
    rec = eng.record
    assert rec.steps == 1 and rec.alive[0].tolist() == alive.tolist()
    assert sum(rec.modes.get(m, 0) for m in ("autonomous", "interactive")) == 2
    assert rec.exchanges == [out.exchanges] and rec.coverage[0] > 0
    # Dead vehicle 2 neither shared nor was heard.
    assert all(j != 1 for heard in out.heard.values() for j, _ in heard)
    assert 1 not in eng.snaps


def test_exchanges_are_registered_by_name() -> None:
    assert EXCHANGES["local"] is LocalExchange


def test_every_registered_policy_flies_a_step() -> None:
    from mavsearch.core.agent import POLICIES
    from mavsearch.core.policies import POLICIES as TABLE

    assert tuple(TABLE) == POLICIES
    sc = load_scenario(DEMO)
    for policy in POLICIES:
        eng = SwarmEngine(sc, make_agents(sc, policy, 0), LocalExchange(sc.area.cell_m))
        out = eng.step(0, np.ones(eng.n, dtype=bool), {i: _reading(eng, i) for i in range(eng.n)})
        assert len(out.decisions) == eng.n, policy
        assert all(len(d.sequence) == (1 if TABLE[policy].one_step else sc.planner.horizon)
                   for d in out.decisions.values()), policy


def test_every_link_fault_kind_is_one_registry_entry() -> None:
    """A fault kind is its FAULT_KINDS entry: the schema reads it, the emulator's link
    window comes from it, a death is the one without a window."""
    from mavsearch.scenario import FAULT_KINDS, Fault
    from sim_autopilot.faults import fault_window

    for kind, spec in FAULT_KINDS.items():
        fault = Fault(kind, 1, 10.0, 20.0, rate=0.5, latency_ms=200.0, jitter_ms=10.0)
        if spec.window is None:
            assert kind == "vehicle_failure"
            continue
        w = fault_window(fault, 5.0)
        assert (w.start_s, w.end_s) == (15.0, 25.0)
        assert (w.cut, w.loss, w.corrupt, w.latency_s) != (False, 0.0, 0.0, 0.0), kind
