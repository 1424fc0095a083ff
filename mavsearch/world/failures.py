"""The vehicle failure schedule: who is alive at a mission time.

A UAV whose failure time (the scenario's ``vehicle_failure`` faults) is
<= t is dead from then on (docs/architecture.md, the synchronous step).  Only
the world knows this: the agents are given the scenario without its faults
(:meth:`mavsearch.scenario.Scenario.planner_view`) and learn of a failure only
by no longer hearing from the vehicle.
"""

from __future__ import annotations

import numpy as np

from mavsearch.scenario import Scenario

__all__ = ["alive_at"]


def alive_at(scenario: Scenario, t_s: float) -> np.ndarray:
    """(N,) bool: vehicle i (0-based) has not failed at mission time ``t_s``."""
    times = [scenario.failure_time(i + 1) for i in range(len(scenario.vehicles))]
    return np.array([ft is None or ft > t_s + 1e-9 for ft in times], dtype=bool)
