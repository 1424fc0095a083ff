"""The planner's policies by name: a new policy is one entry of :data:`POLICIES`.

Each says how far it plans (the scenario's horizon q, or one move), whether it
scores sequences against the maps (p, psi: Eq. 6-14) and how it solves the
step's :class:`~mavsearch.core.objective.HorizonProblem` for an agent.

- ``horizon``: exhaustive over all (2m+1)^q sequences, exact; past
  ``solvers.MAX_EXHAUSTIVE`` sequences differential evolution instead;
- ``de``: the paper's differential evolution, seeded;
- ``lawnmower``: the boustrophedon baseline, one strip per UAV;
- ``random``: a random legal move;
- ``greedy``: exhaustive with q = 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from mavsearch.core import solvers
from mavsearch.core.objective import HorizonProblem

__all__ = ["POLICIES", "Policy"]


@dataclass(frozen=True)
class Policy:
    one_step: bool  # plans one move, not the scenario's horizon
    needs_maps: bool  # scores sequences against p and psi
    solve: Callable[[Any, HorizonProblem], solvers.Solution]  # (agent, problem)
    # Enumerates every sequence (exact); past solvers.MAX_EXHAUSTIVE of them the agent
    # solves with differential evolution instead (Agent.solver, _exact).
    exhaustive: bool = False


def _exact(agent: Any, problem: HorizonProblem) -> solvers.Solution:
    if agent.solver == "de":  # too many sequences to enumerate (Agent.solver)
        return solvers.differential_evolution(problem, agent.m, agent.q, agent.rng,
                                              pop_size=40, generations=60)
    return solvers.exhaustive(problem, agent.m, agent.q)


def _de(agent: Any, problem: HorizonProblem) -> solvers.Solution:
    return solvers.differential_evolution(problem, agent.m, agent.q, agent.rng)


def _random(agent: Any, problem: HorizonProblem) -> solvers.Solution:
    return solvers.random_move(problem, agent.m, agent.rng)


def _lawnmower(agent: Any, problem: HorizonProblem) -> solvers.Solution:
    if agent.lawnmower is None:  # its strip, from the agent's place in the swarm
        sc = agent.scenario
        agent.lawnmower = solvers.Lawnmower(agent.index, len(sc.vehicles), sc.area.width,
                                            sc.area.height, sc.sensor.footprint_radius)
    return agent.lawnmower.decide(problem, agent.m)


POLICIES: dict[str, Policy] = {
    "horizon": Policy(one_step=False, needs_maps=True, solve=_exact, exhaustive=True),
    "de": Policy(one_step=False, needs_maps=True, solve=_de),
    "lawnmower": Policy(one_step=True, needs_maps=False, solve=_lawnmower),
    "random": Policy(one_step=True, needs_maps=False, solve=_random),
    "greedy": Policy(one_step=True, needs_maps=True, solve=_exact, exhaustive=True),
}
