"""The headless driver and its CLI: determinism, coverage bound, outputs, failures, radio range."""

from __future__ import annotations

import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import matplotlib.image
import numpy as np
import pytest

from mavsearch import cli
from mavsearch.report import plots
from mavsearch.scenario import Fault, load_scenario
from mavsearch.simulate import simulate

REPO = Path(__file__).resolve().parents[2]
DEMO = REPO / "missions" / "demo.toml"
PAPER = REPO / "missions" / "paper-5.2-moving-targets.toml"
SWEEP = REPO / "missions" / "paper-5.5-comm-sweep.toml"


def cli_json(*argv: str) -> dict[str, Any]:
    proc = subprocess.run([sys.executable, "-m", "mavsearch", "simulate", *argv, "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120, check=True)
    lines = proc.stdout.splitlines()
    assert len(lines) == 1, "--json prints exactly one object"
    return json.loads(lines[0])


def test_same_seed_same_output_up_to_wall_time() -> None:
    a = cli_json(str(DEMO), "--seed", "4", "--steps", "40")
    b = cli_json(str(DEMO), "--seed", "4", "--steps", "40")
    c = cli_json(str(DEMO), "--seed", "5", "--steps", "40")
    assert a.pop("wall_s") >= 0 and b.pop("wall_s") >= 0
    c.pop("wall_s")
    assert a == b
    assert a != c
    for key in ("scenario", "seed", "policy", "steps", "coverage", "coverage_curve", "captured",
                "targets", "exchanges", "min_separation_m"):
        assert key in a
    assert set(a["captured"]) == set(a["targets"]) == {"1", "2", "3", "4"}
    assert a["steps"] == len(a["coverage_curve"]) == 40


@pytest.mark.parametrize("policy", ["horizon", "greedy", "random", "lawnmower"])
def test_coverage_monotone_and_under_the_physical_bound(policy: str) -> None:
    sc = load_scenario(DEMO)
    r = simulate(sc, seed=1, policy=policy, steps=80)
    k = np.arange(r.steps)
    n, cells = len(sc.vehicles), sc.area.width * sc.area.height
    assert np.all(r.coverage_curve <= n * (k + 1) / cells + 1e-12)  # N·(k+1) cells at most
    assert np.all(np.diff(r.coverage_curve) >= 0)
    assert r.coverage_curve[0] == pytest.approx(n / cells)  # distinct start cells
    assert r.coverage_curve[-1] == pytest.approx(np.count_nonzero(r.observations) / cells)
    # Tracks are one legal move per step and stay inside the area.
    step = np.abs(np.diff(r.tracks[:, :, :2], axis=0)).max(axis=2)
    assert np.all(step == 1)
    assert r.tracks[..., 0].min() >= 0 and r.tracks[..., 0].max() < sc.area.width


def test_out_writes_the_report_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    assert cli.main(["simulate", str(DEMO), "--steps", "30", "--seed", "2", "--out", str(out),
                     "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == [
        "coverage.png", "map.png", "scenario.toml", "summary.json", "timeline.csv", "tracks.csv"]
    assert json.loads((out / "summary.json").read_text()) == printed
    for png in ("map.png", "coverage.png"):
        img = matplotlib.image.imread(out / png)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert img[..., :3].std() > 0.05  # not a blank canvas
    with (out / "timeline.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 30
    assert [float(r["coverage"]) for r in rows] == pytest.approx(printed["coverage_curve"],
                                                                 abs=1e-6)
    assert sum(int(r["exchanges"]) for r in rows) == printed["exchanges"]
    last = rows[-1]
    assert {c: int(last[f"captured_{c}"]) for c in "1234"} == printed["captured"]
    assert {int(r["alive"]) for r in rows} == {3}
    assert float(rows[0]["range_m"]) == 600.0
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no temporary left behind


def test_out_into_an_existing_directory_replaces_only_our_files(tmp_path: Path) -> None:
    from mavsearch.simulate import summary_of, write_outputs

    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    (out / "summary.json").write_text("old")
    r = simulate(load_scenario(DEMO), seed=0, steps=200)  # beyond the scenario's 120 steps
    write_outputs(r, out)
    assert (out / "notes.txt").read_text() == "mine"
    assert json.loads((out / "summary.json").read_text())["steps"] == 200
    assert summary_of(r)["coverage_curve"][-1] == r.coverage_curve[-1]
    assert r.world is not None and r.world.tracks.shape[0] == 201  # targets keep moving
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_failing_writer_leaves_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    def broken(*_: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(plots, "plot_coverage", broken)
    assert cli.main(["simulate", str(DEMO), "--steps", "5", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "disk full" in err[0]
    assert list(tmp_path.iterdir()) == []


def test_out_that_is_a_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    target = tmp_path / "taken"
    target.write_text("x")
    assert cli.main(["simulate", str(DEMO), "--steps", "5", "--out", str(target)]) == 2
    assert "--out" in capsys.readouterr().err
    assert target.read_text() == "x"


def test_human_output_is_a_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["simulate", str(DEMO), "--steps", "10"]) == 0
    out = capsys.readouterr().out
    assert "coverage" in out and "captured class 4" in out and "exchanges" in out


def test_failed_uav_stops_observing_sharing_and_moving() -> None:
    sc = load_scenario(DEMO)
    sc = dataclasses.replace(sc, faults=(Fault("vehicle_failure", 2, 50.0),))
    r = simulate(sc, seed=3, steps=60)
    dead_from = 10  # 50 s / 5 s
    assert r.alive[:dead_from, 1].all() and not r.alive[dead_from:, 1].any()
    assert r.alive[:, [0, 2]].all()
    assert (r.tracks[dead_from:, 1] == r.tracks[dead_from, 1]).all()  # it no longer moves
    cells = sc.area.width * sc.area.height
    assert np.all(np.diff(r.coverage_curve[dead_from - 1:]) <= 2 / cells + 1e-12)
    # Only two agents talk after the failure: at most one pair, two fusions.
    assert r.exchanges[dead_from:].max() <= 2
    assert r.captures == [c for c in r.captures if c.vehicle != 2 or c.step < dead_from]
    from mavsearch.simulate import summary_of

    s = summary_of(r)
    assert s["failures"] == [{"vehicle": 2, "time_s": 50.0}] and s["alive_end"] == 2


def test_no_exchanges_without_radio_and_all_pairs_with_unlimited_range() -> None:
    sc = load_scenario(DEMO)
    zero = simulate(sc.with_range(0.0), seed=0, steps=60)
    assert (zero.exchanges == 0).all()
    assert zero.modes.get("interactive", 0) == 0
    via_cli = cli_json(str(DEMO), "--steps", "60", "--range-m", "0")
    assert via_cli["exchanges"] == zero.total_exchanges
    r = simulate(sc.with_range(float("inf")), seed=0, steps=30)
    n = len(sc.vehicles)
    assert (r.exchanges == n * (n - 1)).all()


def test_the_demo_blackout_shows_in_the_timeline() -> None:
    sc = load_scenario(DEMO)  # R = 0 from 300 s to 360 s
    r = simulate(sc, seed=0, steps=80)
    blackout = (r.time_s >= 300) & (r.time_s < 360)
    assert (r.range_m[blackout] == 0).all() and (r.range_m[~blackout] == 600).all()
    assert (r.exchanges[blackout] == 0).all()
    assert r.exchanges[~blackout].sum() > 0


SEEDS = range(4)


def test_horizon_captures_more_targets_than_random() -> None:
    # The paper's target-driven weights (Tables 3-4) on the §5.2 setup, trimmed to 1500 s.
    sc = load_scenario(PAPER)
    caught = {p: sum(len(simulate(sc, s, p, steps=150).captures) for s in SEEDS)
              for p in ("horizon", "random")}
    assert caught["horizon"] > caught["random"], caught


def test_horizon_covers_more_than_random() -> None:
    # The paper's coverage-driven weights (Tables 5-6, §5.5) at R = 10 km, trimmed to 1500 s.
    sc = load_scenario(SWEEP).with_range(10_000.0)
    cover = {p: [simulate(sc, s, p, steps=150).coverage_curve[-1] for s in SEEDS]
             for p in ("horizon", "random")}
    assert np.mean(cover["horizon"]) > np.mean(cover["random"]), cover


def test_min_separation_is_the_closest_approach_of_live_uavs() -> None:
    sc = load_scenario(DEMO)
    r = simulate(sc, seed=1, steps=60)
    centres = (r.tracks[:, :, :2] + 0.5) * sc.area.cell_m
    closest = min(
        float(np.hypot(*(centres[k, i] - centres[k, j])))
        for k in range(r.steps)
        for i in range(r.n_uavs)
        for j in range(i + 1, r.n_uavs)
        if r.alive[k, i] and r.alive[k, j]
    )
    assert r.min_separation_m == pytest.approx(closest)
    far = max(float(np.hypot(*(centres[k, 0] - centres[k, 1]))) for k in range(r.steps))
    assert r.min_separation_m < far


def test_timeline_alive_column_follows_failures(tmp_path: Path) -> None:
    text = DEMO.read_text() + '\n[[faults]]\nkind = "vehicle_failure"\nvehicle = 3\nat_s = 50.0\n'
    scen = tmp_path / "fail.toml"
    scen.write_text(text)
    assert cli.main(["simulate", str(scen), "--steps", "20", "--out", str(tmp_path / "o")]) == 0
    with (tmp_path / "o" / "timeline.csv").open() as fh:
        alive = [int(row["alive"]) for row in csv.DictReader(fh)]
    assert alive == [3] * 10 + [2] * 10  # 50 s / 5 s steps


def test_neighbours_in_range_decide_with_the_interactive_weights() -> None:
    sc = load_scenario(DEMO)
    other = dataclasses.replace(
        sc, planner=dataclasses.replace(sc.planner, interactive_weights=(0.0, 1.0, 0.0, 0.0))
    )
    for a, b in ((sc, other), (sc.with_range(0.0), other.with_range(0.0))):
        ra, rb = simulate(a, seed=0, steps=40), simulate(b, seed=0, steps=40)
        same = np.array_equal(ra.tracks, rb.tracks)
        if a.range_at(0.0) == 0.0:
            assert same  # alone, only the autonomous weights count
        else:
            assert not same and ra.modes.get("interactive", 0) > 0


MISSIONS = REPO / "missions"


def _safety_runs() -> list[tuple[str, float | None, str]]:
    """(mission, R or None for its own schedule, algorithm): every R > 0 of the §5.5 sweep."""
    sweep = load_scenario(SWEEP).sweep_range_m
    runs: list[tuple[str, float | None, str]] = [
        ("paper-5.5-comm-sweep.toml", r, alg) for r in sweep if r > 0 for alg in ("improved",)]
    runs += [(m.name, None, "improved") for m in sorted(MISSIONS.glob("*.toml"))
             if m.name != "paper-5.5-comm-sweep.toml" and not m.name.startswith("bench-")]
    runs += [("paper-5.5-comm-sweep.toml", 20_000.0, "paper"), ("demo.toml", None, "paper")]
    return runs


@pytest.mark.parametrize(("mission", "range_m", "algorithm"), _safety_runs())
def test_uavs_in_radio_range_never_come_closer_than_the_safe_distance(
        mission: str, range_m: float | None, algorithm: str) -> None:
    sc = load_scenario(MISSIONS / mission)
    sc = dataclasses.replace(sc, planner=sc.planner.with_algorithm(algorithm))
    if range_m is not None:
        sc = sc.with_range(range_m)
    safe = sc.planner.min_safe_distance_m
    assert safe > 0
    steps = min(sc.steps, 120)
    in_range = 0
    for seed in range(2):
        r = simulate(sc, seed=seed, steps=steps)
        in_range += r.modes.get("interactive", 0)
        if r.min_separation_in_range_m is not None:
            assert r.min_separation_in_range_m >= safe, (mission, range_m, seed)
    assert in_range > 0, "no UAV ever heard another: the rule was never exercised"


def test_close_approaches_out_of_range_are_counted_and_reported() -> None:
    # R = 0: nobody hears anybody, the rule cannot bind; the count says how often UAVs met.
    sc = load_scenario(DEMO).with_range(0.0)
    sc = dataclasses.replace(sc, planner=dataclasses.replace(sc.planner, min_safe_distance_m=150.0))
    r = simulate(sc, seed=0, steps=120)
    assert r.min_separation_in_range_m is None
    centres = r.tracks[:, :, :2] * sc.area.cell_m
    close = sum(
        float(np.hypot(*(centres[k, i] - centres[k, j]))) < 150.0
        for k in range(r.steps) for i in range(r.n_uavs) for j in range(i + 1, r.n_uavs))
    assert r.close_out_of_range == close
    from mavsearch.simulate import summary_of
    s = summary_of(r)
    assert s["close_out_of_range"] == close and s["min_separation_in_range_m"] is None
