"""Exports against real vehicles: a WPL file loaded with MAVProxy's ``wp load`` into an
emulated vehicle and read back with pymavlink, and a flown demo's output exported
with the airframe its vehicles announced."""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import emulator_factory  # noqa: F401
from mavproxy_harness import MavProxy

from mavsearch import cli
from mavsearch.export.run import load_run
from mavsearch.geo import GridGeo
from mavsearch.scenario import load_scenario

pytest.importorskip("MAVProxy", reason="MAVProxy is not installed (pip install MAVProxy)")


def _rows(path: Path) -> list[list[str]]:
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    return [line.split("\t") for line in lines[1:]]


def _same(got: float, want: str) -> bool:
    w = float(want)
    return (math.isnan(w) and math.isnan(got)) or got == pytest.approx(w, rel=1e-6, abs=1e-6)


@pytest.mark.timeout(180)
def test_mavproxy_wp_loads_the_survey_and_the_vehicle_holds_it(
        emulator_factory: Any, tmp_path: Path) -> None:  # noqa: F811
    out = tmp_path / "survey-{vehicle}.waypoints"
    assert cli.main(["plan", "demo", "--pattern", "lawnmower", "--format", "wpl",
                     "-o", str(out)]) == 0
    wpl = tmp_path / "survey-1.waypoints"
    rows = _rows(wpl)
    emu = emulator_factory("demo", vehicles=3, speed=1.0)  # MAVProxy's timeouts: wall time
    mp = MavProxy(emu.gcs_ports[0], tmp_path)
    try:
        mp.expect(r"^online system 1")
        mp.send(f"wp load {wpl}")
        mp.expect(rf"^Loaded {len(rows)} waypoints from ")
        mp.expect(r"^Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
    finally:
        mp.close()

    gcs = emu.gcs(1)
    gcs.connect()
    items = gcs.download()
    assert items is not None, "the mission MAVProxy uploaded could not be downloaded"
    assert len(items) == len(rows)
    for got, row in zip(items, rows, strict=True):
        seq, _cur, frame, cmd, *params, auto = row
        assert (got.seq, got.frame, got.command, got.autocontinue) == (
            int(seq), int(frame), int(cmd), int(auto))
        assert all(_same(g, w) for g, w in zip(
            (got.param1, got.param2, got.param3, got.param4), params[:4], strict=True))
        if int(frame) in (0, 3):  # global frames: lat/lon as 1e-7 degrees on the wire
            # MAVProxy truncates to 1e-7 degrees (1 cm) rather than rounding.
            assert abs(got.x - float(params[4]) * 1e7) <= 1
            assert abs(got.y - float(params[5]) * 1e7) <= 1
            assert got.z == pytest.approx(float(params[6]))
    assert emu.stop() == 0


@pytest.mark.timeout(300)
def test_a_flown_demo_exports_with_the_vehicles_airframe(tmp_path: Path) -> None:
    out = tmp_path / "fly"
    before = dt.datetime.now(dt.UTC)
    assert cli.main(["demo", "--speed", "50", "--steps", "8", "--json", "--out", str(out)]) == 0
    after = dt.datetime.now(dt.UTC)
    run = load_run(out)
    # When the search began, from flight.jsonl: the KML's and GeoJSON's times count from it.
    assert run.start_utc is not None and before < run.start_utc < after
    # The emulator's vehicles said PX4 fixed-wing in their HEARTBEATs; flight.jsonl kept it.
    assert {n: (a.autopilot, a.mav_type) for n, a in run.airframes.items()} == {
        1: (12, 1), 2: (12, 1), 3: (12, 1)}
    assert [t.number for t in run.uavs] == [1, 2, 3] and all(len(t.xy) == 8 for t in run.uavs)
    assert cli.main(["export", str(out), "--format", "plan"]) == 0
    m = json.loads((out / "uav2.plan").read_text())["mission"]
    assert (m["firmwareType"], m["vehicleType"]) == (12, 1)
    assert cli.main(["export", str(out), "--format", "plan", "--vehicle-type",
                     "multicopter"]) == 0
    assert json.loads((out / "uav2.plan").read_text())["mission"]["vehicleType"] == 2
    for fmt in ("kml", "geojson", "wpl"):
        assert cli.main(["export", str(out), "--format", fmt]) == 0
    doc = json.loads((out / "run.geojson").read_text())
    assert doc["type"] == "FeatureCollection"
    area = next(f for f in doc["features"] if f["properties"]["kind"] == "area")
    written = dt.datetime.fromisoformat(area["properties"]["start_utc"])
    assert abs(written - run.start_utc) < dt.timedelta(milliseconds=1)
    assert "<when>" in (out / "run.kml").read_text()
    # A flight writes no target rows: its captures are placed at the cell they were seen in.
    summary = json.loads((out / "summary.json").read_text())
    placed = sorted((f["properties"]["time_s"], tuple(f["geometry"]["coordinates"][:2]))
                    for f in doc["features"] if f["properties"]["kind"] == "capture")
    geo = GridGeo.from_area(load_scenario("demo").area)
    wanted = sorted((c["time_s"], geo.grid_to_latlon(c["x"], c["y"])[::-1])
                    for c in summary["captures"])
    assert [t for t, _ in placed] == [t for t, _ in wanted]
    for (_, got), (_, want) in zip(placed, wanted, strict=True):
        assert got == pytest.approx(want, abs=1e-7)
