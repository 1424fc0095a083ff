"""The truth the planner never sees: moving targets, the sensor and the failure schedule.

A leaf package (numpy, ``mavsearch.scenario`` and ``mavsearch.geo`` only):
``mavsearch simulate`` and the emulator's camera (``sim_autopilot``) both
import it, so with the same scenario and seed they see the same world;
``mavsearch fly`` never does (it gets camera frames over MAVLink) and the
planner core never does (tests/test_layering.py).

Determinism contract (``docs/architecture.md``): ``World(scenario, seed)`` is
a pure function of the scenario and the seed.

- :mod:`~mavsearch.world.targets`: where every target is at each step;
- :mod:`~mavsearch.world.sensor`: what a sensor over some cells reports;
- :mod:`~mavsearch.world.failures`: which vehicles are still alive.
"""

from __future__ import annotations

import numpy as np

from mavsearch.scenario import Scenario
from mavsearch.world.failures import alive_at
from mavsearch.world.sensor import Observation, observe, observe_all
from mavsearch.world.targets import TargetTruth

__all__ = ["Observation", "TargetTruth", "World", "alive_at"]


class World:
    """Targets, sensor and failures of one scenario and seed (see the package docstring)."""

    def __init__(self, scenario: Scenario, seed: int) -> None:
        self.scenario = scenario
        self.seed = int(seed)
        self.truth = TargetTruth.of(scenario, self.seed)

    @property
    def tracks(self) -> np.ndarray:
        """(steps + 1, n, 2) grid coordinates of each target at each decision step."""
        return self.truth.tracks

    @property
    def alive(self) -> np.ndarray:
        """(steps + 1, n) bool: target still inside the area."""
        return self.truth.alive

    @property
    def classes(self) -> np.ndarray:
        return self.truth.classes

    def positions(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        return self.truth.positions(t_s)

    def target_cells(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        return self.truth.target_cells(step)

    def observe(self, vehicle: int, step: int, cells: np.ndarray) -> Observation:
        """Sensor reading of 1-based ``vehicle`` over ``cells`` (m, 2) at decision step ``step``."""
        return observe(self.truth, self.scenario.sensor, self.seed, vehicle, step, cells)

    def observe_all(self, vehicles: np.ndarray, step: int, cells: np.ndarray,
                    inside: np.ndarray, compiled: bool = False) -> list[Observation]:
        """Every listed 1-based vehicle's reading at once (:func:`sensor.observe_all`;
        ``compiled``: its draws compiled, the same numbers)."""
        return observe_all(self.truth, self.scenario.sensor, self.seed, vehicles, step, cells,
                           inside, compiled)

    def vehicles_alive(self, t_s: float) -> np.ndarray:
        """(N,) bool: which vehicles the failure schedule leaves alive at mission time t."""
        return alive_at(self.scenario, t_s)
