"""A task fly runs for the whole flight fails: the search stops with its own exit status.

The failing task is the ground-station heartbeat of a Runner whose heartbeat raises (a
stand-in for a bug); everything after it is fly's own: the stop, the end record in
flight.jsonl, the summary's end reason and the exit status of the README's table.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from emulator_harness import free_udp_ports

from mavsearch.fly.cli import EXIT_INTERNAL_ERROR, exit_status, say_internal_error
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.link import parse_vehicles
from mavsearch.fly.report import fly_summary
from mavsearch.fly.runner import INTERNAL_ERROR, FlyOptions, Runner
from mavsearch.scenario import load_scenario

REPO = Path(__file__).resolve().parents[3]


class BrokenHeartbeat(Runner):
    async def _gcs_heartbeat(self) -> None:
        await asyncio.sleep(0.05)
        raise ZeroDivisionError("a bug")


def test_a_failed_background_task_ends_the_search_as_an_internal_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sc = load_scenario(REPO / "missions" / "demo.toml")
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in free_udp_ports(len(sc.vehicles)))
    # No vehicle answers: without the failure fly would wait the whole connect timeout.
    options = FlyOptions(scenario=sc, endpoints=parse_vehicles(urls), connect_timeout_s=600.0)
    log = FlightLog(tmp_path / "flight.jsonl")
    runner = BrokenHeartbeat(options, log)
    loop = asyncio.new_event_loop()
    try:
        result = loop.run_until_complete(asyncio.wait_for(runner.run(), 120.0))
    finally:
        loop.close()
    log.close()
    assert result.end_reason == INTERNAL_ERROR
    assert runner.internal_error is not None and "ZeroDivisionError" in runner.internal_error
    assert any("the ground-station heartbeat failed" in n for n in result.notes)
    summary = fly_summary(runner)
    assert summary["end_reason"] == INTERNAL_ERROR
    assert exit_status(summary) == EXIT_INTERNAL_ERROR == 5
    ends = [json.loads(line) for line in (tmp_path / "flight.jsonl").read_text().splitlines()
            if json.loads(line)["kind"] == "end"]
    assert [e["end_reason"] for e in ends] == [INTERNAL_ERROR]
    # The one stderr line fly's CLI leaves (fly/cli.py run): a report is named only
    # when --out wrote one.
    say_internal_error(runner, "fly", str(tmp_path))
    say_internal_error(runner, "fly", None)
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 2 and all(x.startswith("mavsearch fly: internal error: ") and
                                   "ZeroDivisionError" in x for x in lines)
    assert lines[0].endswith(f"the search stopped (report written to {tmp_path})")
    assert lines[1].endswith("the search stopped")
