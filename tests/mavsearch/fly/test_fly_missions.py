"""Whole searches flown by ``mavsearch fly`` against the emulator over loopback UDP.

Each test starts the emulator (subprocess, free ports, 40x), runs the real CLI
(``python -m mavsearch fly ... --json --out DIR``) and checks the summary, the
timeline and flight.jsonl.  Fidelity is checked against ``simulate`` on the
same scenario and seed.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from emulator_harness import control as emu_control
from emulator_harness import fly_against, start_emulator

from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"
SPEED = 40.0


def variant(tmp: Path, *, steps: int | None = None, faults: str = "") -> Path:
    """demo.toml, shortened and/or with faults appended (both sides read the same file)."""
    text = DEMO.read_text()
    if steps is not None:
        text = text.replace("steps = 120", f"steps = {steps}")
    path = tmp / "scenario.toml"
    path.write_text(text + "\n" + faults)
    load_scenario(path)
    return path


def fly(emulator_factory: Any, scenario: Path, out: Path, *args: str,
        emu_args: tuple[str, ...] = (), timeout: float = 150.0,
        ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """An emulator with the scenario's vehicles at ``SPEED``, flown by ``mavsearch fly``."""
    n = len(load_scenario(scenario).vehicles)
    emu = emulator_factory(*emu_args, vehicles=n, speed=SPEED, scenario=scenario)
    return fly_against(emu, scenario, out, *args, timeout=timeout)


def timeline(out: Path) -> list[dict[str, str]]:
    with (out / "timeline.csv").open() as fh:
        return list(csv.DictReader(fh))


def decisions(records: list[dict[str, Any]]) -> dict[tuple[int, int], tuple[int, int]]:
    return {(r["step"], r["vehicle"]): tuple(r["cell"]) for r in records
            if r["kind"] == "decision"}


def fidelity(records: list[dict[str, Any]], scenario: Path) -> dict[str, float]:
    """Fly's decisions against simulate's on the same scenario and seed."""
    sc = load_scenario(scenario)
    sim = simulate(sc, 0)
    dec = decisions(records)
    n = len(sc.vehicles)
    same = total = 0
    first_diff = first_gap = None
    for k in range(sim.steps - 1):
        for i in range(n):
            if (k, i + 1) not in dec:
                if sim.alive[k, i] and first_gap is None:
                    first_gap = k  # its frame came too late: that agent missed a step
                continue
            total += 1
            ok = dec[(k, i + 1)] == tuple(sim.tracks[k + 1, i, :2])
            same += ok
            if not ok and first_diff is None:
                first_diff = k
    mism = [r["step"] for r in records if r["kind"] == "mismatch"]
    return {"identical": same / total, "decisions": total,
            "first_diff": sim.steps if first_diff is None else first_diff,
            "first_mismatch": min(mism) if mism else sim.steps,
            "first_gap": sim.steps if first_gap is None else first_gap,
            "cell_agreement": 1 - len(mism) / total}


def late_plans(records: list[dict[str, Any]], step_s: float) -> set[tuple[int, int]]:
    """(vehicle, k) whose step-k plan reached the vehicle more than half a step (mission
    time) after step k, or never: the vehicle flew on before it came, so its next frames
    are off plan through no fault of the flight.  Mission time at an upload's wall time
    is read off the step records (decided at k * step_s + lag_s, then the speed factor)."""
    done: dict[tuple[int, int], float] = {}
    last = None
    for r in records:
        if r["kind"] == "step" and r.get("lag_s") is not None:
            last = r
        elif r["kind"] == "upload" and "failed" not in r and last is not None:
            m = (last["step"] * step_s + last["lag_s"]
                 + (r["wall_s"] - last["wall_s"]) * last["speed_factor"])
            done[(r["vehicle"], r["step"])] = m - r["step"] * step_s
    decided = {(r["vehicle"], r["step"]) for r in records if r["kind"] == "decision"}
    return {d for d in decided if done.get(d, math.inf) > 0.5 * step_s}


@pytest.mark.xdist_group("fast-clock-flights")  # see test_fly_paper.py
def test_fidelity_with_local_radio_and_the_emulators_radio_off(emulator_factory: Any,
                                                                tmp_path: Path) -> None:
    out = tmp_path / "out"
    summary, records = fly(emulator_factory, DEMO, out, "--radio", "local",
                           emu_args=("--radio-range", "0"))
    f = summary["fly"]
    assert summary["steps"] == 120
    assert f["missed_frames"] <= 3  # of 360; none on an idle machine, see below
    assert any("radio local" in note for note in f["notes"])  # it says so
    # The emulator's radio is off, yet maps are shared: gated inside the planner.
    assert summary["exchanges"] > 0
    assert not [r for r in records if r["kind"] == "exchange" and r["mode"] != "local"]
    fid = fidelity(records, DEMO)
    print("fidelity (local radio):", fid)
    # Same inputs, same decisions: nothing differs before a vehicle first reported a
    # cell other than its planned one, or first had its frame come after the step
    # was decided (a starved CPU), the two ways flying differs from simulating.
    assert fid["first_diff"] >= min(fid["first_mismatch"], fid["first_gap"])
    # Flown on plan: nearly every frame over the decided cell, wherever the ground
    # station kept pace.  A plan that reached its vehicle late (a starved CPU:
    # late_plans) came after the vehicle had flown on, and its next frames are off
    # plan; those are the machine's, not the flight's.  (After the first frame off plan
    # the searches part, so how much they still agree is chance.)
    late = late_plans(records, 5.0)
    mism = [(r["vehicle"], r["step"]) for r in records if r["kind"] == "mismatch"]
    assert len(mism) == f["cell_mismatch"]
    # A late plan leaves the vehicle off for the next frames while it catches up.
    in_time = [(v, k) for v, k in mism if not {(v, k - j) for j in (1, 2, 3)} & late]
    print(f"mismatches {len(mism)}, {len(in_time)} of them after plans sent in time; "
          f"{len(late)} plans late")
    assert len(in_time) <= 0.05 * 120 * 3
    if fid["first_mismatch"] == fid["first_gap"] == 120:  # exactly on plan: the same search
        sim = simulate(load_scenario(DEMO), 0)
        assert fid["identical"] == 1.0
        assert summary["coverage_curve"] == sim.coverage_curve.tolist()
        assert summary["exchanges"] == int(sim.exchanges.sum())
        assert [(c["target"], c["step"], c["vehicle"]) for c in summary["captures"]] == \
            [(c.target, c.step, c.vehicle) for c in sim.captures]
    for name in ("summary.json", "timeline.csv", "map.png", "coverage.png", "flight.jsonl"):
        assert (out / name).stat().st_size > 0


def test_mesh_radio_blackout_exchanges_stop_and_resume(emulator_factory: Any,
                                                        tmp_path: Path) -> None:
    # demo.toml's R(t): 600 m, 0 from 300 s to 360 s (steps 60-71), 600 m again.
    out = tmp_path / "out"
    summary, records = fly(emulator_factory, DEMO, out)
    rows = timeline(out)
    ex = np.array([int(r["exchanges"]) for r in rows])
    cov = np.array([float(r["coverage"]) for r in rows])
    assert len(rows) == 120
    assert ex[60:72].sum() == 0
    assert ex[:60].sum() > 0 and ex[72:].sum() > 0
    assert np.all(np.diff(cov) >= 0) and cov[71] > cov[59]
    kinds = {r["kind"] for r in records}
    assert {"decision", "upload", "exchange", "telemetry", "link"} <= kinds
    bpm = summary["fly"]["radio_bytes_per_message"]
    assert 0 < bpm < 2 * 192  # compressed: well under raw uint16 counts of 16x12 cells
    # Mesh fidelity is measured, not asserted equal: the radio decides range from true
    # positions, simulate from cell centres; demo's R = 600 m is often an exact tie.
    print("fidelity (mesh radio):", fidelity(records, DEMO))


def test_member_failures_survivors_go_on(emulator_factory: Any, tmp_path: Path) -> None:
    faults = ("[[faults]]\nkind = \"vehicle_failure\"\nvehicle = 1\nat_s = 100.0\n\n"
              "[[faults]]\nkind = \"vehicle_failure\"\nvehicle = 3\nat_s = 200.0\n")
    scen = variant(tmp_path, steps=60, faults=faults)
    summary, records = fly(emulator_factory, scen, tmp_path / "out", "--link-timeout", "1")
    assert summary["steps"] == 60  # never stalled
    failed = {f["vehicle"]: f["time_s"] for f in summary["failures"]}
    assert set(failed) == {1, 3}
    # When each was last heard, on its own clock, as simulate reports the fault time;
    # not when fly gave up on it (--link-timeout later).
    assert failed[1] == pytest.approx(100.0, abs=1.0)
    assert failed[3] == pytest.approx(200.0, abs=1.0)
    assert summary["alive_end"] == 1
    dec = decisions(records)
    assert all((k, 2) in dec for k in range(60))  # the survivor decided every step
    assert not any((k, 1) in dec for k in range(21, 60))
    assert not any((k, 3) in dec for k in range(41, 60))
    cov = summary["coverage_curve"]
    assert cov[-1] > cov[41]  # coverage still rises with one UAV left


# One flight for every way of being lost (the one rule of mavsearch/fly/runner.py):
# vehicle 2's link cut (silent) and vehicle 3 heard 8 s late (its downlink delayed),
# both from 100 s (step 20), back at 200 s and 220 s; and vehicle 1, whose commands
# reach it 0.7 s of its time late from the start, so its camera starts 0.7 s after
# the others': in time all along (lateness counts from each clock at one wall
# instant, the cameras' start, not from each vehicle's first frame).  The faults last
# 100 s and 120 s of vehicle time (2.5 and 3 wall s at 40x) against the rule's wall
# second: a stall of the loaded machine inside them (every link silent, which is no
# time behind) still leaves more than a wall second to find each one.
LOST_AND_BACK = ("[[faults]]\nkind = \"link_cut\"\nvehicle = 2\nstart_s = 100.0\n"
                 "end_s = 200.0\n\n"
                 "[[faults]]\nkind = \"link_latency\"\nvehicle = 3\ndirection = \"up\"\n"
                 "latency_ms = 8000.0\nstart_s = 100.0\nend_s = 220.0\n")
LINK_TIMEOUT_S = 0.5
CAMERA_LATE_MS = 700


@pytest.fixture(scope="module")
def lost_and_back(tmp_path_factory: pytest.TempPathFactory) -> Iterator[
        tuple[dict[str, Any], list[dict[str, Any]]]]:
    """The flight the three tests below read (module scope: flown once)."""
    tmp = tmp_path_factory.mktemp("lost_and_back")
    scen = variant(tmp, steps=60, faults=LOST_AND_BACK)
    emu = start_emulator("--control-port", "0", vehicles=3, speed=SPEED, scenario=scen)
    try:
        emu_control(emu, cmd="latency", vehicle=1, ms=CAMERA_LATE_MS, direction="down")
        yield fly_against(emu, scen, tmp / "out", "--link-timeout", str(LINK_TIMEOUT_S))
    finally:
        code = emu.stop()
    assert code == 0, f"emulator exit code {code}"


def _lost_and_back_events(records: list[dict[str, Any]], vehicle: int) -> list[dict[str, Any]]:
    return [r for r in records if r["kind"] == "link" and r.get("vehicle") == vehicle
            and r["event"] in ("lost", "rejoined")]


@pytest.mark.xdist_group("lost-and-back")  # the module fixture's flight, flown once
def test_link_cut_vehicle_is_lost_then_rejoins(
        lost_and_back: tuple[dict[str, Any], list[dict[str, Any]]]) -> None:
    summary, records = lost_and_back
    print("link events", summary["fly"]["link_events"])  # shown when it fails
    assert summary["steps"] == 60, summary["end_reason"]
    events = _lost_and_back_events(records, 2)
    assert [e["event"] for e in events][:2] == ["lost", "rejoined"], events
    lost, back = events[0], events[1]
    lost_at, back_at = lost["step"], back["step"]
    assert 19 <= lost_at <= back_at <= 50
    # Found while it was out (the rule's wall second after the cut), or, when a stall of
    # the machine took that second, on its return, at the step it is back (then its
    # frames missing since the cut say it was lost).
    assert lost_at < back_at if lost["found"] == "while behind" else lost_at == back_at
    # Silent: last heard at the cut, on its own clock; heard again after it.
    assert lost["reason"] == "silent" and 100.0 - 3.0 <= lost["mission_s"] <= 100.5
    assert back["mission_s"] >= 200.0 - 0.5
    assert summary["failures"] == [] and summary["alive_end"] == 3, summary["fly"]["link_events"]
    dec = decisions(records)
    assert not any((k, 2) in dec for k in range(lost_at + 1, back_at))
    assert any((k, 2) in dec for k in range(back_at, 60))  # it searches again
    v2 = summary["fly"]["vehicles"][1]
    assert v2["lost"] == 1 and v2["rejoined"] == 1
    assert not any("vehicle 2" in n and "behind the swarm" in n
                   for n in summary["fly"]["notes"])  # silent, not late
    # Back, it is the same vehicle, and the swarm still on the mesh.
    assert summary["fly"]["radio"] == "mesh"
    modes = {r["mode"] for r in records if r["kind"] == "exchange"}
    assert modes == {"mesh"}


@pytest.mark.xdist_group("lost-and-back")
def test_a_vehicle_heard_late_is_lost_by_the_same_rule_then_rejoins(
        lost_and_back: tuple[dict[str, Any], list[dict[str, Any]]]) -> None:
    """Vehicle 3 keeps talking, but 8 s of its time late (latency on its downlink, in
    vehicle time: the same at every speed-up): its news is behind the swarm's by more than
    --link-timeout, so it is lost as a silent one is, and back when it is in time again."""
    summary, records = lost_and_back
    print("link events", summary["fly"]["link_events"])  # shown when it fails
    assert summary["steps"] == 60 and summary["end_reason"] == "completed"
    events = _lost_and_back_events(records, 3)
    assert [e["event"] for e in events][:2] == ["lost", "rejoined"], events
    lost, back = events[0], events[1]
    # Far behind (8 s against the link timeout), yet heard all along: late, not silent.
    assert lost["reason"] == "late" and lost["behind_vehicle_s"] > 4.0 > LINK_TIMEOUT_S
    assert 20 <= lost["step"] < back["step"] <= 52
    assert any("vehicle 3" in n and "behind the swarm" in n for n in summary["fly"]["notes"])
    dec = decisions(records)
    # (Lost, its late frames still count for the steps they are in time for, as any
    # lost vehicle's: who flew step k is who sent frame k.)
    assert any((k, 3) in dec for k in range(back["step"], 60))  # it searches again
    v3 = summary["fly"]["vehicles"][2]
    assert v3["lost"] == 1 and v3["rejoined"] == 1
    assert summary["failures"] == [] and summary["alive_end"] == 3


@pytest.mark.xdist_group("lost-and-back")
def test_a_camera_started_late_is_not_a_vehicle_behind(
        lost_and_back: tuple[dict[str, Any], list[dict[str, Any]]]) -> None:
    """Vehicle 1's camera started 0.7 s of its time after the others' (its commands are
    delayed): counted from its first frame its news would read 0.7 s behind, more than
    the 0.5 s link timeout, from step 0.  Counted from its clock at the cameras' start,
    it is in time: never lost, and it never waited for the others' losses."""
    summary, records = lost_and_back
    print("link events", summary["fly"]["link_events"])  # shown when it fails
    assert not _lost_and_back_events(records, 1), summary["fly"]["link_events"]
    assert summary["fly"]["vehicles"][0]["lost"] == 0
    # Nobody lost before the faults began at step 20.
    assert all(e["step"] >= 19 for v in (2, 3) for e in _lost_and_back_events(records, v))
    dec = decisions(records)
    assert sum((k, 1) in dec for k in range(60)) >= 60 - 2  # a starved machine: a frame or two
