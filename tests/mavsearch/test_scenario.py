"""Scenario validation through the real CLI: one line naming file and field, exit 2, no output."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from mavsearch import cli
from mavsearch.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]
MISSIONS = sorted((REPO / "missions").glob("*.toml"))

BASE = """\
name = "base"

[area]
origin_lat = 47.0
origin_lon = 8.0
cell_m = 100.0
width = 10
height = 8

[time]
step_s = 5.0
steps = 4

[planner]
horizon = 3
eta = 0.5
autonomous_weights = [0.3, 0.3, 0.4]
interactive_weights = [0.2, 0.2, 0.2, 0.4]

[sensor]
pd = 0.9
pf = 0.05

[[vehicles]]
start = [1, 0]
heading_deg = 90
speed_mps = 29.0

[[vehicles]]
start = [8, 7]
heading_deg = 270
speed_mps = 29.0

[[targets]]
class = 4
start = [4.5, 4.5]
speed_mps = 0.8
heading_deg = 45

[radio]
schedule = [{ t_s = 0.0, range_m = 300.0 }, { t_s = 10.0, range_m = 0.0 }]
"""

FAULT = '\n[[faults]]\nkind = "vehicle_failure"\nvehicle = 1\nat_s = 10.0\n'


def _edit(old: str, new: str) -> str:
    assert old in BASE, old  # the table below must keep matching the base file
    return BASE.replace(old, new, 1)


# (id, file text, field the message must name)
BAD = [
    ("unknown-top-key", 'colour = "red"\n' + BASE, "colour"),
    ("unknown-area-key", _edit("width = 10", "width = 10\nlength = 3"), "area.length"),
    ("missing-name", _edit('name = "base"\n', ""), "name"),
    ("missing-cell", _edit("cell_m = 100.0\n", ""), "area.cell_m"),
    ("missing-time", _edit("[time]\nstep_s = 5.0\nsteps = 4\n", ""), "time"),
    ("pd-out-of-range", _edit("pd = 0.9", "pd = 1.5"), "sensor.pd"),
    ("pf-above-pd", _edit("pf = 0.05", "pf = 0.95"), "sensor.pf"),
    ("eta-not-a-number", _edit("eta = 0.5", 'eta = "half"'), "planner.eta"),
    ("horizon-zero", _edit("horizon = 3", "horizon = 0"), "planner.horizon"),
    ("steps-zero", _edit("steps = 4", "steps = 0"), "time.steps"),
    ("vehicle-start-outside", _edit("start = [8, 7]", "start = [10, 7]"), "vehicles[1].start"),
    ("vehicle-start-fractional", _edit("start = [1, 0]", "start = [1.5, 0]"),
     "vehicles[0].start"),
    ("target-start-outside", _edit("start = [4.5, 4.5]", "start = [4.5, 9.5]"),
     "targets[0].start"),
    ("weights-not-summing", _edit("[0.3, 0.3, 0.4]", "[0.3, 0.3, 0.3]"),
     "planner.autonomous_weights"),
    ("weights-wrong-length", _edit("[0.2, 0.2, 0.2, 0.4]", "[0.5, 0.5]"),
     "planner.interactive_weights"),
    ("heading-not-45", _edit("heading_deg = 90", "heading_deg = 100"), "vehicles[0].heading_deg"),
    ("vehicle-too-slow", _edit("speed_mps = 29.0", "speed_mps = 5.0"), "vehicles[0].speed_mps"),
    ("class4-without-heading", _edit("heading_deg = 45\n", ""), "targets[0].heading_deg"),
    ("class-out-of-range", _edit("class = 4", "class = 5"), "targets[0].class"),
    ("bad-toml", _edit("width = 10", "width = = 10"), "<toml>"),
    ("schedule-not-increasing", _edit("t_s = 10.0", "t_s = 0.0"), "radio.schedule[1].t_s"),
    ("fault-unknown-vehicle", BASE + FAULT.replace("vehicle = 1", "vehicle = 3"),
     "faults[0].vehicle"),
    ("fault-unknown-kind", BASE + FAULT.replace("vehicle_failure", "meteor"), "faults[0].kind"),
    ("fault-wrong-key", BASE + FAULT.replace("at_s", "start_s"), "faults[0].start_s"),
    ("no-vehicles", BASE[:BASE.index("[[vehicles]]")] + BASE[BASE.index("[[targets]]"):],
     "vehicles"),
    ("weights-nan", _edit("[0.3, 0.3, 0.4]", "[nan, 0.5, 0.5]"),
     "planner.autonomous_weights[0]"),
    ("sweep-nan", _edit("range_m = 0.0 }]", "range_m = 0.0 }]\nsweep_range_m = [0.0, nan]"),
     "radio.sweep_range_m[1]"),
    ("sigma0-huge", _edit("heading_deg = 45\n", "heading_deg = 45\nsigma0_m = 1e308\n"),
     "targets[0].sigma0_m"),
    ("sigma-e-huge", _edit("heading_deg = 45\n", "heading_deg = 45\nsigma_e_m = 1e200\n"),
     "targets[0].sigma_e_m"),
    ("step-huge", _edit("step_s = 5.0", "step_s = 1e300"), "time.step_s"),
    ("vehicles-share-a-start", _edit("start = [8, 7]", "start = [1, 0]"), "vehicles[1].start"),
]


def run_cli(argv: list[str]) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse's own errors
        return int(exc.code or 0)


@pytest.mark.parametrize(("text", "field"), [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_scenario_is_one_line_exit_2_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, field: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    assert run_cli(["simulate", str(path), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert str(path) in lines[0]
    assert f": {field}: " in lines[0], lines[0]
    assert captured.out == ""
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_base_file_of_the_table_is_valid(tmp_path: Path) -> None:
    path = tmp_path / "good.toml"
    path.write_text(BASE + FAULT, encoding="utf-8")
    sc = load_scenario(path)
    assert sc.failure_time(1) == 10.0 and sc.range_at(12.0) == 0.0


def test_missing_file_through_the_installed_entry_point(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    proc = subprocess.run([sys.executable, "-m", "mavsearch", "simulate", str(path)],
                          cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0
    assert str(path) in proc.stderr and "<file>" in proc.stderr


@pytest.mark.parametrize("argv", [["--steps", "0"], ["--policy", "best"], ["--seed", "x"],
                                  ["--range-m", "-1"]])
def test_bad_flags_exit_2(capsys: pytest.CaptureFixture[str], argv: list[str]) -> None:
    assert run_cli(["simulate", str(REPO / "missions" / "demo.toml"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and argv[0] in err[0]


@pytest.mark.parametrize("path", MISSIONS, ids=[p.stem for p in MISSIONS])
def test_bundled_missions_load(path: Path) -> None:
    sc = load_scenario(path)
    assert sc.vehicles and sc.targets
    assert sc.name == path.stem


def test_sweep_mission_has_its_ranges() -> None:
    sc = load_scenario(REPO / "missions" / "paper-5.5-comm-sweep.toml")
    assert sc.sweep_range_m == (0.0, 10_000.0, 20_000.0, 30_000.0, 40_000.0)
    assert sc.with_range(20_000.0).range_at(5000.0) == 20_000.0
