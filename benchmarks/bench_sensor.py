"""The world's sensor for every UAV of a step: one UAV at a time against all at once.

Not a test: prints a rich table (``--markdown`` also prints the rows for
docs/performance.md, "At scale").  Both ways run side by side in this process on
the same footprints, steps and targets (the §5.2 mission scaled to ``--uavs``
UAVs spread over 256 x 256 cells, its twelve targets): "per UAV" calls the sensor
once for each live UAV as simulate did before (``footprint_cells`` and
``World.observe``, which is today's ``observe_all`` for one UAV: the old one-UAV
code is the reference of tests/mavsearch/test_world.py, not measured here), "all
at once" is what simulate does now (``footprints`` and ``World.observe_all``).
Cost is process CPU time (``time.process_time``), per step; the two ways' readings
are compared bit for bit on the way (a difference stops the benchmark).

    python benchmarks/bench_sensor.py [--uavs 4,16,64,256] [--radii 0,2] [--steps 200]
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np
from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_scale import scaled_scenario  # noqa: E402  (benchmarks/bench_scale.py)
from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.geo import footprint_cells, footprints  # noqa: E402
from mavsearch.world import World  # noqa: E402


def per_uav(world: World, centres: np.ndarray, k: int, radius: int) -> list:
    w, h = world.scenario.area.width, world.scenario.area.height
    out = []
    for i, (x, y) in enumerate(centres):
        fp = footprint_cells(int(x), int(y), radius, w, h)
        out.append(world.observe(i + 1, k, fp))
    return out


def all_at_once(world: World, centres: np.ndarray, k: int, radius: int) -> list:
    w, h = world.scenario.area.width, world.scenario.area.height
    cells, inside = footprints(centres, radius, w, h)
    return world.observe_all(np.arange(1, len(centres) + 1), k, cells, inside)


def measure(n: int, radius: int, steps: int) -> tuple[float, float]:
    """CPU ms per step of (per UAV, all at once) for n UAVs."""
    import dataclasses

    sc = scaled_scenario(n, 256, 256, steps)
    sc = dataclasses.replace(sc, sensor=dataclasses.replace(sc.sensor,
                                                            footprint_radius=radius))
    world = World(sc, 0)
    rng = np.random.default_rng(0)
    tracks = world.tracks
    # Centres near the targets half of the time, so the hit path runs too.
    cen = []
    for k in range(steps):
        near = np.floor(tracks[k][rng.integers(0, tracks.shape[1], n)]).astype(np.int64)
        anywhere = np.stack([rng.integers(0, 256, n), rng.integers(0, 256, n)], axis=1)
        cen.append(np.clip(np.where(rng.random((n, 1)) < 0.5, near, anywhere), 0, 255))
    cost = []
    for way in (per_uav, all_at_once):
        t0 = time.process_time()
        for k in range(steps):
            way(world, cen[k], k, radius)
        cost.append(1000.0 * (time.process_time() - t0) / steps)
    for k in range(0, steps, max(1, steps // 10)):  # the very same readings
        for a, b in zip(per_uav(world, cen[k], k, radius),
                        all_at_once(world, cen[k], k, radius), strict=True):
            for f in ("cells", "detected", "false_alarm", "target_ids", "target_cells"):
                if not np.array_equal(getattr(a, f), getattr(b, f)):
                    raise SystemExit(f"readings differ: {n} UAVs, r {radius}, step {k}, {f}")
    return cost[0], cost[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", default="4,16,64,256")
    ap.add_argument("--radii", default="0,2")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--markdown", action="store_true")
    a = ap.parse_args()
    cols = ["UAVs", "radius", "per UAV ms/step", "all at once ms/step", "µs / UAV-step now",
            "ratio"]
    rows = []
    for r in (int(x) for x in a.radii.split(",")):
        for n in (int(x) for x in a.uavs.split(",")):
            old, new = measure(n, r, a.steps)
            rows.append([str(n), str(r), f"{old:.2f}", f"{new:.2f}", f"{1000 * new / n:.0f}",
                         f"{old / new:.2f}x"])
    Console().print(rich_table(f"world sensor per step, CPU ({platform.node()}, "
                               f"{a.steps} steps)", cols, rows, left=2))
    if a.markdown:
        print(markdown(cols, rows, left=2))


if __name__ == "__main__":
    main()
