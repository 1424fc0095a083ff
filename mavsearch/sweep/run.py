"""Running a sweep's runs: one headless ``simulate`` per run, on a process pool or Dask.

A worker gets a :class:`Task` (the point's scenario, the seed, the policy)
and returns the run's row for runs.csv as text, formatted in the worker, so
that every backend hands back the very same bytes: floats as ``repr`` (the
shortest text that reads back to the same double), wall time apart.  The
parent keeps only a small window of tasks in flight, so its memory does not
grow with the number of runs.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import signal
import sys
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from typing import Any

import numpy as np

from mavsearch.errors import UsageError
from mavsearch.orphans import die_with_parent
from mavsearch.report import CLASSES
from mavsearch.scenario import Scenario
from mavsearch.simulate import simulate, summary_of

__all__ = ["DaskBackend", "PoolBackend", "Task", "columns", "run_one"]

COVERAGE_GOAL = 0.95  # k95: the first decision step k with coverage >= 95 %


@dataclass(frozen=True)
class Task:
    run: int
    labels: tuple[str, ...]  # the varied values, as typed
    seed: int
    scenario: Scenario
    policy: str
    checkpoints: tuple[int, ...]


Outcome = tuple[Task, list[str] | BaseException]  # a run's row, or what it raised


def columns(keys: Iterable[str], checkpoints: Iterable[int]) -> list[str]:
    """runs.csv's header: the varied keys, then what each run measured (docs/sweeps.md)."""
    return ["run", *keys, "seed", "policy", "steps", "coverage",
            *[f"coverage_k{k}" for k in checkpoints], "k95",
            *[f"captured_{c}" for c in CLASSES], "captured", "mean_capture_step",
            "exchanges", "min_separation_m", "failures", "alive_end", "wall_s"]


def _num(x: float | int | None) -> str:
    if x is None:
        return ""
    return str(x) if isinstance(x, int) else repr(float(x))


def run_one(task: Task) -> list[str]:
    """One run of the sweep, in the worker; its runs.csv row."""
    result = simulate(task.scenario, task.seed, task.policy)
    s = summary_of(result)
    curve = result.coverage_curve
    reached = np.flatnonzero(curve >= COVERAGE_GOAL)
    steps = [c.step for c in result.captures]
    return [
        str(task.run), *task.labels, str(task.seed), task.policy, str(result.steps),
        _num(s["coverage"]),
        *[_num(float(curve[k])) if k < len(curve) else "" for k in task.checkpoints],
        _num(int(reached[0])) if len(reached) else "",
        *[str(s["captured"][c]) for c in CLASSES], str(len(result.captures)),
        _num(float(np.mean(steps))) if steps else "",
        str(s["exchanges"]), _num(s["min_separation_m"]), str(len(s["failures"])),
        str(s["alive_end"]), f"{s['wall_s']:.3f}",
    ]


def _worker_start() -> None:
    # The terminal's Ctrl-C reaches the whole process group: the parent alone decides.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    # A parent killed outright would leave its workers waiting for tasks forever; they hold
    # nothing (the parent writes every row), so they go at once.
    die_with_parent(signal.SIGKILL)


class PoolBackend:
    """A local process pool (the default): ``workers`` processes, each running whole runs."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.description = f"{workers} local process{'es' if workers > 1 else ''}"
        self._pool: ProcessPoolExecutor | None = None
        self._children: list[multiprocessing.process.BaseProcess] = []

    def __enter__(self) -> PoolBackend:
        # fork where it is safe (Linux) is the cheapest start; the workers start here, before
        # the progress bar's thread exists.
        ctx = multiprocessing.get_context("fork" if sys.platform == "linux" else None)
        self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=_worker_start)
        self._pool.submit(int).result()
        self._children = multiprocessing.active_children()  # the workers, to stop on Ctrl-C
        return self

    def results(self, tasks: Iterable[Task]) -> Iterator[Outcome]:
        assert self._pool is not None
        todo = iter(tasks)
        flying: dict[Future[list[str]], Task] = {}

        def fill() -> None:
            for task in todo:
                flying[self._pool.submit(run_one, task)] = task  # type: ignore[union-attr]
                if len(flying) >= 2 * self.workers:
                    break

        fill()
        while flying:
            done, _ = wait(flying, return_when=FIRST_COMPLETED)
            for fut in done:
                task = flying.pop(fut)
                exc = fut.exception()
                yield task, (exc if exc is not None else fut.result())
            fill()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        manager = getattr(pool, "_executor_manager_thread", None)
        if exc_type is not None:  # Ctrl-C or an error: abandon the runs in flight
            pool.shutdown(wait=False, cancel_futures=True)
            for child in self._children:
                if child.is_alive():
                    child.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        if manager is not None:
            # CPython 3.11 wakes every pool's manager thread at exit, through a pipe that a
            # pool broken by a dead worker may have closed already ("Exception ignored ...
            # Bad file descriptor" on stderr).  This pool is shut down: once its manager
            # has ended (a loaded machine may take a moment) there is nothing to wake.
            from concurrent.futures import process

            manager.join(timeout=10.0)
            process._threads_wakeups.pop(manager, None)


_ADDRESS = re.compile(r"^(?:(tcp|tls|ucx|ws|wss)://)?[A-Za-z0-9._\-\[\]:]+:\d{1,5}$")


def check_dask_address(address: str) -> None:
    if address != "local" and not _ADDRESS.match(address):
        raise UsageError(f"--dask: expected 'local' or a scheduler address like "
                         f"tcp://host:8786, got {address!r}")


class DaskBackend:
    """``--dask local`` (a LocalCluster on this machine) or ``--dask tcp://host:8786``.

    The workers must have the same mavsearch installed (``pip install 'mavsearch[dask]'``).
    """

    def __init__(self, address: str, workers: int | None) -> None:
        check_dask_address(address)
        if address != "local" and workers is not None:
            raise UsageError("--workers: a remote Dask cluster has its own workers; "
                             "--workers goes with --dask local or the process pool")
        self.address = address
        self.workers = workers or os.cpu_count() or 1
        self.description = ""
        self._client: Any = None
        self._cluster: Any = None

    def __enter__(self) -> DaskBackend:
        try:
            import distributed
        except ImportError:
            raise UsageError("--dask needs Dask's distributed scheduler: "
                             "pip install 'mavsearch[dask]'") from None
        import logging

        if self.address == "local":
            # The worker processes inherit an ignored SIGINT, so that a terminal's Ctrl-C
            # (sent to the whole process group) reaches only this process, which stops them.
            previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                self._cluster = distributed.LocalCluster(
                    n_workers=self.workers, threads_per_worker=1, processes=True,
                    # A run's error comes back with its future; the cluster's own logs are
                    # noise here (a worker's heartbeat error while the sweep stops, say).
                    dashboard_address=None, silence_logs=logging.CRITICAL)
            finally:
                signal.signal(signal.SIGINT, previous)
            self._client = distributed.Client(self._cluster)
            self.description = f"Dask LocalCluster, {self.workers} workers"
        else:
            try:
                self._client = distributed.Client(self.address, timeout="10s")
            except (OSError, TimeoutError) as exc:
                raise UsageError(f"--dask: cannot reach a Dask scheduler at {self.address} "
                                 f"({exc})") from None
            try:
                self._check_cluster()
            except BaseException:
                self._client.close()
                raise
            self.workers = max(1, sum(self._client.nthreads().values()))
            self.description = f"Dask cluster at {self.address}, {self.workers} threads"
        return self

    def _check_cluster(self) -> None:
        """Every process of a remote cluster must import our package, or the first task
        kills it (the scheduler unpickles tasks too): refuse such a cluster up front."""
        from importlib.util import find_spec

        client = self._client
        specs = {f"scheduler at {self.address}": client.run_on_scheduler(find_spec, "mavsearch")}
        specs.update({f"worker {a}": s for a, s in client.run(find_spec, "mavsearch").items()})
        if len(specs) == 1:
            raise UsageError(f"--dask: the scheduler at {self.address} has no workers")
        for who, spec in specs.items():
            if spec is None:
                raise UsageError(f"--dask: the {who} has no mavsearch: "
                                 f"pip install 'mavsearch[dask]' there")
            if spec.submodule_search_locations is None:  # a module, not our package
                raise UsageError(f"--dask: the {who} imports {spec.origin} as mavsearch, not "
                                 f"our package: start it with --preload mavsearch_launcher "
                                 f"(docs/sweeps.md)")

    def results(self, tasks: Iterable[Task]) -> Iterator[Outcome]:
        from distributed import as_completed

        client = self._client
        todo = iter(tasks)
        flying: dict[Any, Task] = {}
        queue = as_completed()

        def fill() -> None:
            for task in todo:
                fut = client.submit(run_one, task, pure=False)
                flying[fut] = task
                queue.add(fut)
                if len(flying) >= 2 * self.workers:
                    break

        fill()
        for fut in queue:
            task = flying.pop(fut)
            try:
                outcome: list[str] | BaseException = fut.result()
            except Exception as exc:
                outcome = exc
            fut.release()
            yield task, outcome
            fill()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
