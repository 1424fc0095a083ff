"""The search on bad links: 30 % datagram loss each way on every link, flown whole.

The scenario's own ``link_loss`` faults (both directions, every vehicle, from
mission start to its end) act on the real datagrams in the emulator; fly has
to get its camera frames, map exchanges and mission uploads through them
(docs/reliability.md, "Bad links").  Judged on what the flight did, never on
wall time: the coverage against a clean flight of the same scenario, seed and
speed-up (10x), every decision made, every plan confirmed or superseded, and
the retries reported.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from emulator_harness import fly_against
from test_fly_missions import DEMO, variant

from mavsearch.scenario import load_scenario

# Slower than the other flights (40x): what is judged is the search, and at 40x a
# machine loaded by other work delays each round trip of ours by steps of vehicle
# time (the emulator's clock runs on the wall), whatever fly does about the loss.
SPEED = 10.0


def fly(emulator_factory: Any, scenario: Path, out: Path,
        *args: str) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    n = len(load_scenario(scenario).vehicles)
    emu = emulator_factory(vehicles=n, speed=SPEED, scenario=scenario)
    return fly_against(emu, scenario, out, *args, timeout=600)

LOSS = "".join(f"""
[[faults]]
kind = "link_loss"
vehicle = {v}
direction = "both"
rate = 0.3
""" for v in (1, 2, 3))


def plans_resolved(records: list[dict[str, Any]], vehicle: int, steps: int,
                   tail: int = 3) -> list[int]:
    """The steps of ``vehicle``'s decisions whose plan was neither confirmed (uploaded or
    already held) nor superseded by a later one that was, in the end (the plans of the
    last ``tail`` steps may still be on their way when the search ends)."""
    done = [r["step"] for r in records if r["kind"] == "upload" and r["vehicle"] == vehicle
            and ("items" in r or "skipped" in r)]
    last = max(done, default=-1)
    decided = [r["step"] for r in records if r["kind"] == "decision"
               and r["vehicle"] == vehicle]
    return [k for k in decided if k > last and k < steps - tail]


@pytest.mark.timeout(900)  # two whole missions at 10x: the suite's one slow flight pair
@pytest.mark.xdist_group("fast-clock-flights")  # see test_fly_paper.py
def test_thirty_percent_loss_each_way_on_every_link_for_the_whole_mission(
        emulator_factory: Any, tmp_path: Path) -> None:
    clean, _ = fly(emulator_factory, DEMO, tmp_path / "clean")
    summary, records = fly(emulator_factory, variant(tmp_path, faults=LOSS), tmp_path / "lossy")
    f = summary["fly"]
    print("coverage clean", clean["coverage"], "lossy", summary["coverage"],
          "missed", f["missed_frames"], "radio", f["radio_rebroadcasts"], f["radio_missing"],
          [(v["uploads"], v["uploads_skipped"], v["plans_superseded"], v["upload_retries"],
            v["upload_failures"], v["duplicate_frames"]) for v in f["vehicles"]])
    assert summary["end_reason"] == "completed" and summary["steps"] == 120
    assert summary["coverage"] >= 0.9 * clean["coverage"]
    # Every decision made: frames come through (repeated until acknowledged); a
    # starved machine may lose a few, as on clean links (test_fly_missions.py).
    decided = {(r["step"], r["vehicle"]) for r in records if r["kind"] == "decision"}
    assert len(decided) >= 3 * 120 - 3 and f["missed_frames"] <= 3
    assert not [r for r in records if r["kind"] == "link" and r.get("event") == "lost"]
    assert not any("camera" in note for note in f["notes"])  # no camera taken for absent
    for v in f["vehicles"]:
        assert plans_resolved(records, v["vehicle"], 120) == []
        assert v["uploads"] > 0 and v["status"] == "done"
        assert v["upload_retries"] > 0  # the loss was there, and was paid for
    assert f["radio_rebroadcasts"] > 0  # and the maps were sent again where lost
    assert summary["exchanges"] >= 0.8 * clean["exchanges"]
