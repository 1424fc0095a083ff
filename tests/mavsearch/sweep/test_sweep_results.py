"""A sweep's results: k95 per run, summary.csv's means and 95 % intervals, the table, the PNGs."""

from __future__ import annotations

import csv
import math
import statistics

import matplotlib.image
import numpy as np
import pytest
from scipy import stats

from mavsearch.simulate import simulate
from mavsearch.sweep.collect import Stat, print_table, read_rows, summarise, write_summary
from mavsearch.sweep.plan import build_plan, parse_vary
from mavsearch.sweep.plots import PICTURES, write_plots
from mavsearch.sweep.run import Task, run_one
from mavsearch.sweep.store import RunStore

TINY = """
name = "tiny"
[area]
origin_lat = 47.0
origin_lon = 8.0
cell_m = 100.0
width = 6
height = 4
[time]
step_s = 5.0
steps = 40
[[vehicles]]
start = [0, 0]
heading_deg = 0
max_turn_deg = 135
speed_mps = 29.0
[[vehicles]]
start = [5, 3]
heading_deg = 180
max_turn_deg = 135
speed_mps = 29.0
[[targets]]
class = 2
start = [2.5, 1.5]
sigma0_m = 150.0
[[targets]]
class = 1
start = [4.5, 2.5]
speed_mps = 1.0
heading_deg = 90
"""


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """A 2-point x 4-seed sweep of the tiny mission, run in-process and stored as the CLI does."""
    tmp = tmp_path_factory.mktemp("sweep")
    path = tmp / "tiny.toml"
    path.write_text(TINY)
    plan = build_plan(path, [parse_vary("vehicles.count=1,2")], seeds=4, policy="random")
    store = RunStore(tmp / "out", plan)
    store.check(resume=False)
    with store:
        store.open()
        for r in plan.runs:
            p = plan.points[r.point]
            store.append(run_one(Task(r.index, p.labels, r.seed, p.scenario, p.policy,
                                      plan.checkpoints)))
    return plan, store.out


def test_k95_is_the_first_step_with_95_percent_coverage(swept: tuple) -> None:
    plan, out = swept
    by_run = {int(r["run"]): r for r in read_rows(out / "runs.csv")}
    reached = 0
    for r in plan.runs:
        p = plan.points[r.point]
        curve = simulate(p.scenario, r.seed, p.policy).coverage_curve
        hits = np.flatnonzero(curve >= 0.95)
        expect = str(hits[0]) if len(hits) else ""
        assert by_run[r.index]["k95"] == expect
        reached += bool(len(hits))
    assert 0 < reached < len(plan.runs)  # some runs of the tiny mission reach 95 %, not all


def test_summary_holds_the_mean_and_95_percent_interval_per_point(swept: tuple,
                                                                  capsys: pytest.CaptureFixture[str]
                                                                  ) -> None:
    plan, out = swept
    runs = read_rows(out / "runs.csv")
    points = summarise(plan, runs)
    write_summary(out / "summary.csv", plan, points)
    with (out / "summary.csv").open(newline="") as f:
        summary = list(csv.DictReader(f))
    assert [s["vehicles.count"] for s in summary] == ["1", "2"]
    for s in summary:
        mine = [r for r in runs if r["vehicles.count"] == s["vehicles.count"]]
        assert int(s["runs"]) == len(mine) == 4
        for metric in ("coverage", "exchanges", "captured", "k95"):
            x = [float(r[metric]) for r in mine if r[metric] != ""]
            if len(x) < 2:
                continue
            half = stats.t.ppf(0.975, len(x) - 1) * statistics.stdev(x) / math.sqrt(len(x))
            assert float(s[f"{metric}_mean"]) == pytest.approx(statistics.mean(x))
            assert float(s[f"{metric}_ci95"]) == pytest.approx(half)
        assert int(s["k95_runs"]) == sum(r["k95"] != "" for r in mine)
    one, two = points
    assert one.stats["exchanges"].mean == 0 < two.stats["exchanges"].mean  # alone: no one to hear
    print_table(plan, points, "tiny")
    table = capsys.readouterr().out
    assert "vehicles.count" in table and "±" in table and len(table.splitlines()) >= 6


def test_the_pictures_are_drawn(swept: tuple) -> None:
    plan, out = swept
    paths = write_plots(out, plan, summarise(plan, read_rows(out / "runs.csv")))
    assert [p.name for p in paths] == list(PICTURES)
    for p in paths:
        img = matplotlib.image.imread(p)
        assert img.shape[0] > 200 and img.shape[1] > 300
        assert img[..., :3].std() > 0.05  # not a blank canvas


def test_interval_edge_cases() -> None:
    assert Stat.of([]).n == 0 and math.isnan(Stat.of([]).mean)
    assert Stat.of([2.0]).mean == 2.0 and math.isnan(Stat.of([2.0]).half)
    assert Stat.of([3.0, 3.0, 3.0]).half == 0.0
