"""`mavsearch sweep` on the paper §5.5 mission: busy cores, speed-up, per-run overhead, memory.

Not a test: prints rich tables (and with ``--markdown`` the rows for
docs/performance.md, section "Sweeps").  Three measurements:

1. ``simulate`` in-process, a few runs: the cost of one run without any sweep.
2. The same small sweep on 1 and on K workers: the speed-up.
3. The full sweep (5 ranges x ``--seeds``; 200 runs by default) on K workers:
   CPU time of the workers against wall time x K (are the cores busy?), the
   per-run overhead (wall x K / runs minus simulate's own time per run, as
   the workers measured it), and the memory of the parent and the workers
   sampled as rows accumulate.

    python benchmarks/bench_sweep.py [--seeds 40] [--speedup-seeds 4] [--workers 2] [--markdown]
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.simulate import simulate  # noqa: E402
from mavsearch.sweep.plan import build_plan, parse_vary  # noqa: E402
from mavsearch.sweep.run import PoolBackend, Task  # noqa: E402
from mavsearch.sweep.store import RunStore  # noqa: E402

MISSION = ROOT / "missions" / "paper-5.5-comm-sweep.toml"
RANGES = "radio.range_m=0,10000,20000,30000,40000"
PAGE = os.sysconf("SC_PAGE_SIZE")


def rss_mib(pid: int) -> float:
    try:
        with open(f"/proc/{pid}/statm") as f:
            return int(f.read().split()[1]) * PAGE / 2**20
    except OSError:
        return float("nan")


def children_cpu_s() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_sweep(seeds: int, workers: int, steps: int | None, samples: int = 0) -> dict:
    """One sweep through the same pieces as ``mavsearch sweep`` (pool, runs.csv), timed."""
    plan = build_plan(MISSION, [parse_vary(RANGES)], seeds, steps=steps)
    tasks = [Task(r.index, plan.points[r.point].labels, r.seed, plan.points[r.point].scenario,
                  plan.points[r.point].policy, plan.checkpoints) for r in plan.runs]
    memory: list[tuple[int, float, float]] = []  # (rows, parent MiB, workers MiB)
    every = max(1, len(tasks) // samples) if samples else 0
    walls: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        store = RunStore(Path(tmp) / "sweep", plan)
        store.check(resume=False)
        cpu0 = children_cpu_s()
        t0 = time.perf_counter()
        with PoolBackend(workers) as backend, store:
            store.open()
            kids = [p.pid for p in multiprocessing.active_children()]
            for n, (_task, row) in enumerate(backend.results(tasks), start=1):
                assert not isinstance(row, BaseException), row
                store.append(row)
                walls.append(float(row[-1]))
                if every and (n % every == 0 or n == 1):
                    memory.append((n, rss_mib(os.getpid()),
                                   sum(rss_mib(pid) for pid in kids)))
        wall = time.perf_counter() - t0
        cpu = children_cpu_s() - cpu0
    return {"runs": len(tasks), "wall": wall, "cpu": cpu, "sim": statistics.mean(walls),
            "memory": memory, "workers": workers}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40, help="full sweep: 5 ranges x SEEDS runs")
    ap.add_argument("--speedup-seeds", type=int, default=4,
                    help="the 1-worker against K-worker comparison: 5 ranges x this")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--steps", type=int, default=None, help="decision steps (default 600)")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    console = Console()
    load0 = os.getloadavg()

    plan = build_plan(MISSION, [parse_vary(RANGES)], 1, steps=args.steps)
    inproc = [simulate(p.scenario, 0, p.policy).wall_s for p in plan.points]
    sim_s = statistics.mean(inproc)

    one = run_sweep(args.speedup_seeds, 1, args.steps)
    many = run_sweep(args.speedup_seeds, args.workers, args.steps)
    full = run_sweep(args.seeds, args.workers, args.steps, samples=10)
    load1 = os.getloadavg()

    cols = ("sweep", "runs", "workers", "wall s", "runs / min", "worker CPU / (wall x K)",
            "simulate s / run (in worker)", "overhead s / run")
    cells = []
    for name, r in (("speed-up, 1 worker", one), (f"speed-up, {args.workers} workers", many),
                    ("full", full)):
        k = r["workers"]
        cells.append((name, str(r["runs"]), str(k), f"{r['wall']:.1f}",
                      f"{60 * r['runs'] / r['wall']:.1f}", f"{r['cpu'] / (r['wall'] * k):.0%}",
                      f"{r['sim']:.2f}", f"{r['wall'] * k / r['runs'] - r['sim']:+.3f}"))
    speedup = one["wall"] / many["wall"]
    title = (f"sweep {MISSION.name}: {len(plan.points)} ranges, "
             f"{plan.points[0].scenario.steps} steps, horizon")
    console.print(rich_table(title, cols, cells, left=1))
    console.print(f"speed-up {args.workers} workers over 1: {speedup:.2f}x; simulate "
                  f"in-process {sim_s:.2f} s / run (mean of {len(inproc)})")
    mem_cols = ("rows", "parent MiB", "workers MiB")
    mem = [(str(n), f"{p:.0f}", f"{w:.0f}") for n, p, w in full["memory"]]
    console.print(rich_table("memory (RSS) as rows accumulate, full sweep", mem_cols, mem))
    console.print(f"load average before {load0[0]:.1f}, after {load1[0]:.1f}; "
                  f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
                  f"Python {platform.python_version()}")
    if args.markdown:
        print(markdown(cols, cells, left=1))
        print()
        print(markdown(mem_cols, mem))
    return 0


if __name__ == "__main__":
    sys.exit(main())
