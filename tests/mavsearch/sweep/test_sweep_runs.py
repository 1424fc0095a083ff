"""Running a sweep for real: the same rows on the pool and on Dask, streamed rows that survive
SIGKILL, --resume that runs only what is missing, Ctrl-C that stops cleanly."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavsearch.simulate import simulate
from mavsearch.sweep.plan import build_plan, parse_vary
from mavsearch.sweep.run import Task, columns, run_one

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"
SMALL = ["--vary", "radio.range_m=0,300", "--vary", "planner.horizon=2,3", "--steps", "16"]


def sweep(out: Path, *extra: str, seeds: int = 2, check: bool = True,
          args: list[str] = SMALL) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([sys.executable, "-m", "mavsearch", "sweep", str(DEMO), *args,
                           "--seeds", str(seeds), "--out", str(out), *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def rows(path: Path) -> list[dict[str, str]]:
    """runs.csv by run index, without the wall time (the only thing a machine changes)."""
    with path.open(newline="") as f:
        out = [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(f)]
    return sorted(out, key=lambda r: int(r["run"]))


def test_a_row_is_what_simulate_measured_in_process() -> None:
    plan = build_plan(DEMO, [parse_vary("radio.range_m=300")], seeds=1, steps=16)
    point = plan.points[0]
    row = run_one(Task(0, point.labels, 1, point.scenario, point.policy, plan.checkpoints))
    result = simulate(point.scenario, 1, "horizon")
    r = dict(zip(columns(plan.keys, plan.checkpoints), row, strict=True))
    assert [r["radio.range_m"], r["seed"], r["policy"], r["steps"]] == ["300", "1", "horizon",
                                                                        "16"]
    assert float(r["coverage"]) == result.coverage_curve[-1]  # repr reads back the same double
    assert [float(r[f"coverage_k{k}"]) for k in plan.checkpoints] == [
        result.coverage_curve[k] for k in plan.checkpoints]
    assert int(r["captured"]) == len(result.captures) >= 1
    assert float(r["mean_capture_step"]) == sum(c.step for c in result.captures) / len(
        result.captures)
    assert int(r["exchanges"]) == result.total_exchanges
    assert float(r["min_separation_m"]) == result.min_separation_m


def test_the_pool_and_a_dask_local_cluster_give_the_same_rows(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    pool = sweep(tmp_path / "pool", "--workers", "2")
    dask = sweep(tmp_path / "dask", "--dask", "local")
    assert "2 local processes" in pool.stderr and "Dask LocalCluster" in dask.stderr
    a, b = rows(tmp_path / "pool" / "runs.csv"), rows(tmp_path / "dask" / "runs.csv")
    assert len(a) == 8 and [r["run"] for r in a] == [str(i) for i in range(8)]
    assert a == b
    assert len({r["coverage"] for r in a}) > 1  # the runs differ from one another


def _count_rows(path: Path) -> int:
    try:
        return path.read_bytes().count(b"\n") - 1
    except FileNotFoundError:
        return -1


def _start(out: Path, seeds: int, backend: tuple[str, ...] = ("--workers", "2")
           ) -> subprocess.Popen[str]:
    # A session of its own: signals go to the sweep and its workers, as from a terminal.
    return subprocess.Popen([sys.executable, "-m", "mavsearch", "sweep", str(DEMO), *SMALL,
                             "--seeds", str(seeds), *backend, "--out", str(out)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)


def _wait_rows(proc: subprocess.Popen[str], path: Path, n: int) -> None:
    deadline = time.monotonic() + 240
    while _count_rows(path) < n:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the sweep wrote no rows"
        time.sleep(0.02)


def _group_gone(pgid: int) -> bool:
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.1)
    return False


SEEDS = 12  # 48 runs: seconds of work left when the kill comes after the first rows


def test_sigkill_keeps_finished_rows_and_resume_runs_only_the_rest(tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    sweep(whole, seeds=SEEDS)
    out = tmp_path / "killed"
    proc = _start(out, SEEDS)
    _wait_rows(proc, out / "runs.csv", 3)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert _group_gone(proc.pid)
    kept = rows(out / "runs.csv")
    assert 3 <= len(kept) < 4 * SEEDS, "killed mid-way"
    resumed = sweep(out, "--resume", seeds=SEEDS)
    assert f"{4 * SEEDS - len(kept)} to run" in resumed.stderr
    assert rows(out / "runs.csv") == rows(whole / "runs.csv")
    assert (out / "summary.csv").exists() and (out / "coverage_time.png").exists()


def _children_of(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # gone meanwhile
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.skipif(sys.platform != "linux", reason="parent-death signal: Linux only")
def test_workers_do_not_outlive_a_parent_killed_outright(tmp_path: Path) -> None:
    out = tmp_path / "parent-killed"
    proc = _start(out, SEEDS)
    _wait_rows(proc, out / "runs.csv", 1)
    workers = _children_of(proc.pid)
    assert len(workers) >= 2, workers  # the pool's two workers (and its resource tracker)
    os.kill(proc.pid, signal.SIGKILL)  # the sweep alone, not its process group
    proc.wait(timeout=30)
    assert _group_gone(proc.pid), "a worker outlived its sweep"


def test_resume_needs_the_same_plan_and_cuts_a_torn_last_row(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    sweep(out)
    again = sweep(out, check=False)
    assert again.returncode == 2 and "add --resume" in again.stderr
    other = sweep(out, "--resume", seeds=3, check=False)
    assert other.returncode == 2 and "holds a different sweep (seeds was 2, now 3)" in other.stderr
    assert other.stderr.count("\n") == 1
    full = (out / "runs.csv").read_bytes()
    cut = full.rstrip(b"\n").rfind(b"\n") + 1
    (out / "runs.csv").write_bytes(full[:cut + 20])  # a kill in the middle of the last row
    resumed = sweep(out, "--resume")
    assert "1 to run" in resumed.stderr
    assert rows(out / "runs.csv") == rows_of(full)
    done = sweep(out, "--resume")  # complete: nothing runs, the summary is written again
    assert "to run" not in done.stderr and "summary.csv" in done.stdout


def rows_of(data: bytes) -> list[dict[str, str]]:
    reader = csv.DictReader(data.decode().splitlines())
    return sorted(({k: v for k, v in r.items() if k != "wall_s"} for r in reader),
                  key=lambda r: int(r["run"]))


@pytest.mark.parametrize("backend", [("--workers", "2"), ("--dask", "local")],
                         ids=["pool", "dask"])
def test_ctrl_c_stops_cleanly_and_says_how_to_resume(tmp_path: Path,
                                                     backend: tuple[str, ...]) -> None:
    if backend[0] == "--dask":
        pytest.importorskip("distributed")
    out = tmp_path / "sweep"
    proc = _start(out, SEEDS, backend)
    _wait_rows(proc, out / "runs.csv", 2)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert "--resume" in err.splitlines()[-1]
    assert _group_gone(proc.pid), "workers left behind"
    data = (out / "runs.csv").read_bytes()
    assert data.endswith(b"\n")  # no torn row
    done = len(rows(out / "runs.csv"))
    assert done < 4 * SEEDS
    resumed = sweep(out, "--resume", seeds=SEEDS)
    assert f"{4 * SEEDS - done} to run" in resumed.stderr
    assert len(rows(out / "runs.csv")) == 4 * SEEDS


def test_a_worker_killed_mid_sweep_is_exit_1_and_resume_finishes(tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    proc = _start(out, SEEDS)
    _wait_rows(proc, out / "runs.csv", 2)
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children").read_text().split()
    os.kill(int(children[0]), signal.SIGKILL)  # a worker, as the OOM killer would
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and "--resume" in err.splitlines()[-1]
    assert _group_gone(proc.pid)
    done = len(rows(out / "runs.csv"))
    assert done < 4 * SEEDS
    resumed = sweep(out, "--resume", seeds=SEEDS)
    assert f"{4 * SEEDS - done} to run" in resumed.stderr


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_a_dask_cluster_started_with_the_preload_gives_the_same_rows(tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    dask = Path(sys.executable).parent / "dask"
    if not dask.exists():
        pytest.skip("the dask command is not installed beside this Python")
    address = f"tcp://127.0.0.1:{_free_tcp_port()}"
    logs = tmp_path / "worker.log"
    # Started from bin/, beside pymavlink's mavsearch.py: the preload makes them import ours.
    sched = subprocess.Popen([str(dask), "scheduler", "--host", "127.0.0.1", "--port",
                              address.rsplit(":", 1)[1], "--dashboard-address", ":0",
                              "--preload", "mavsearch_launcher"], start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    with logs.open("w") as log:
        worker = subprocess.Popen([str(dask), "worker", address, "--nthreads", "1",
                                   "--no-dashboard", "--preload", "mavsearch_launcher"],
                                  start_new_session=True, stdout=log, stderr=log)
    try:
        deadline = time.monotonic() + 120
        while "Registered to" not in logs.read_text():
            assert worker.poll() is None and sched.poll() is None, logs.read_text()
            assert time.monotonic() < deadline, "the worker never joined"
            time.sleep(0.2)
        args = ["--vary", "radio.range_m=0,300", "--steps", "8"]
        out = tmp_path / "sweep"
        proc = sweep(out, "--dask", address, seeds=2, args=args)
        assert "Dask cluster at" in proc.stderr
        plan = build_plan(DEMO, [parse_vary("radio.range_m=0,300")], seeds=2, steps=8)
        header = columns(plan.keys, plan.checkpoints)
        here = []
        for r in plan.runs:
            p = plan.points[r.point]
            row = run_one(Task(r.index, p.labels, r.seed, p.scenario, p.policy, plan.checkpoints))
            here.append({k: v for k, v in zip(header, row, strict=True) if k != "wall_s"})
        assert rows(out / "runs.csv") == here
    finally:
        for p in (worker, sched):
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=60)
