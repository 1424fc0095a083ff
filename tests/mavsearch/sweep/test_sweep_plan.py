"""The sweep's plan: --vary keys applied through the scenario schema, bad input refused first."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

from mavsearch import cli
from mavsearch.errors import UsageError
from mavsearch.sweep.plan import build_plan, parse_vary, split_values

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"


def test_values_are_toml_split_outside_brackets() -> None:
    assert split_values("[0.0, 1.0, 0.0],[0.3,0.3,0.4]") == ["[0.0, 1.0, 0.0]", "[0.3,0.3,0.4]"]
    assert split_values("'a,b', c") == ["'a,b'", "c"]
    v = parse_vary("x.y=1, 2.5,inf,true,horizon,[1, 2]")
    assert v.labels == ("1", "2.5", "inf", "true", "horizon", "[1, 2]")
    assert v.values[:2] == (1, 2.5) and isinstance(v.values[0], int)
    assert math.isinf(v.values[2]) and v.values[3] is True
    assert v.values[4] == "horizon" and v.values[5] == [1, 2]


def test_the_cross_product_is_built_and_every_value_lands_in_its_scenario() -> None:
    plan = build_plan(DEMO, [parse_vary("radio.range_m=0,inf"),
                             parse_vary("vehicles.count=1,3"),
                             parse_vary("planner.policy=random,greedy")], seeds=3, steps=7)
    assert [p.labels for p in plan.points[:3]] == [("0", "1", "random"), ("0", "1", "greedy"),
                                                   ("0", "3", "random")]
    assert len(plan.points) == 8 and len(plan.runs) == 24
    first, last = plan.points[0], plan.points[-1]
    assert first.scenario.range_at(1e6) == 0.0 and math.isinf(last.scenario.range_at(0.0))
    assert len(first.scenario.vehicles) == 1 and len(last.scenario.vehicles) == 3
    assert (first.policy, last.policy) == ("random", "greedy")
    assert all(p.scenario.steps == 7 for p in plan.points)
    # Seed-major: a sweep stopped early has every point at the first seeds.
    assert [(r.index, r.point, r.seed) for r in plan.runs[7:10]] == [(7, 7, 0), (8, 0, 1),
                                                                     (9, 1, 1)]
    assert plan.checkpoints[-1] == 6


def test_list_fields_apply_to_every_entry_or_to_one() -> None:
    every = build_plan(DEMO, [parse_vary("vehicles.speed_mps=40")], seeds=1).points[0]
    one = build_plan(DEMO, [parse_vary("vehicles[1].speed_mps=40")], seeds=1).points[0]
    assert [v.speed_mps for v in every.scenario.vehicles] == [40.0, 40.0, 40.0]
    assert [v.speed_mps for v in one.scenario.vehicles] == [29.0, 40.0, 29.0]
    pd = build_plan(DEMO, [parse_vary("sensor.pd=0.6,0.8")], seeds=1)
    assert [p.scenario.sensor.pd for p in pd.points] == [0.6, 0.8]
    weights = build_plan(DEMO, [parse_vary(
        "planner={autonomous_weights=[0.0,1.0,0.0], interactive_weights=[0.0,0.5,0.0,0.5]},"
        "{horizon=4}")], seeds=1).points
    assert weights[0].scenario.planner.autonomous_weights == (0.0, 1.0, 0.0)
    assert weights[0].scenario.planner.interactive_weights == (0.0, 0.5, 0.0, 0.5)
    assert weights[0].scenario.planner.horizon == 3  # the fields not named stay as in the file
    assert weights[1].scenario.planner.horizon == 4
    assert weights[1].scenario.planner.autonomous_weights == (0.3, 0.3, 0.4)


def test_the_checkpoints_spread_over_the_longest_mission() -> None:
    plan = build_plan(DEMO, [parse_vary("time.steps=50,120")], seeds=1)
    assert plan.checkpoints == tuple(range(5, 120, 6))
    with pytest.raises(UsageError, match="both set the policy"):
        build_plan(DEMO, [parse_vary("planner.policy=random")], seeds=1, policy="greedy")


@pytest.mark.parametrize(("vary", "named"), [
    ("planner.horizn=2", "planner.horizn: unknown key"),
    ("planner.horizon=2.5", "planner.horizon: must be an integer"),
    ("sensor.pd=1.5", "sensor.pd: must be <= 1"),
    ("sensor.pd=0.01", "sensor.pf: false-alarm probability"),
    ("vehicles.count=4", "the scenario lists 3"),
    ("vehicles[3].speed_mps=30", "vehicles has 3 entries"),
    ("planner.policy=best", "must be one of horizon"),
    ("radio.range_m=-1,100", "range_m: must be >= 0"),
    ("sensor.pd.x=1", "sensor.pd is not a table"),
    ("planner.horizon=2,2", "value 2 given twice"),
    ("planner..horizon=2", "not a dotted key"),
    ("planner.horizon", "expected KEY=V1,V2"),
])
def test_bad_keys_and_values_are_one_line_and_exit_2_before_anything_runs(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], vary: str, named: str) -> None:
    out = tmp_path / "sweep"
    assert cli.main(["sweep", str(DEMO), "--vary", "planner.eta=0.5,0.6", "--vary", vary,
                     "--seeds", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and named in err, err
    assert not out.exists()


@pytest.mark.parametrize(("argv", "named"), [
    (["--dask", "not an address"], "--dask: expected 'local'"),
    (["--dask", "tcp://127.0.0.1:8786", "--workers", "2"], "not allowed with argument"),
    (["--seeds", "0"], "--seeds: must be >= 1"),
    (["--policy", "best"], "invalid choice"),
])
def test_bad_flags_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                          argv: list[str], named: str) -> None:
    out = tmp_path / "sweep"
    argv = ["sweep", str(DEMO), "--vary", "planner.horizon=2", "--seeds", "1",
            "--out", str(out), *argv]
    try:
        status = cli.main(argv)
    except SystemExit as exc:  # argparse's own errors
        status = int(exc.code or 0)
    assert status == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_dask_missing_says_which_extra_to_install(
        tmp_path: Path, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    out = tmp_path / "sweep"
    assert cli.main(["sweep", str(DEMO), "--vary", "planner.horizon=2", "--seeds", "1",
                     "--steps", "3", "--dask", "local", "--out", str(out)]) == 2
    assert "pip install 'mavsearch[dask]'" in capsys.readouterr().err
    assert not out.exists()


def test_resume_refuses_a_changed_scenario_file(tmp_path: Path) -> None:
    from mavsearch.sweep.store import RunStore

    scenario = tmp_path / "demo.toml"
    scenario.write_text(DEMO.read_text())
    varies = [parse_vary("planner.horizon=2,3")]
    store = RunStore(tmp_path / "out", build_plan(scenario, varies, seeds=2))
    store.check(resume=False)
    with store:
        store.open()  # sweep.json and the header, as a sweep killed before its first row
    RunStore(tmp_path / "out", build_plan(scenario, varies, seeds=2)).check(resume=True)
    scenario.write_text(DEMO.read_text().replace("pd = 0.9", "pd = 0.8"))
    with pytest.raises(UsageError, match="file changed since"):
        RunStore(tmp_path / "out", build_plan(scenario, varies, seeds=2)).check(resume=True)
