"""Whole-run wall time of ``simulate`` on the paper §5.2 setup (600 steps, 4 UAVs), per policy.

Not a test: prints a rich table (and with ``--markdown`` the rows for
docs/performance.md, section "Headless simulation").

    python benchmarks/bench_simulate.py [--seeds 1] [--steps 600] [--policies horizon,de,...]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
from pathlib import Path

from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.scenario import load_scenario  # noqa: E402
from mavsearch.simulate import POLICIES, simulate  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper-5.2-moving-targets.toml"))
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--policies", default=",".join(POLICIES))
    ap.add_argument("--markdown", action="store_true")
    ap.add_argument("--sweep", action="store_true",
                    help="also the §5.5 sweep: coverage after the run for each R (horizon)")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    steps = args.steps or sc.steps
    columns = ("policy", "wall s / run", "ms / step", "coverage", "captured", "exchanges")
    cells = []
    for policy in args.policies.split(","):
        runs = [simulate(sc, seed, policy, steps=steps) for seed in range(args.seeds)]
        wall = statistics.mean(r.wall_s for r in runs)
        cells.append((policy, f"{wall:.2f}", f"{1000 * wall / steps:.2f}",
                      f"{statistics.mean(float(r.coverage_curve[-1]) for r in runs):.3f}",
                      f"{statistics.mean(len(r.captures) for r in runs):.1f} / {len(sc.targets)}",
                      f"{statistics.mean(r.total_exchanges for r in runs):.0f}"))
    console = Console()
    console.print(rich_table(f"simulate {sc.name}: {steps} steps, {len(sc.vehicles)} UAVs, "
                             f"q = {sc.planner.horizon}, {args.seeds} seed(s)",
                             columns, cells, left=1))
    console.print(f"machine: {platform.processor() or platform.machine()}, "
                  f"{os.cpu_count()} cores, Python {platform.python_version()}")
    if args.markdown:
        print(markdown(columns, cells, left=1))
    if args.sweep:
        sweep(console, args.seeds, args.markdown)
    return 0


def sweep(console: Console, seeds: int, as_markdown: bool) -> None:
    """Paper §5.5 / Fig. 9: coverage after 6000 s against a constant R."""
    sc = load_scenario(ROOT / "missions" / "paper-5.5-comm-sweep.toml")
    columns = ("R km", "coverage", "exchanges", "wall s / run")
    cells = []
    for r_m in sc.sweep_range_m:
        runs = [simulate(sc.with_range(r_m), seed, "horizon") for seed in range(seeds)]
        cells.append((f"{r_m / 1000:g}",
                      f"{statistics.mean(float(r.coverage_curve[-1]) for r in runs):.3f}",
                      f"{statistics.mean(r.total_exchanges for r in runs):.0f}",
                      f"{statistics.mean(r.wall_s for r in runs):.2f}"))
    console.print(rich_table(f"{sc.name}: coverage after {sc.duration_s:g} s "
                             f"(horizon, {seeds} seed(s))", columns, cells))
    if as_markdown:
        print(markdown(columns, cells))

if __name__ == "__main__":
    sys.exit(main())
