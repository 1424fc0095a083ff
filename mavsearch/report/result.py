"""What a run found, in the one form both drivers fill (simulate and fly).

:class:`RunRecord` is what the swarm engine (:mod:`mavsearch.swarm.engine`)
measures step by step; :class:`RunResult` is a finished run: the record, what
it was a run of (scenario, seed, policy) and, for ``simulate`` only, the
world's true targets (a flight knows none).  The report's files are made from
a RunResult alone (:mod:`mavsearch.report.run`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavsearch.scenario import Scenario

__all__ = ["Capture", "RunRecord", "RunResult", "TargetTracks"]


@dataclass(frozen=True)
class Capture:
    """A target's first true detection (earliest step, then lowest vehicle)."""

    target: int  # 0-based index into scenario.targets
    target_class: int
    step: int
    vehicle: int  # 1-based
    x: float  # grid coordinates of the centre of the cell it was detected in
    y: float


@dataclass
class RunRecord:
    """Grows by one row per decision step k (see :mod:`mavsearch.swarm.engine`)."""

    observations: np.ndarray  # (W, H) int: how often anyone observed each cell
    n_uavs: int
    tracks: list[np.ndarray] = field(default_factory=list)  # per step (N, 3) x, y, heading
    alive: list[np.ndarray] = field(default_factory=list)  # per step (N,) bool
    coverage: list[float] = field(default_factory=list)  # after step k's observations
    exchanges: list[int] = field(default_factory=list)  # fusions of step-k snapshots
    range_m: list[float] = field(default_factory=list)  # R(k * step_s)
    captures: dict[int, Capture] = field(default_factory=dict)  # target -> first detection
    modes: dict[str, int] = field(default_factory=dict)  # decisions per mode, and fallbacks
    min_separation_m: float = math.inf
    # Between UAVs that were in radio range of each other when they decided the
    # move that brought them there (step k-1): the separation rule binds for them.
    min_separation_in_range_m: float = math.inf
    # Pair-steps with two live UAVs closer than min_safe_distance_m that were out
    # of radio range at that decision.
    close_out_of_range: int = 0

    @classmethod
    def empty(cls, width: int, height: int, n_uavs: int) -> RunRecord:
        return cls(np.zeros((width, height), dtype=np.int64), n_uavs)

    @property
    def steps(self) -> int:
        return len(self.coverage)

    def add_step(self, cells: np.ndarray, headings: np.ndarray, alive: np.ndarray,
                 coverage: float) -> None:
        self.tracks.append(np.column_stack([cells, headings]).astype(np.int64))
        self.alive.append(np.array(alive, dtype=bool))
        self.coverage.append(float(coverage))

    def drop_last(self) -> None:
        """Forget the last step (fly: a step at the end that nobody flew)."""
        for rows in (self.tracks, self.alive, self.coverage, self.exchanges, self.range_m):
            rows.pop()


@dataclass(frozen=True)
class TargetTracks:
    """The true targets, where a run has them (simulate's world)."""

    tracks: np.ndarray  # (K, T, 2) grid coordinates at each step
    alive: np.ndarray  # (K, T) bool
    classes: np.ndarray  # (T,)


@dataclass
class RunResult:
    """A finished run of either driver; arrays are indexed by decision step k."""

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
    captures: list[Capture]  # in target order
    min_separation_m: float | None  # None when never two live UAVs
    min_separation_in_range_m: float | None = None
    close_out_of_range: int = 0
    modes: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    truth: TargetTracks | None = None  # simulate only: a flight knows no true targets
    world: Any = None  # simulate: the World it ran on (for callers that want more truth)

    @classmethod
    def of(cls, record: RunRecord, scenario: Scenario, seed: int, policy: str,
           wall_s: float = 0.0, truth: TargetTracks | None = None,
           world: Any = None) -> RunResult:
        k, n = record.steps, record.n_uavs
        tracks = np.array(record.tracks, dtype=np.int64).reshape(k, n, 3)
        alive = np.array(record.alive, dtype=bool).reshape(k, n)
        return cls(
            scenario=scenario,
            seed=int(seed),
            policy=policy,
            steps=k,
            tracks=tracks,
            alive=alive,
            coverage_curve=np.array(record.coverage, dtype=np.float64),
            exchanges=np.array(record.exchanges[:k], dtype=np.int64),
            range_m=np.array(record.range_m[:k], dtype=np.float64),
            observations=record.observations,
            captures=[record.captures[t] for t in sorted(record.captures)],
            min_separation_m=_finite(record.min_separation_m),
            min_separation_in_range_m=_finite(record.min_separation_in_range_m),
            close_out_of_range=record.close_out_of_range,
            modes=dict(record.modes),
            wall_s=wall_s,
            truth=truth,
            world=world,
        )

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


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None
