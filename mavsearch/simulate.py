"""The headless driver: planner agents against the world model, in-process.

Runs the synchronous step of ``docs/architecture.md`` for k = 0..steps-1 on
the one swarm engine that ``fly`` runs too (:mod:`mavsearch.swarm.engine`):
here the world (:mod:`mavsearch.world`) says who is alive (the failure
schedule: a UAV whose failure time is <= k·step_s is dead from step k on) and
what each live UAV's sensor reports over its footprint, and the exchange is
``local`` (Eq. 26-27 on cells, :mod:`mavsearch.core.comm`).  Time is mission
time only; the wall clock is read just to report ``wall_s``.

What the engine measures (coverage, the fused uncertainty map ``eta ** n``,
exchanges, captures, separation) is described there; the result is a
:class:`mavsearch.report.result.RunResult` with the world's true targets.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

from mavsearch.core import kernels
from mavsearch.core.agent import POLICIES
from mavsearch.geo import footprints
from mavsearch.report.result import RunResult, TargetTracks
from mavsearch.report.run import map_of, summary_of, timeline_of, tracks_of, write_outputs
from mavsearch.scenario import Scenario
from mavsearch.swarm.engine import Reading, SwarmEngine, make_agents
from mavsearch.swarm.exchange import LocalExchange
from mavsearch.world import World

__all__ = ["POLICIES", "SimResult", "map_of", "simulate", "summary_of", "timeline_of",
           "tracks_of", "write_outputs"]

Progress = Callable[[int, int], None]  # (steps done, steps total)
SimResult = RunResult  # the name simulate's callers know


def simulate(
    scenario: Scenario,
    seed: int = 0,
    policy: str = "horizon",
    steps: int | None = None,
    progress: Progress | None = None,
) -> RunResult:
    """Run ``steps`` (default: the scenario's) decision steps and return what happened."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}")
    wall0 = time.perf_counter()
    if steps is not None and steps != scenario.steps:
        # The world precomputes target tracks for scenario.steps: make it cover the run.
        scenario = dataclasses.replace(scenario, steps=int(steps))
    world = World(scenario, seed)
    area = scenario.area
    engine = SwarmEngine(scenario, make_agents(scenario, policy, seed),
                         LocalExchange(area.cell_m))
    radius = scenario.sensor.footprint_radius
    # The sensor's draws compiled when the planner's kernels are on (the same numbers).
    compiled = kernels.enabled()
    for k in range(scenario.steps):
        alive = world.vehicles_alive(k * scenario.step_s)
        live = alive.nonzero()[0]
        # Every live UAV's footprint and sensor reading at once (the world's sensor).
        fp, inside = footprints(engine.cells()[live], radius, area.width, area.height)
        readings = {}
        for i, obs in zip(live, world.observe_all(live + 1, k, fp, inside, compiled), strict=True):
            seen = obs.cells[obs.target_cells]
            readings[int(i)] = Reading(obs.cells, obs.detected, tuple(
                (int(t), int(x), int(y)) for t, (x, y) in zip(obs.target_ids, seen, strict=True)))
        engine.step(k, alive, readings)
        if progress is not None:
            progress(k + 1, scenario.steps)
    truth = TargetTracks(world.tracks, world.alive, world.classes)
    return RunResult.of(engine.record, scenario, seed, policy,
                        wall_s=time.perf_counter() - wall0, truth=truth, world=world)
