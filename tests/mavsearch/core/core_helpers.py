"""Small scenarios for the planner-core tests, built through the real schema."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from mavsearch.scenario import Scenario, parse_scenario

BASE: dict[str, Any] = {
    "name": "core-test",
    "area": {"origin_lat": 47.0, "origin_lon": 8.0, "cell_m": 100.0, "width": 12, "height": 10},
    "time": {"step_s": 5.0, "steps": 40},
    "planner": {"algorithm": "paper", "horizon": 3, "eta": 0.5, "min_safe_distance_m": 50.0},
    "sensor": {"pd": 0.9, "pf": 0.05, "footprint_radius": 0},
    "vehicles": [
        {"start": [1, 0], "heading_deg": 90, "speed_mps": 29.0},
        {"start": [10, 9], "heading_deg": 270, "speed_mps": 29.0},
    ],
    "targets": [
        {"class": 2, "start": [6.5, 5.5], "sigma0_m": 150.0, "sigma_e_m": 2.0},
        {"class": 4, "start": [3.5, 3.5], "speed_mps": 1.0, "heading_deg": 45, "sigma0_m": 100.0},
    ],
    "radio": {"schedule": [{"t_s": 0.0, "range_m": 500.0}]},
}


def make_scenario(**sections: Any) -> Scenario:
    """BASE with whole top-level sections replaced (or merged for dict sections)."""
    data = copy.deepcopy(BASE)
    for key, value in sections.items():
        if isinstance(value, dict) and isinstance(data.get(key), dict):
            data[key].update(value)
        else:
            data[key] = value
    return parse_scenario(data, source="core-test")


def wide_evidence_scenario(steps: int) -> Scenario:
    """30 x 24 cells, evidence shared, footprint radius 1, four UAVs, one failing at
    100 s: the shapes the small missions do not reach (identity tests of fast paths)."""
    return make_scenario(
        area={"width": 30, "height": 24},
        time={"step_s": 5.0, "steps": steps},
        planner={"algorithm": "improved", "share_evidence": True},
        sensor={"footprint_radius": 1},
        vehicles=[{"start": [2 + 6 * i, 1], "heading_deg": 90, "speed_mps": 29.0}
                  for i in range(4)],
        faults=[{"kind": "vehicle_failure", "vehicle": 2, "at_s": 100.0}],
    )


def assert_same_run(fast: Any, slow: Any) -> None:
    """Two simulate results are the same run, every array bit for bit."""
    for field in ("tracks", "alive", "coverage_curve", "exchanges", "range_m", "observations"):
        assert np.array_equal(getattr(fast, field), getattr(slow, field)), field
    assert fast.captures == slow.captures
    assert fast.modes == slow.modes
    assert (fast.min_separation_m, fast.close_out_of_range) == \
        (slow.min_separation_m, slow.close_out_of_range)
