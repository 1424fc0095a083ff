"""The paper's §5.3 and §5.4 missions flown over MAVLink (multicopters, 100x).

Trimmed with ``--steps`` to just past the events they are about; everything
else is the mission file as it is.  The emulator plays the schedule (R(t),
failures) on its own mission clock; fly only sees what comes over the wire.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_harness import fly_against

from mavsearch.scenario import load_scenario

REPO = Path(__file__).resolve().parents[3]
MISSIONS = REPO / "missions"
SPEED = 100.0
# Flights at 100x want a core between fly and the emulator: under xdist's
# loadgroup they run one after another (with the demo fidelity flight), never
# side by side.
pytestmark = pytest.mark.xdist_group("fast-clock-flights")


def fly_paper(emulator_factory: Any, scenario: Path, out: Path,
              steps: int) -> tuple[dict[str, Any], list[dict[str, Any]], list[dict[str, str]]]:
    n = len(load_scenario(scenario).vehicles)
    emu = emulator_factory("--vehicle-type", "multicopter", vehicles=n, speed=SPEED,
                           scenario=scenario)
    summary, records = fly_against(emu, scenario, out, "--steps", str(steps), timeout=240)
    with (out / "timeline.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    return summary, records, rows


@pytest.mark.timeout(300)
def test_paper_5_3_exchanges_stop_while_r_is_zero_and_resume(emulator_factory: Any,
                                                              tmp_path: Path) -> None:
    # R: 20 km, 10 km from 1500 s, 20 km from 2000 s, 0 from 3500 s, 20 km from 4500 s.
    summary, _records, rows = fly_paper(
        emulator_factory, MISSIONS / "paper-5.3-comm-dynamics.toml", tmp_path / "out", 470)
    assert summary["steps"] == 470 and summary["failures"] == []
    r = np.array([float(x["range_m"]) for x in rows])
    ex = np.array([int(x["exchanges"]) for x in rows])
    cov = np.array([float(x["coverage"]) for x in rows])
    assert (r[150:200] == 10_000).all() and (r[350:450] == 0).all() and (r[450:] == 20_000).all()
    assert ex[350:450].sum() == 0  # the radio carries nothing at R = 0
    assert ex[:350].sum() > 0 and ex[450:].sum() > 0  # and resumes when R recovers
    assert np.all(np.diff(cov) >= 0) and cov[449] > cov[349]  # the search goes on alone


@pytest.mark.timeout(300)
def test_paper_5_4_two_members_die_the_survivors_go_on(emulator_factory: Any,
                                                       tmp_path: Path) -> None:
    # UAV 1 dies at 1500 s, UAV 3 at 3500 s.
    summary, records, rows = fly_paper(
        emulator_factory, MISSIONS / "paper-5.4-member-failure.toml", tmp_path / "out", 400)
    assert summary["steps"] == 400  # never stalled
    failed = {f["vehicle"]: f["time_s"] for f in summary["failures"]}
    assert set(failed) == {1, 3} and summary["alive_end"] == 2
    assert failed[1] == pytest.approx(1500.0, abs=10.0)
    assert failed[3] == pytest.approx(3500.0, abs=10.0)
    decided: dict[int, set[int]] = {}
    for rec in records:
        if rec["kind"] == "decision":
            decided.setdefault(rec["vehicle"], set()).add(rec["step"])
    assert max(decided[1]) < 150 and max(decided[3]) < 350
    flew = {}
    for rec in records:
        if rec["kind"] == "step":
            for i, a in enumerate(rec["alive"]):
                if a:
                    flew.setdefault(i + 1, set()).add(rec["step"])
    lost = {r["vehicle"] for r in records if r["kind"] == "link" and r.get("event") == "lost"}
    for survivor in (2, 4):
        # They go on to the end: never lost, and every step whose frame came is decided.
        # (How many frames come in time at 100x is the machine's: a starved CPU reads a
        # frame after its step was decided without it; that is counted, not asserted.)
        assert survivor not in lost
        assert decided[survivor] == flew[survivor]
        assert max(decided[survivor]) >= 350  # after the second death too
        print(f"survivor {survivor}: decided {len(decided[survivor])} of 400 steps")
    # At 100x fly asks positions at 250 a wall second, 2.5 Hz of vehicle time, and gets them.
    asked = {r["vehicle"]: r for r in records
             if r["kind"] == "link" and r.get("event") == "position stream" and "hz" in r}
    assert set(asked) == {1, 2, 3, 4}
    assert all(r["accepted"] and r["hz"] == pytest.approx(2.5, rel=0.1) for r in asked.values())
    times = [r["vehicle_s"] for r in records if r["kind"] == "telemetry" and r["vehicle"] == 2]
    per_s = (len(times) - 1) / (times[-1] - times[0])
    assert 2.0 < per_s < 3.0, per_s
    alive = np.array([int(x["alive"]) for x in rows])
    # A dead vehicle never flies a step again; the living fly (a starved CPU may drop
    # one from a step's row, never add one).
    assert alive[151:].max() <= 3 and alive[351:].max() <= 2
    assert alive[140:150].max() == 4 and alive[160:340].max() == 3 and alive[360:].max() == 2
