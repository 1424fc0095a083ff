"""``mavsearch report DIR`` and the exit-status table, without a flight (no sockets).

The flights that write real logs and compare the rebuilt report with them are in
test_fly_outcomes.py; here the log is written by hand, record by record.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavsearch.cli import main
from mavsearch.errors import UsageError
from mavsearch.fly.cli import (
    EXIT_COMPLETED,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    EXIT_VEHICLES_LOST,
    exit_status,
)
from mavsearch.fly.replay import KILLED, read_log, rebuild
from mavsearch.scenario import load_scenario
from mavsearch.simulate import SimResult, write_outputs

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"


def test_exit_status_tells_a_script_how_the_search_ended() -> None:
    assert exit_status({"end_reason": "completed"}) == EXIT_COMPLETED == 0
    assert exit_status({"end_reason": "all vehicles lost"}) == EXIT_VEHICLES_LOST == 3
    assert exit_status({"end_reason": "interrupted"}) == EXIT_INTERRUPTED == 4
    assert exit_status({"end_reason": "internal error"}) == EXIT_INTERNAL_ERROR == 5
    assert exit_status({"end_reason": KILLED}) != 0  # never 0 for a search not completed


def _step(k: int, alive: list[bool], coverage: float, observed: list[list[int]],
          captures: list[list[Any]] | None = None) -> dict[str, Any]:
    return {"kind": "step", "wall_s": 1.0 + k, "step": k, "mission_s": 5.0 * k, "alive": alive,
            "cells": [[1, k], [14, k], [8, 11]], "headings": [2, 2, 0], "exchanges": 2,
            "range_m": 600.0, "coverage": coverage, "observed": observed,
            "captures": captures or [], "mismatch": 0, "missed": 0,
            "status": ["searching"] * 3, "speed_factor": 40.0, "step_wall_s": 1.0 + k,
            "lag_s": 0.5}


def _log(tmp: Path, *, end: bool, tail_dead: bool = False) -> Path:
    recs: list[dict[str, Any]] = [
        {"kind": "begin", "wall_s": 0.0, "vehicles": 3},
        {"kind": "run", "wall_s": 0.5, "scenario_file": str(DEMO),
         "scenario_toml": DEMO.read_text(), "origin": [47.397742, 8.545594], "seed": 0,
         "policy": "horizon", "radio": "mesh", "dispatch": "mission", "steps": 120,
         "vehicles": [{"vehicle": i, "url": f"udpin:127.0.0.1:{14550 + i}", "sysid": i,
                       "autopilot": "PX4"} for i in (1, 2, 3)]},
        _step(0, [True] * 3, 0.05, [[1, 1, 0], [2, 14, 0], [3, 8, 11]]),
        {"kind": "decision", "wall_s": 1.1, "vehicle": 1, "step": 0, "mode": "interactive"},
        _step(1, [True, False, True], 0.08, [[1, 1, 1], [3, 8, 11]], [[0, 2, 1, 1.5, 1.5]]),
        {"kind": "link", "wall_s": 2.2, "event": "lost", "vehicle": 2, "step": 1,
         "report": True},
    ]
    if tail_dead:
        recs.append(_step(2, [False] * 3, 0.08, []))
    if end:
        recs.append({"kind": "end", "wall_s": 3.0, "end_reason": "completed",
                     "interrupted": False, "cell_mismatch": 0, "missed_frames": 1,
                     "speed_factor": 40.0, "vehicles": [], "radio_bytes_per_message": 90.0,
                     "radio_late": 0, "radio_garbage": 0})
    path = tmp / "flight.jsonl"
    text = "".join(json.dumps(r) + "\n" for r in recs)
    path.write_text(text + ('{"kind": "telem' if not end else ""))  # a torn last line
    return path


def test_a_killed_flight_is_rebuilt_from_the_steps_its_log_holds(tmp_path: Path) -> None:
    sim, summary = rebuild(read_log(_log(tmp_path, end=False, tail_dead=True)))
    assert summary["steps"] == summary["steps_flown"] == 2  # the dead step at the end is not
    assert summary["last_step_flown"] == 1
    assert summary["coverage_curve"] == [0.05, 0.08]
    assert [(c["target"], c["step"], c["vehicle"]) for c in summary["captures"]] == [(0, 1, 1)]
    assert summary["end_reason"] == KILLED and summary["fly"]["interrupted"]
    assert summary["alive_end"] == 2 and summary["modes"] == {"interactive": 1}
    assert [e["event"] for e in summary["fly"]["link_events"]] == ["lost"]
    # Each observed cell's footprint counted once per observation (demo: radius 0).
    assert int(sim.observations.sum()) == 5 and sim.observations[1, 0] == 1


def test_a_later_flight_in_the_same_log_is_the_one_reported(tmp_path: Path) -> None:
    path = _log(tmp_path, end=True)
    first = path.read_text()
    path.write_text(first + first.replace('"coverage": 0.08', '"coverage": 0.09'))
    _sim, summary = rebuild(read_log(path))
    assert summary["coverage_curve"] == [0.05, 0.09]
    assert summary["end_reason"] == "completed"


def test_report_of_no_search_is_one_line_and_exit_2(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["report", str(tmp_path / "nowhere")]) == 2
    (tmp_path / "flight.jsonl").write_text('{"kind": "begin", "wall_s": 0}\n')
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("mavsearch report: error: ") for line in err)
    assert "no search in it" in err[1]
    assert not (tmp_path / "summary.json").exists()
    with pytest.raises(UsageError, match="line 1 is not JSON"):
        (tmp_path / "flight.jsonl").write_text("nonsense\n{}\n")
        read_log(tmp_path / "flight.jsonl")


def test_a_zero_step_report_draws_readable_pictures_without_warnings(tmp_path: Path) -> None:
    sc = load_scenario(DEMO)
    n = len(sc.vehicles)
    sim = SimResult(sc, 0, "horizon", 0, np.zeros((0, n, 3), dtype=np.int64),
                    np.zeros((0, n), dtype=bool), np.zeros(0), np.zeros(0, dtype=np.int64),
                    np.zeros(0), np.zeros((sc.area.width, sc.area.height), dtype=np.int64),
                    [], None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_outputs(sim, tmp_path / "out")
    for name in ("map.png", "coverage.png"):
        assert (tmp_path / "out" / name).stat().st_size > 0
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["steps"] == 0
