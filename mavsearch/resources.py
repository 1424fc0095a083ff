"""What a run will need, checked before it starts.

A 10 000 x 10 000 grid or ``--steps 1000000000000`` used to end in a
MemoryError traceback after minutes of work.  :func:`check_memory` estimates
the peak memory of a headless run from the scenario's size and refuses, with
one line, a run this machine cannot hold.

The estimate is fitted to tracemalloc peaks of ``simulate`` (horizon policy):
about 460 bytes per cell plus 10 per cell and UAV (the agents' maps and the
objective's work arrays), plus the per-step records (tracks, curves, target
tracks).  A margin of 1.5 covers what tracemalloc does not see.
"""

from __future__ import annotations

import os
from pathlib import Path

from mavsearch.errors import UsageError
from mavsearch.scenario import Scenario

BYTES_PER_CELL = 460
BYTES_PER_CELL_UAV = 10
BASE_BYTES = 50e6  # interpreter, numpy, scipy
MARGIN = 1.5


def run_bytes(scenario: Scenario, steps: int | None = None) -> float:
    """Estimated peak bytes of one headless run of ``steps`` (default: the scenario's)."""
    k = scenario.steps if steps is None else steps
    n = len(scenario.vehicles)
    cells = scenario.area.width * scenario.area.height
    per_step = 25 * n + 24 + 16 * len(scenario.targets)
    return MARGIN * (BASE_BYTES + cells * (BYTES_PER_CELL + BYTES_PER_CELL_UAV * n) + k * per_step)


def available_bytes() -> float:
    """Memory available to a new run now (MemAvailable), else the physical memory."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024
    except OSError:
        pass
    return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))


def check_memory(scenario: Scenario, steps: int | None = None, what: str = "the run") -> None:
    """Raise :class:`UsageError` naming the sizes when ``what`` would not fit in memory."""
    need = run_bytes(scenario, steps)
    have = available_bytes()
    if need > have:
        a = scenario.area
        k = scenario.steps if steps is None else steps
        raise UsageError(
            f"{what} needs about {need / 1e9:.1f} GB ({a.width} x {a.height} cells, "
            f"{len(scenario.vehicles)} UAVs, {k} steps) but {have / 1e9:.1f} GB are available")
