"""Whole short searches through broken links.

Each flies the demo (shortened) with ``mavsearch fly`` against the emulator
over loopback UDP, the faults acting on the real datagrams (the scenario's
``[[faults]]``, or the control port), and checks what flying controls: every
decision the live vehicles could make was made, the others never waited for
a missing one, what came back rejoined, and the report says what happened and
when.  docs/reliability.md, "Bad links", has the figures of the longer runs.
Flown at 10x (test_fly_loss.SPEED), so a loaded machine's scheduling does not
stand in for the faults.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from emulator_harness import fly_against
from test_fly_loss import SPEED, fly, plans_resolved
from test_fly_missions import decisions, variant

STEPS = 40


def flight_with(emulator_factory: Any, tmp_path: Path, faults: str, *args: str,
                steps: int = STEPS) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    return fly(emulator_factory, variant(tmp_path, steps=steps, faults=faults),
               tmp_path / "out", *args)  # at test_fly_loss.SPEED (10x)


def link_events(records: list[dict[str, Any]], vehicle: int) -> list[tuple[str, int]]:
    return [(r["event"], r["step"]) for r in records if r["kind"] == "link"
            and r.get("vehicle") == vehicle and r["event"] in ("lost", "rejoined")]


@pytest.mark.xdist_group("fast-clock-flights")
def test_half_a_second_of_jittered_latency_and_one_percent_corruption(
        emulator_factory: Any, tmp_path: Path) -> None:
    faults = "".join(f"""
[[faults]]
kind = "link_latency"
vehicle = {v}
latency_ms = 500.0
jitter_ms = 200.0

[[faults]]
kind = "link_corrupt"
vehicle = {v}
rate = 0.01
""" for v in (1, 2, 3))
    (tmp_path / "clean").mkdir()
    clean, _ = flight_with(emulator_factory, tmp_path / "clean", "")
    summary, records = flight_with(emulator_factory, tmp_path, faults)
    f = summary["fly"]
    print("coverage clean", clean["coverage"], "slow", summary["coverage"],
          [(v["uploads"], v["plans_superseded"], v["upload_retries"], v["upload_failures"])
           for v in f["vehicles"]])
    assert summary["end_reason"] == "completed" and summary["steps"] == STEPS
    assert len(decisions(records)) >= 3 * STEPS - 3 and f["missed_frames"] <= 3
    assert not [e for v in (1, 2, 3) for e in link_events(records, v)]  # nobody lost
    assert sum(v["garbage"] for v in f["vehicles"]) > 0  # the corruption, counted
    # No vehicle stalls: an upload here takes more than a step (a round trip is a
    # fifth of one), so newer plans supersede older ones, but none fails, and
    # the search covers nearly what it covers on clean links.
    # Before the round-trip estimate 5 uploads failed here; with both cores busy one or
    # two may still run out of tries, and their plans are superseded (checked below).
    failures = [v["upload_failures"] for v in f["vehicles"]]
    assert sum(failures) <= 2, failures
    for v in f["vehicles"]:
        assert plans_resolved(records, v["vehicle"], STEPS, tail=6) == []
    assert summary["coverage"] >= 0.75 * clean["coverage"]  # measured 84-95 %


@pytest.mark.parametrize(("end_s", "steps"), [(120.0, STEPS), (200.0, 50)],
                         ids=["60 s, found on return", "140 s, lost while silent"])
@pytest.mark.xdist_group("fast-clock-flights")
def test_every_link_cut_at_once_then_restored_everyone_searches_again(
        emulator_factory: Any, tmp_path: Path, end_s: float, steps: int) -> None:
    # From 60 s of mission time (step 12) nothing passes either way on any link.
    # No clock says time goes by while every link is silent: after ALL_SILENT_WALL_S
    # (10 wall s, 100 s of mission at 10x) fly calls them lost while they are silent
    # (the 140 s cut); a shorter silence is found when each vehicle speaks again, by
    # the jump of its own clock (the 60 s cut).  Either way each vehicle's loss and
    # rejoin are reported with their mission times.
    faults = "".join(f"""
[[faults]]
kind = "link_cut"
vehicle = {v}
start_s = 60.0
end_s = {end_s}
""" for v in (1, 2, 3))
    summary, records = flight_with(emulator_factory, tmp_path, faults, "--link-timeout", "1",
                                   steps=steps)
    assert summary["end_reason"] == "completed" and summary["steps"] == steps
    assert summary["failures"] == [] and summary["alive_end"] == 3
    # The steps of the cut were flown by nobody: rows with alive 0, never a stall.
    by_step = {r["step"]: r for r in records if r["kind"] == "step"}
    dark = [k for k, r in by_step.items() if not any(r["alive"])]
    cut_steps = int(end_s // 5)
    assert dark and min(dark) >= 12 and max(dark) <= cut_steps + 2
    dec = decisions(records)
    back = max(dark) + 1
    reported = summary["fly"]["link_events"]
    for v in (1, 2, 3):
        ev = [e for e in reported if e["vehicle"] == v and e["event"] in ("lost", "rejoined")]
        assert [e["event"] for e in ev] == ["lost", "rejoined"], ev
        lost, rejoined = ev
        # When: last heard just before the cut, heard again just after it.
        assert 60.0 - 3.0 <= lost["mission_s"] <= 60.0 + 0.5, lost
        assert end_s - 0.5 <= rejoined["mission_s"] <= end_s + 10.0, rejoined
        facts = summary["fly"]["vehicles"][v - 1]
        assert (facts["lost"], facts["rejoined"]) == (1, 1)
        after = range(back, steps)
        assert sum((k, v) in dec for k in after) >= len(after) - 2  # all search again
        assert plans_resolved(records, v, steps) == []
    # Back together, they share maps again (the radio carries their snapshots).
    assert sum(int(r["fusions"]) for r in records if r["kind"] == "exchange"
               and r["step"] >= back) > 0
    assert summary["coverage_curve"][-1] > summary["coverage_curve"][back]


@pytest.mark.xdist_group("fast-clock-flights")
def test_a_vehicle_failing_while_its_uploads_struggle_the_others_fly_on(
        emulator_factory: Any, tmp_path: Path) -> None:
    # Vehicle 2's link loses 40 % each way, so an upload to it takes a good part of
    # every step; it dies at 102.5 s, in the middle of a step (and of an upload).
    faults = """
[[faults]]
kind = "link_loss"
vehicle = 2
rate = 0.4

[[faults]]
kind = "vehicle_failure"
vehicle = 2
at_s = 102.5
"""
    summary, records = flight_with(emulator_factory, tmp_path, faults, "--link-timeout", "1")
    assert summary["end_reason"] == "completed" and summary["steps"] == STEPS
    failed = {f["vehicle"]: f["time_s"] for f in summary["failures"]}
    # The report gives when it was last heard: through 40 % loss that may be a few
    # of its messages before it died (seen: 100.5 s), never after.
    assert set(failed) == {2} and 102.5 - 5.0 <= failed[2] <= 102.5 + 1.5
    dec = decisions(records)
    # The others never waited for it (a starved machine may miss a frame or two).
    assert sum((k, 1) in dec and (k, 3) in dec for k in range(STEPS)) >= STEPS - 2
    assert not any((k, 2) in dec for k in range(22, STEPS))
    lost = [r for r in records if r["kind"] == "link" and r.get("event") == "lost"]
    # Lost after --link-timeout and at least a wall second (10 s of mission at 10x).
    assert [r["vehicle"] for r in lost] == [2] and 20 <= lost[0]["step"] <= 26


@pytest.mark.xdist_group("fast-clock-flights")
def test_duplicated_and_reordered_datagrams_on_every_link(emulator_factory: Any,
                                                          control: Any, tmp_path: Path) -> None:
    scen = variant(tmp_path, steps=STEPS)
    emu = emulator_factory("--control-port", "0", vehicles=3, speed=SPEED,
                           scenario=scen)
    for v in (1, 2, 3):
        # A third of all datagrams twice; 0-0.4 s of latency reorders them.
        control(emu, cmd="duplicate", vehicle=v, rate=0.33)
        control(emu, cmd="latency", vehicle=v, ms=200, jitter_ms=200)
    summary, records = fly_against(emu, scen, tmp_path / "out")
    f = summary["fly"]
    assert summary["end_reason"] == "completed" and summary["steps"] == STEPS
    assert len(decisions(records)) >= 3 * STEPS - 3 and f["missed_frames"] <= 3
    assert sum(v["duplicate_frames"] for v in f["vehicles"]) > 0  # kept once, counted
    counters = control(emu, cmd="counters")["links"]
    assert all(c["duplicated_up"] > 0 and c["duplicated_down"] > 0 for c in counters.values())
    for v in (1, 2, 3):
        assert plans_resolved(records, v, STEPS) == []
