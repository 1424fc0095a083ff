"""The headless driver: planner agents against the world model, in-process.

Runs the synchronous step of ``docs/architecture.md`` for k = 0..steps-1:
observe (world -> each live agent), share (snapshots after step k's
observations, before any fusion) and fuse within R(k·step_s) (Eq. 26-27 via
:mod:`mavsearch.core.comm`), decide, move.  A UAV whose failure time is
<= k·step_s is dead from step k on.  Time is mission time only; the wall clock
is read just to report ``wall_s``.

Measured here, not by the agents (who each know only their own maps):

- coverage: fraction of cells observed at least once by anyone;
- the fused uncertainty map: ``eta ** n`` with n the number of times anyone
  observed the cell (Eq. 23 over all observations, i.e. what a UAV that heard
  everything would hold);
- exchanges: one per receiver-sender fusion;
- the minimum separation between live UAVs (cell centres, metres), overall
  and between UAVs in radio range of each other when they decided the move
  (the separation rule of docs/algorithm.md binds for those), and how many
  times UAVs out of range came closer than the safe distance.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.core.agent import POLICIES, Agent
from mavsearch.core.comm import comm_matrix, distances_m
from mavsearch.geo import GridGeo, footprint_cells
from mavsearch.report import MapData, TimelineData, TrackData, build_summary, write_report
from mavsearch.report.result import Capture
from mavsearch.scenario import Scenario
from mavsearch.world import World

__all__ = ["POLICIES", "SimResult", "simulate", "summary_of", "write_outputs"]

Progress = Callable[[int, int], None]  # (steps done, steps total)


@dataclass
class SimResult:
    """Everything one headless run produced; arrays are indexed by decision step k."""

    scenario: Scenario
    seed: int
    policy: str
    steps: int
    tracks: np.ndarray  # (K, N, 3) int (x, y, heading) at step k; meaningful where alive
    alive: np.ndarray  # (K, N) bool
    coverage_curve: np.ndarray  # (K,) after step k's observations
    exchanges: np.ndarray  # (K,) fusions at step k
    range_m: np.ndarray  # (K,) R(k * step_s)
    observations: np.ndarray  # (W, H) int: how often anyone observed each cell
    captures: list[Capture]
    min_separation_m: float | None  # None when never two live UAVs
    # Between UAVs that were in radio range of each other when they decided the
    # move that brought them there (step k-1): the separation rule binds for
    # them.  None when no such pair.
    min_separation_in_range_m: float | None = None
    # Pair-steps with two live UAVs closer than min_safe_distance_m that were out
    # of radio range at that decision.
    close_out_of_range: int = 0
    modes: dict[str, int] = field(default_factory=dict)  # decisions per mode, and fallbacks
    wall_s: float = 0.0
    world: World | None = None

    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.steps) * self.scenario.step_s

    @property
    def n_uavs(self) -> int:
        return len(self.scenario.vehicles)

    @property
    def total_exchanges(self) -> int:
        return int(self.exchanges.sum())

    def captured_curve(self) -> np.ndarray:
        """(K, 4) cumulative captures per class 1..4 after step k."""
        out = np.zeros((self.steps, 4), dtype=np.int64)
        for c in self.captures:
            out[c.step:, c.target_class - 1] += 1
        return out

    def uncertainty(self) -> np.ndarray:
        """(W, H) fused uncertainty map eta ** n (Eq. 23 over everyone's observations)."""
        return np.power(self.scenario.planner.eta, self.observations.astype(np.float64))


def simulate(
    scenario: Scenario,
    seed: int = 0,
    policy: str = "horizon",
    steps: int | None = None,
    progress: Progress | None = None,
) -> SimResult:
    """Run ``steps`` (default: the scenario's) decision steps and return what happened."""
    if policy not in POLICIES:
        raise ValueError(f"unknown policy {policy!r}")
    wall0 = time.perf_counter()
    if steps is not None and steps != scenario.steps:
        # The world precomputes target tracks for scenario.steps: make it cover the run.
        scenario = dataclasses.replace(scenario, steps=int(steps))
    k_total = scenario.steps
    world = World(scenario, seed)
    area = scenario.area
    n = len(scenario.vehicles)
    view = scenario.planner_view()  # the agents are not told the truth
    agents = [Agent(i, view, policy=policy, seed=seed) for i in range(n)]

    tracks = np.zeros((k_total, n, 3), dtype=np.int64)
    alive = np.zeros((k_total, n), dtype=bool)
    coverage = np.zeros(k_total)
    exchanges = np.zeros(k_total, dtype=np.int64)
    ranges = np.zeros(k_total)
    counts = np.zeros((area.width, area.height), dtype=np.int64)
    n_cells = area.width * area.height
    min_sep = np.inf
    min_sep_linked = np.inf
    close_unlinked = 0
    prev_links = np.zeros((n, n), dtype=bool)
    safe_m = scenario.planner.min_safe_distance_m
    modes: dict[str, int] = {}
    found: dict[int, Capture] = {}  # first true detection per target
    radius = scenario.sensor.footprint_radius

    for k in range(k_total):
        t_s = k * scenario.step_s
        live = world.vehicles_alive(t_s)
        alive[k] = live
        states = [a.state for a in agents]
        tracks[k] = [(s.x, s.y, s.heading) for s in states]
        cells = tracks[k, :, :2]
        idx = np.flatnonzero(live)

        # 1. Observe.
        for i in idx:
            x, y = int(cells[i, 0]), int(cells[i, 1])
            fp = footprint_cells(x, y, radius, area.width, area.height)
            obs = world.observe(int(i) + 1, k, fp)
            agents[i].observe(k, fp, obs.detected)
            for t in obs.target_ids.tolist():  # steps, then vehicles, in order: first is first
                if t not in found:
                    x, y = world.tracks[k, t]
                    found[t] = Capture(t, int(world.classes[t]), k, int(i) + 1, float(x), float(y))
            counts[fp[:, 0], fp[:, 1]] += 1  # footprint cells are distinct
        coverage[k] = np.count_nonzero(counts) / n_cells

        # 2. Share: every snapshot is taken before anyone fuses.
        r = scenario.range_at(t_s)
        ranges[k] = r
        links = comm_matrix(cells, r, area.cell_m, live)
        senders = np.flatnonzero(links.any(axis=0))
        snaps: dict[int, Any] = {int(j): agents[j].share() for j in senders}
        for i in idx:
            for j in np.flatnonzero(links[i]):
                agents[i].fuse(snaps[int(j)])
        exchanges[k] = int(links.sum())

        # Separation between live UAVs at step k.
        if len(idx) > 1:
            d = distances_m(cells[idx], area.cell_m)
            iu = np.triu_indices(len(idx), 1)
            min_sep = min(min_sep, float(d[iu].min()))
            # The move into these cells was decided at step k-1: the rule binds
            # for the pairs that heard each other then.
            linked = prev_links[np.ix_(idx, idx)][iu]
            if linked.any():
                min_sep_linked = min(min_sep_linked, float(d[iu][linked].min()))
            close_unlinked += int(((d[iu] < safe_m) & ~linked).sum())

        prev_links = links
        # 3. Decide and 4. move: in index order; each sees the plans of the
        # neighbours in range that decided before it (docs/algorithm.md).
        plans: dict[int, tuple[tuple[int, int], ...]] = {}
        for i in idx:
            heard = np.flatnonzero(links[i])
            decision = agents[i].decide(k, cells[heard], [plans.get(int(j)) for j in heard])
            plans[int(i)] = decision.cells
            mode = str(getattr(decision, "mode", "?"))
            modes[mode] = modes.get(mode, 0) + 1
            if getattr(decision, "fallback", False):  # no legal sequence: the fallback rule chose
                modes["fallback"] = modes.get("fallback", 0) + 1
            if getattr(decision, "evasive", False):  # a turn beyond the limit, to keep apart
                modes["evasive"] = modes.get("evasive", 0) + 1
            agents[i].advance(decision)
        if progress is not None:
            progress(k + 1, k_total)

    return SimResult(
        scenario=scenario,
        seed=int(seed),
        policy=policy,
        steps=k_total,
        tracks=tracks,
        alive=alive,
        coverage_curve=coverage,
        exchanges=exchanges,
        range_m=ranges,
        observations=counts,
        captures=[found[t] for t in sorted(found)],
        min_separation_m=None if not np.isfinite(min_sep) else min_sep,
        min_separation_in_range_m=None if not np.isfinite(min_sep_linked) else min_sep_linked,
        close_out_of_range=close_unlinked,
        modes=modes,
        wall_s=time.perf_counter() - wall0,
        world=world,
    )


# --------------------------------------------------------------------------
# Result -> report data (the writers take plain data only)


def summary_of(result: SimResult) -> dict[str, Any]:
    """The run summary (``--json`` output, summary.json)."""
    sc = result.scenario
    failures = [
        {"vehicle": i + 1, "time_s": ft}
        for i in range(result.n_uavs)
        if (ft := sc.failure_time(i + 1)) is not None and ft < result.steps * sc.step_s
    ]
    captures = [
        {"target": c.target, "class": c.target_class, "step": c.step,
         "time_s": c.step * sc.step_s, "vehicle": c.vehicle}
        for c in result.captures
    ]
    return build_summary(
        scenario=sc.name,
        scenario_file=sc.source,
        seed=result.seed,
        policy=result.policy,
        step_s=sc.step_s,
        n_uavs=result.n_uavs,
        n_cells=sc.area.width * sc.area.height,
        coverage_curve=result.coverage_curve,
        target_classes=[t.target_class for t in sc.targets],
        captures=captures,
        exchanges=result.total_exchanges,
        min_separation_m=result.min_separation_m,
        failures=failures,
        alive_end=int(result.alive[-1].sum()) if result.steps else result.n_uavs,
        wall_s=result.wall_s,
        extra={"modes": dict(sorted(result.modes.items())),
               "algorithm": sc.planner.algorithm,
               "min_separation_in_range_m": result.min_separation_in_range_m,
               "close_out_of_range": result.close_out_of_range},
    )


def timeline_of(result: SimResult) -> TimelineData:
    return TimelineData(
        time_s=result.time_s,
        coverage=result.coverage_curve,
        exchanges=result.exchanges,
        captured=result.captured_curve(),
        alive=result.alive.sum(axis=1),
        range_m=result.range_m,
    )


def map_of(result: SimResult) -> MapData:
    """The map's data; the true targets only where the run had a world (a flight has none)."""
    world = result.world
    k = result.steps
    if world is not None:
        tracks, alive, classes = world.tracks[:k], world.alive[:k], world.classes
    else:
        tracks, alive = np.zeros((k, 0, 2)), np.zeros((k, 0), dtype=bool)
        classes = np.zeros(0, dtype=np.int64)
    return MapData(
        width=result.scenario.area.width,
        height=result.scenario.area.height,
        uav_tracks=[result.tracks[result.alive[:, i], i, :2] for i in range(result.n_uavs)],
        target_tracks=tracks,
        target_alive=alive,
        target_classes=classes,
        captures=[(c.x, c.y, c.target_class) for c in result.captures],
        uncertainty=result.uncertainty(),
    )


def tracks_of(result: SimResult, map_data: MapData) -> TrackData:
    return TrackData(
        time_s=result.time_s,
        uav_cells=result.tracks[:, :, :2],
        uav_headings=result.tracks[:, :, 2],
        uav_alive=result.alive,
        target_xy=map_data.target_tracks,
        target_alive=map_data.target_alive,
        target_classes=map_data.target_classes,
        geo=GridGeo.from_area(result.scenario.area),
    )


def write_outputs(
    result: SimResult, out_dir: str | Path, summary: dict[str, Any] | None = None
) -> Path:
    """summary.json, timeline.csv, map.png, coverage.png, tracks.csv and scenario.toml
    into ``out_dir`` (all or nothing)."""
    map_data = map_of(result)
    return write_report(out_dir, summary or summary_of(result), timeline_of(result),
                        map_data, result.n_uavs, tracks_of(result, map_data))
