"""Small scenarios for the planner-core tests, built through the real schema."""

from __future__ import annotations

import copy
from typing import Any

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
