"""The synchronous swarm step, once for both drivers (docs/architecture.md).

For each decision step k the driver hands the engine who is alive and what
each live UAV's sensor reported; the engine does the rest, in this order:

1. **observe**: each live agent updates its maps from its reading (Eq. 22-23);
2. **share**: every live agent's snapshot is taken (after step k's
   observations, before any fusion) and posted to the exchange, which
   delivers it to whoever hears the sender (Eq. 26-27 on cells for
   :class:`~mavsearch.swarm.exchange.LocalExchange`; the vehicles' radios for
   fly's mesh); each receiver fuses late snapshots, then the step-k ones
   (Eq. 25; fusion commutes);
3. **decide**: in index order, each live agent decides from its own maps, the
   step-k cells of the UAVs it heard, and the plans of those of them that
   decided before it (docs/algorithm.md, conflict resolution);
4. **move**: each agent advances to its decided cell (the driver then flies it).

``simulate`` calls :meth:`SwarmEngine.step`; ``fly`` calls :meth:`observe`,
:meth:`share`, awaits the exchange's ``settle`` and calls :meth:`conclude`.

What the engine measures (the agents each know only their own maps) is the
run's record, :class:`mavsearch.report.result.RunRecord`: per step the UAVs'
cells and headings, who was alive, coverage, exchanges and R; the observation
count of each cell; the captures (a target's first true detection, placed at
the cell it was detected in: the sensor's answer, the same whether it came
from the world model or a camera frame); the decisions per mode, fallbacks
(no legal sequence: the fallback rule chose) and evasive turns counted under
their own keys; and the separation between live UAVs.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from mavsearch.core.agent import Agent, Decision, SharedState
from mavsearch.core.comm import distances_m
from mavsearch.report.result import Capture, RunRecord
from mavsearch.scenario import Scenario
from mavsearch.swarm.exchange import Exchange

__all__ = ["Reading", "StepOutcome", "SwarmEngine", "fold_separation", "make_agents",
           "warm_decisions"]


def make_agents(scenario: Scenario, policy: str, seed: int) -> list[Agent]:
    """One agent per vehicle, told the scenario without the truth
    (:meth:`~mavsearch.scenario.Scenario.planner_view`); the only place agents are made."""
    view = scenario.planner_view()
    return [Agent(i, view, policy=policy, seed=seed) for i in range(len(scenario.vehicles))]


def warm_decisions(agents: Sequence[Agent]) -> None:
    """Throwaway decisions on copies of the first agent (alone, with a neighbour, and
    with a neighbour that decided first), so that the planner's first real decisions
    find its compiled kernels loaded for the arrays it really passes.  A driver on a
    clock calls it before its first step: in fly at 200x the first step was decided
    5 s of vehicle time late (some 35 ms of wall time loading them).  The agents
    themselves are untouched, their random state included."""
    if not agents:
        return
    a = agents[0]
    w = a.maps.shape[0]
    x, y = a.state.x, a.state.y
    nb = np.array([[x + 1 if x + 1 < w else x - 1, y]], dtype=np.int64)
    cell = (int(nb[0, 0]), int(nb[0, 1]))
    for neighbours, plans in ((nb[:0], None), (nb, None), (nb, [(cell,)])):
        copy.deepcopy(a).decide(0, neighbours, plans)


@dataclass(frozen=True)
class Reading:
    """What one UAV's sensor reported at one step.

    ``cells`` (m, 2) the footprint it saw, ``detected`` (m,) bool per cell,
    ``targets`` each truly detected target as (0-based target id, x, y) of the
    cell it was seen in (a camera frame's target ids; false alarms carry none).
    """

    cells: np.ndarray
    detected: np.ndarray
    targets: tuple[tuple[int, int, int], ...] = ()


@dataclass
class StepOutcome:
    """One step as the driver needs it to fly the decisions and log them."""

    k: int
    decisions: dict[int, Decision] = field(default_factory=dict)  # agent index -> decision
    heard: dict[int, list[tuple[int, tuple[int, int]]]] = field(default_factory=dict)
    exchanges: int = 0
    range_m: float = 0.0
    captures: list[Capture] = field(default_factory=list)  # made at this step


class SwarmEngine:
    """The step of docs/architecture.md over ``agents`` with one exchange strategy."""

    def __init__(self, scenario: Scenario, agents: Sequence[Agent], exchange: Exchange) -> None:
        self.scenario = scenario
        self.agents = list(agents)
        self.exchange = exchange
        area = scenario.area
        self.n = len(self.agents)
        self.record = RunRecord.empty(area.width, area.height, self.n)
        self._classes = [t.target_class for t in scenario.targets]
        self._prev_links = np.zeros((self.n, self.n), dtype=bool)
        self._alive = np.zeros(self.n, dtype=bool)
        self._cells = np.zeros((self.n, 2), dtype=np.int64)
        self.snaps: dict[int, SharedState] = {}
        self._outcome = StepOutcome(-1)

    def cells(self) -> np.ndarray:
        """(N, 2) every agent's cell now (its step-k cell before it decides)."""
        return np.array([(a.state.x, a.state.y) for a in self.agents], dtype=np.int64
                        ).reshape(self.n, 2)

    def step(self, k: int, alive: np.ndarray, readings: dict[int, Reading],
             positions: np.ndarray | None = None) -> StepOutcome:
        """The whole step, for an exchange that needs no waiting (``settle`` is a no-op)."""
        self.observe(k, alive, readings)
        self.share(k, positions)
        return self.conclude(k)

    # -- 1. observe ------------------------------------------------------------

    def observe(self, k: int, alive: np.ndarray, readings: dict[int, Reading]) -> None:
        """Step 1; a live UAV without a reading (its frame outside the grid) observes nothing."""
        rec = self.record
        self._alive = np.asarray(alive, dtype=bool)
        self._cells = self.cells()
        headings = np.array([a.state.heading for a in self.agents], dtype=np.int64)
        self._outcome = StepOutcome(k)
        for i in np.flatnonzero(self._alive):
            got = readings.get(int(i))
            if got is None:
                continue
            self.agents[i].observe(k, got.cells, got.detected)
            rec.observations[got.cells[:, 0], got.cells[:, 1]] += 1  # footprint cells distinct
            for t, x, y in got.targets:
                self._capture(int(t), k, int(i) + 1, x, y)
        rec.add_step(self._cells, headings, self._alive,
                     np.count_nonzero(rec.observations) / rec.observations.size)

    def _capture(self, target: int, k: int, vehicle: int, x: int, y: int) -> None:
        if not 0 <= target < len(self._classes):
            return  # a camera's id that names no target of ours
        old = self.record.captures.get(target)
        if old is None or (k, vehicle) < (old.step, old.vehicle):
            cap = Capture(target, self._classes[target], k, vehicle, x + 0.5, y + 0.5)
            self.record.captures[target] = cap
            self._outcome.captures.append(cap)

    # -- 2. share ----------------------------------------------------------------

    def share(self, k: int, positions: np.ndarray | None = None) -> None:
        """Step 2's sending half: snapshots of the live agents to the exchange.

        ``positions``: where the UAVs are reported at step k (fly: their frames'
        cells), by default the agents' own cells.
        """
        r = self.scenario.range_at(k * self.scenario.step_s)
        self._outcome.range_m = r
        self.snaps = {int(i): self.agents[i].share() for i in np.flatnonzero(self._alive)}
        cells = self._cells if positions is None else np.asarray(positions, dtype=np.int64)
        self.exchange.post(k, self.snaps, cells, self._alive, r)

    # -- 2. fuse, 3. decide, 4. move -------------------------------------------------

    def conclude(self, k: int) -> StepOutcome:
        """Step 2's receiving half (fusion), then decide and move; returns the step."""
        out = self._outcome
        delivery = self.exchange.collect(k, self._alive)
        links = np.zeros((self.n, self.n), dtype=bool)
        for i in np.flatnonzero(self._alive):
            agent = self.agents[i]
            for s in delivery.late[i]:
                agent.fuse(s)  # fused now, not a step-k exchange
            heard = []
            for s in delivery.now[i]:
                agent.fuse(s)
                heard.append((s.index, s.cell))  # its step-k cell, from its snapshot
                links[i, s.index] = True
            out.heard[int(i)] = heard
            out.exchanges += len(heard)
        self.record.exchanges.append(out.exchanges)
        self.record.range_m.append(out.range_m)
        self._separation(links)

        plans: dict[int, tuple[tuple[int, int], ...]] = {}
        modes = self.record.modes
        for i in np.flatnonzero(self._alive):
            heard = out.heard[int(i)]
            nb = np.array([c for _, c in heard], dtype=np.int64).reshape(-1, 2)
            decision = self.agents[i].decide(k, nb, [plans.get(j) for j, _ in heard])
            plans[int(i)] = decision.cells
            modes[decision.mode] = modes.get(decision.mode, 0) + 1
            if decision.fallback:  # no legal sequence: the fallback rule chose
                modes["fallback"] = modes.get("fallback", 0) + 1
            if decision.evasive:  # a turn beyond the limit, to keep apart
                modes["evasive"] = modes.get("evasive", 0) + 1
            self.agents[i].advance(decision)
            out.decisions[int(i)] = decision
        return out

    def _separation(self, links: np.ndarray) -> None:
        fold_separation(self.record, self._prev_links, self._alive, self._cells,
                        self.scenario.area.cell_m, self.scenario.planner.min_safe_distance_m)
        self._prev_links = links


def fold_separation(rec: RunRecord, prev_links: np.ndarray, alive: np.ndarray,
                    cells: np.ndarray, cell_m: float, safe_m: float) -> None:
    """Step k's separation between live UAVs into ``rec``: overall, and between those that
    heard each other (``prev_links``) when they decided the move that brought them there
    (step k-1: the separation rule of docs/algorithm.md binds for them); pairs closer
    than ``safe_m`` that had not are counted."""
    idx = np.flatnonzero(alive)
    if len(idx) < 2:
        return
    iu, ju = _pairs(len(idx))
    d = distances_m(cells[idx], cell_m)[iu, ju]
    rec.min_separation_m = min(rec.min_separation_m, float(d.min()))
    linked = prev_links[idx[iu], idx[ju]]
    if linked.any():
        rec.min_separation_in_range_m = min(rec.min_separation_in_range_m,
                                            float(d[linked].min()))
    rec.close_out_of_range += int(np.count_nonzero((d < safe_m) & ~linked))


@lru_cache(maxsize=64)
def _pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    """np.triu_indices(n, 1), made once per swarm size (read-only)."""
    iu, ju = np.triu_indices(n, 1)
    iu.setflags(write=False)
    ju.setflags(write=False)
    return iu, ju
