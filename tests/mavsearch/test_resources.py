"""The memory estimate that refuses oversized runs must not under-estimate real runs."""

from __future__ import annotations

import dataclasses
import tracemalloc
from pathlib import Path

import pytest

from mavsearch.resources import BASE_BYTES, MARGIN, run_bytes
from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(("width", "height", "steps"), [(300, 200, 3), (200, 150, 12)])
def test_estimate_covers_the_measured_peak(width: int, height: int, steps: int) -> None:
    base = load_scenario(REPO / "missions" / "demo.toml")
    scenario = dataclasses.replace(
        base, steps=steps, area=dataclasses.replace(base.area, width=width, height=height))
    tracemalloc.start()
    try:
        simulate(scenario, 0, "horizon")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # Without the margin and the interpreter's share (tracemalloc sees neither), the
    # estimate must still hold the traced peak.
    assert run_bytes(scenario) / MARGIN - BASE_BYTES >= peak
