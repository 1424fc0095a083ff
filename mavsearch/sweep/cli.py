"""``mavsearch sweep SCENARIO --vary KEY=V1,V2,... --seeds N``: many seeded headless runs.

Exit status: 0 when every run of the plan has its row and the summary is
written; 1 when some runs failed (their rows are missing: ``--resume``
retries them); 2 for bad input, before anything runs; 130 after Ctrl-C
(finished runs kept, ``--resume`` finishes the sweep).  docs/sweeps.md.
"""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from mavsearch import argtypes
from mavsearch.resources import check_memory, run_bytes
from mavsearch.scenario import MAX_STEPS
from mavsearch.simulate import POLICIES
from mavsearch.sweep.collect import print_table, read_rows, summarise, write_summary
from mavsearch.sweep.plan import Plan, build_plan, parse_vary
from mavsearch.sweep.run import DaskBackend, PoolBackend, Task, check_dask_address
from mavsearch.sweep.store import RunStore

EXAMPLES = """\
examples:
  mavsearch sweep paper-5.5-comm-sweep --vary radio.range_m=0,10000,20000,30000,40000 --seeds 20
  mavsearch sweep demo --vary planner.policy=horizon,random,lawnmower --seeds 10 --dask local
  mavsearch sweep demo --vary planner.horizon=2,3,4 --vary vehicles.count=1,2,3 --seeds 5
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario file, or a bundled scenario's name")
    parser.add_argument("--vary", action="append", required=True, metavar="KEY=V1,V2,...",
                        help="a dotted scenario key and its values (radio.range_m, "
                             "planner.horizon, sensor.pd, planner.policy, vehicles.count, ...); "
                             "repeat for a cross product")
    parser.add_argument("--seeds", type=argtypes.integer(1, 1_000_000), required=True, metavar="N",
                        help="seeds 0..N-1 for every point")
    parser.add_argument("--policy", choices=POLICIES, default=None,
                        help="decision policy of every run (default horizon)")
    parser.add_argument("--steps", type=argtypes.integer(1, MAX_STEPS), default=None,
                        help="decision steps per run (default: the scenario's)")
    where = parser.add_mutually_exclusive_group()
    where.add_argument("--workers", type=argtypes.integer(1, 1024), default=None, metavar="K",
                       help="local worker processes (default: one per core)")
    where.add_argument("--dask", default=None, metavar="ADDRESS|local",
                       help="run on Dask: 'local' starts a LocalCluster, tcp://host:8786 uses "
                            "a running scheduler (pip install 'mavsearch[dask]')")
    parser.add_argument("--out", type=Path, default=None,
                        help="results directory (default out/sweep-<scenario>)")
    parser.add_argument("--resume", action="store_true",
                        help="run only the runs that DIR/runs.csv does not hold yet")


def _resume_command() -> str:
    argv = ["mavsearch", *sys.argv[1:]] if sys.argv and sys.argv[1:2] == ["sweep"] else None
    if argv is None:
        return "the same mavsearch sweep command with --resume"
    if "--resume" not in argv:
        argv.append("--resume")
    return shlex.join(argv)


def _tasks(plan: Plan, done: set[int]) -> list[Task]:
    return [Task(r.index, plan.points[r.point].labels, r.seed, plan.points[r.point].scenario,
                 plan.points[r.point].policy, plan.checkpoints)
            for r in plan.runs if r.index not in done]


def run(args: argparse.Namespace) -> int:
    varies = [parse_vary(text) for text in args.vary]
    if args.dask is not None:
        check_dask_address(args.dask)
    plan = build_plan(args.scenario, varies, args.seeds, args.policy, args.steps)
    if args.dask is None or args.dask == "local":  # a remote cluster has its own memory
        biggest = max(plan.points, key=lambda p: run_bytes(p.scenario))
        where = ", ".join(f"{k}={v}" for k, v in zip(plan.keys, biggest.labels, strict=True))
        check_memory(biggest.scenario, what=f"a run of the sweep ({where})")
    out = args.out if args.out is not None else Path("out") / f"sweep-{Path(args.scenario).stem}"
    store = RunStore(out, plan)
    store.check(args.resume)  # read only: nothing is written before the backend is up
    total = len(plan.runs)
    todo = _tasks(plan, store.done)

    failed: list[tuple[Task, BaseException]] = []
    if todo:
        backend = (DaskBackend(args.dask, args.workers) if args.dask is not None
                   else PoolBackend(args.workers or os.cpu_count() or 1))
        try:
            with backend, store:
                store.open()
                print(f"sweep {plan.points[0].scenario.name}: {total} runs "
                      f"({len(plan.points)} points x {plan.seeds} seeds), {len(todo)} to run "
                      f"on {backend.description}; rows stream to {store.runs_path}",
                      file=sys.stderr)
                _drive(backend, todo, store, failed, total)
        except KeyboardInterrupt:
            print(f"\nmavsearch sweep: interrupted; {len(store.done)} of {total} runs are in "
                  f"{store.runs_path}. To finish: {_resume_command()}", file=sys.stderr)
            return 130
        except BrokenProcessPool:
            print(f"mavsearch sweep: a worker process died (killed? out of memory?); "
                  f"{len(store.done)} of {total} runs are in {store.runs_path}. To finish: "
                  f"{_resume_command()}", file=sys.stderr)
            return 1
    if failed:
        task, exc = failed[0]
        where = ", ".join(f"{k}={v}" for k, v in zip(plan.keys, task.labels, strict=True))
        print(f"mavsearch sweep: {len(failed)} of {total} runs failed (first: run {task.run}, "
              f"{where}, seed {task.seed}: {type(exc).__name__}: {exc}); the others are in "
              f"{store.runs_path}. To retry the failed runs: {_resume_command()}",
              file=sys.stderr)
        return 1
    return _collect(plan, store)


def _drive(backend: PoolBackend | DaskBackend, todo: list[Task], store: RunStore,
           failed: list[tuple[Task, BaseException]], total: int) -> None:
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
               TextColumn("left"), TimeRemainingColumn())
    with Progress(*columns, console=Console(file=sys.stderr)) as bar:
        task_id = bar.add_task("runs", total=total, completed=len(store.done), rate="")
        for task, outcome in backend.results(todo):
            if isinstance(outcome, BaseException):
                failed.append((task, outcome))
            else:
                store.append(outcome)
            bar.advance(task_id)
            speed = bar.tasks[0].speed
            bar.update(task_id, rate=f"{speed * 60:.1f} runs/min" if speed else "")


def _collect(plan: Plan, store: RunStore) -> int:
    from mavsearch.sweep.plots import write_plots

    rows = read_rows(store.runs_path)
    points = summarise(plan, rows)
    summary = store.out / "summary.csv"
    write_summary(summary, plan, points)
    pictures = write_plots(store.out, plan, points)
    print_table(plan, points, f"sweep {plan.points[0].scenario.name}: {len(rows)} runs")
    print(f"written to {store.out}: runs.csv, summary.csv, "
          f"{', '.join(p.name for p in pictures)}")
    return 0
