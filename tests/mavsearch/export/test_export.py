"""mavsearch export and mavsearch plan: files other tools read, parsed back and checked."""

from __future__ import annotations

import csv
import datetime as dt
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavsearch import cli
from mavsearch.core.solvers import Lawnmower
from mavsearch.export.route import turning_points
from mavsearch.export.run import load_run
from mavsearch.geo import GridGeo
from mavsearch.scenario import load_scenario

KML = {"k": "http://www.opengis.net/kml/2.2", "gx": "http://www.google.com/kml/ext/2.2"}
PLAN_KEYS = {"fileType", "version", "groundStation", "mission", "geoFence", "rallyPoints"}
MISSION_KEYS = {"version", "firmwareType", "vehicleType", "plannedHomePosition", "items",
                "cruiseSpeed", "hoverSpeed"}
ITEM_KEYS = {"autoContinue", "command", "doJumpId", "frame", "params", "type"}
NAV_KEYS = {"AMSLAltAboveTerrain", "Altitude", "AltitudeMode"}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("export") / "demo"
    assert cli.main(["simulate", "demo", "--steps", "60", "--out", str(out), "--json"]) == 0
    return out


def _export(run_dir: Path, *argv: str) -> int:
    return cli.main(["export", str(run_dir), *argv])


def _track_rows(run_dir: Path) -> list[dict[str, str]]:
    with (run_dir / "tracks.csv").open() as f:
        return list(csv.DictReader(f))


def test_run_directory_holds_tracks_and_the_scenario(run_dir: Path) -> None:
    rows = _track_rows(run_dir)
    sc = load_scenario("demo")
    assert len(rows) == 60 * (len(sc.vehicles) + len(sc.targets))
    first = [r for r in rows if r["step"] == "0" and r["kind"] == "uav"]
    assert [(float(r["x"]), float(r["y"])) for r in first] == [
        (v.start[0] + 0.5, v.start[1] + 0.5) for v in sc.vehicles]
    geo = GridGeo.from_area(sc.area)
    lat, lon = geo.cell_center_latlon(*sc.vehicles[0].start)
    assert float(first[0]["lat"]) == pytest.approx(lat, abs=1e-7)
    assert float(first[0]["lon"]) == pytest.approx(lon, abs=1e-7)
    copy = load_scenario(run_dir / "scenario.toml")
    assert (copy.area, copy.vehicles, copy.targets) == (sc.area, sc.vehicles, sc.targets)


def test_plan_one_per_vehicle_with_qgc_keys_and_the_flown_path(run_dir: Path,
                                                               capsys: Any) -> None:
    assert _export(run_dir, "--format", "plan") == 0
    written = capsys.readouterr().out.split()
    assert [Path(p).name for p in written] == ["uav1.plan", "uav2.plan", "uav3.plan"]
    run = load_run(run_dir)
    sc = run.scenario
    ring = {(round(a, 6), round(o, 6)) for a, o in
            [GridGeo.from_area(sc.area).grid_to_latlon(x, y)
             for x, y in [(0, 0), (16, 0), (16, 12), (0, 12)]]}
    for n, path in enumerate(written, start=1):
        doc = json.loads(Path(path).read_text())
        assert set(doc) >= PLAN_KEYS and doc["fileType"] == "Plan" and doc["version"] == 1
        m = doc["mission"]
        assert set(m) >= MISSION_KEYS and m["version"] == 2
        assert (m["firmwareType"], m["vehicleType"]) == (12, 1)  # PX4, fixed wing (defaults)
        items = m["items"]
        assert [i["doJumpId"] for i in items] == list(range(1, len(items) + 1))
        for it in items:
            assert set(it) >= ITEM_KEYS and it["type"] == "SimpleItem" and len(it["params"]) == 7
            if it["frame"] == 3:
                assert set(it) >= NAV_KEYS and it["Altitude"] == sc.vehicles[n - 1].altitude_m
        assert items[0]["command"] == 22 and items[-1]["command"] == 20
        assert items[1]["command"] == 178 and items[1]["params"][1] == sc.vehicles[n - 1].speed_mps
        wps = [(it["params"][4], it["params"][5]) for it in items if it["command"] == 16]
        track = next(t for t in run.uavs if t.number == n)
        keep = turning_points(track.xy)
        lat, lon = GridGeo.from_area(sc.area).grid_to_latlon_many(keep[:, 0], keep[:, 1])
        assert np.allclose(wps, np.column_stack([lat, lon]), atol=1e-9)
        assert len(wps) < len(track.xy)  # straight runs are one leg
        assert m["plannedHomePosition"] == [lat[0], lon[0], sc.area.origin_alt_m]
        fence = doc["geoFence"]["polygons"]
        assert len(fence) == 1 and fence[0]["inclusion"] is True
        assert {(round(a, 6), round(o, 6)) for a, o in fence[0]["polygon"]} == ring


def test_plan_airframe_from_flags(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "v{vehicle}.plan"
    assert _export(run_dir, "--format", "plan", "-o", str(out), "--autopilot", "ardupilot",
                   "--vehicle-type", "multicopter") == 0
    m = json.loads((tmp_path / "v2.plan").read_text())["mission"]
    assert (m["firmwareType"], m["vehicleType"]) == (3, 2)


def _wpl(path: Path) -> list[list[str]]:
    lines = path.read_text().splitlines()
    assert lines[0] == "QGC WPL 110"
    rows = [line.split("\t") for line in lines[1:]]
    assert all(len(r) == 12 for r in rows)
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    return rows


def test_wpl_home_first_then_the_plan_items(run_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.waypoints"
    assert _export(run_dir, "--format", "wpl", "-o", str(out)) == 0
    plan_dir = tmp_path / "p"
    plan_dir.mkdir()
    assert _export(run_dir, "--format", "plan", "-o", str(plan_dir / "p.plan")) == 0
    for n in (1, 2, 3):
        rows = _wpl(tmp_path / f"m-uav{n}.waypoints")
        assert rows[0][1:4] == ["1", "0", "16"]  # current, frame GLOBAL (AMSL), NAV_WAYPOINT
        items = json.loads((plan_dir / f"p-uav{n}.plan").read_text())["mission"]["items"]
        assert len(rows) == len(items) + 1
        for row, it in zip(rows[1:], items, strict=True):
            assert (int(row[2]), int(row[3])) == (it["frame"], it["command"])
            params = [float(v) for v in row[4:11]]
            assert all((p is None and np.isnan(v)) or v == pytest.approx(p, abs=1e-7)
                       for v, p in zip(params, it["params"], strict=True))


def test_kml_folders_tracks_with_altitude_and_timed_placemarks(run_dir: Path) -> None:
    assert _export(run_dir, "--format", "kml") == 0
    root = ET.parse(run_dir / "run.kml").getroot()
    doc = root.find("k:Document", KML)
    assert doc is not None
    folders = {f.findtext("k:name", namespaces=KML): f for f in doc.findall("k:Folder", KML)}
    assert set(folders) == {"UAV 1", "UAV 2", "UAV 3", "true targets"}
    sc = load_scenario("demo")
    summary = json.loads((run_dir / "summary.json").read_text())
    captures = 0
    for n in (1, 2, 3):
        f = folders[f"UAV {n}"]
        line = f.find(".//k:LineString", KML)
        assert line is not None
        assert line.findtext("k:altitudeMode", namespaces=KML) == "relativeToGround"
        coords = [tuple(map(float, c.split(","))) for c in
                  (line.findtext("k:coordinates", namespaces=KML) or "").split()]
        assert len(coords) == 60 and all(c[2] == sc.vehicles[n - 1].altitude_m for c in coords)
        assert all(8.5 < c[0] < 8.6 and 47.3 < c[1] < 47.5 for c in coords)  # lon, lat
        names = [p.findtext("k:name", namespaces=KML) for p in f.findall("k:Placemark", KML)]
        caught = [x for x in names if x and x.startswith("captured")]
        assert len(caught) == sum(1 for c in summary["captures"] if c["vehicle"] == n)
        assert all(" s" in x for x in caught)
        captures += len(caught)
    assert captures == len(summary["captures"]) > 0
    ring = doc.find(".//k:Polygon//k:coordinates", KML)
    assert ring is not None and len((ring.text or "").split()) == 5
    targets = folders["true targets"].findall("k:Placemark", KML)
    assert sum(1 for p in targets if p.find("k:LineString", KML) is not None) == len(sc.targets)
    point = next(p for p in targets if p.find("k:Point", KML) is not None)
    datas = {d.get("name") for d in point.iter("{http://www.opengis.net/kml/2.2}Data")}
    assert "mission_s" in datas


def _utc(text: str | None) -> dt.datetime:
    assert text and text.endswith("Z"), text
    return dt.datetime.fromisoformat(text)


def test_kml_times_play_the_search_on_google_earths_time_slider(run_dir: Path) -> None:
    """Every placemark has a TimeStamp (mission time 0 at --start), every track a
    TimeSpan, and each vehicle and target a gx:Track with a time per step."""
    out = run_dir / "timed.kml"
    assert _export(run_dir, "--format", "kml", "--start", "2026-06-01T09:00:00+02:00",
                   "-o", str(out)) == 0
    start = dt.datetime(2026, 6, 1, 7, 0, tzinfo=dt.UTC)
    doc = ET.parse(out).getroot().find("k:Document", KML)
    assert doc is not None
    sc = load_scenario("demo")
    step = dt.timedelta(seconds=sc.step_s)
    points = [p for p in doc.iter(f"{{{KML['k']}}}Placemark") if p.find("k:Point", KML)
              is not None]
    assert points
    for p in points:
        mission_s = next(float(d.findtext("k:value", namespaces=KML) or "nan")
                         for d in p.iter(f"{{{KML['k']}}}Data") if d.get("name") == "mission_s")
        when = _utc(p.findtext("k:TimeStamp/k:when", namespaces=KML))
        assert when == start + dt.timedelta(seconds=mission_s)
    lines = [p for p in doc.iter(f"{{{KML['k']}}}Placemark") if p.find("k:LineString", KML)
             is not None]
    assert len(lines) == len(sc.vehicles) + len(sc.targets)
    for p in lines:
        begin = _utc(p.findtext("k:TimeSpan/k:begin", namespaces=KML))
        end = _utc(p.findtext("k:TimeSpan/k:end", namespaces=KML))
        assert begin == start and start < end <= start + 59 * step
    tracks = list(doc.iter(f"{{{KML['gx']}}}Track"))
    assert len(tracks) == len(sc.vehicles) + len(sc.targets)
    for n, trk in enumerate(tracks[:len(sc.vehicles)], start=1):
        whens = [_utc(w.text) for w in trk.findall("k:when", KML)]
        coords = [tuple(map(float, (c.text or "").split())) for c in trk.findall("gx:coord", KML)]
        assert whens == [start + k * step for k in range(60)]  # the demo's UAVs all live
        assert len(coords) == 60 and all(c[2] == sc.vehicles[n - 1].altitude_m for c in coords)
        assert trk.findtext("k:altitudeMode", namespaces=KML) == "relativeToGround"
    # A simulate run has no clock: mission time 0 is 2000-01-01T00:00:00Z unless told.
    assert _export(run_dir, "--format", "kml") == 0
    first = ET.parse(run_dir / "run.kml").getroot().find(".//k:TimeStamp/k:when", KML)
    assert first is not None and first.text == "2000-01-01T00:00:00.000Z"


@pytest.mark.parametrize("bad", ["yesterday", "2026-13-01T00:00:00Z", ""])
def test_a_bad_start_time_is_one_line_and_exit_2(run_dir: Path, bad: str, capsys: Any) -> None:
    with pytest.raises(SystemExit) as exited:  # argparse's, as for every bad flag
        _export(run_dir, "--format", "kml", "--start", bad, "-o", str(run_dir / "never.kml"))
    assert exited.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--start" in err and "ISO 8601" in err
    assert not (run_dir / "never.kml").exists()


def test_geojson_feature_collection_in_rfc7946_order(run_dir: Path) -> None:
    assert _export(run_dir, "--format", "geojson") == 0
    doc = json.loads((run_dir / "run.geojson").read_text())
    assert doc["type"] == "FeatureCollection"
    kinds: dict[str, list[dict[str, Any]]] = {}
    for f in doc["features"]:
        assert f["type"] == "Feature"
        kinds.setdefault(f["properties"]["kind"], []).append(f)
    area = kinds["area"][0]["geometry"]
    ring = np.array(area["coordinates"][0])
    assert area["type"] == "Polygon" and (ring[0] == ring[-1]).all() and len(ring) == 5
    assert (ring[:, 0] > 8.5).all() and (ring[:, 1] > 47).all()  # [lon, lat]
    x, y = ring[:, 0], ring[:, 1]
    assert np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]) > 0  # exterior ring counter-clockwise
    assert len(kinds["uav_track"]) == 3
    for f in kinds["uav_track"]:
        assert f["geometry"]["type"] == "LineString"
        assert all(len(c) == 3 for c in f["geometry"]["coordinates"])
        assert len(f["properties"]["times_s"]) == len(f["geometry"]["coordinates"])
        start = _utc(kinds["area"][0]["properties"]["start_utc"])
        assert [_utc(t) for t in f["properties"]["coordTimes"]] == [
            start + dt.timedelta(seconds=t) for t in f["properties"]["times_s"]]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert len(kinds["capture"]) == len(summary["captures"])
    assert {f["properties"]["time_s"] for f in kinds["capture"]} == {
        c["time_s"] for c in summary["captures"]}
    assert all(_utc(f["properties"]["time"]) == start + dt.timedelta(
        seconds=f["properties"]["time_s"]) for f in kinds["capture"])


def test_plan_lawnmower_is_the_baselines_strips(tmp_path: Path, capsys: Any) -> None:
    out = tmp_path / "survey.plan"
    assert cli.main(["plan", "demo", "--pattern", "lawnmower", "-o", str(out)]) == 0
    written = capsys.readouterr().out.split()
    sc = load_scenario("demo")
    geo = GridGeo.from_area(sc.area)
    a = sc.area
    assert len(written) == len(sc.vehicles)
    rows_seen: list[set[int]] = []
    for n, path in enumerate(written, start=1):
        items = json.loads(Path(path).read_text())["mission"]["items"]
        wps = [it["params"][4:6] for it in items if it["command"] == 16]
        cells = [tuple(int(v) for v in geo.latlon_to_cell(*wp)) for wp in wps]
        mower = Lawnmower(n - 1, len(sc.vehicles), a.width, a.height,
                          sc.sensor.footprint_radius)
        assert cells[0] == sc.vehicles[n - 1].start
        assert [c for c in cells[1:]] == [c for c in mower.waypoints
                                         if c != sc.vehicles[n - 1].start]
        assert all(0 <= x < a.width and 0 <= y < a.height for x, y in cells)
        rows_seen.append({y for _x, y in cells[1:]})
    # Each vehicle sweeps its own band of rows.
    assert not rows_seen[0] & rows_seen[1] and not rows_seen[1] & rows_seen[2]
    wpl = tmp_path / "s.waypoints"
    assert cli.main(["plan", "demo", "--pattern", "lawnmower", "--format", "wpl",
                     "-o", str(wpl)]) == 0
    assert len(_wpl(tmp_path / "s-uav1.waypoints")) == len(
        json.loads(Path(written[0]).read_text())["mission"]["items"]) + 1


@pytest.mark.parametrize(("argv", "says"), [
    (["export", "/nonexistent/run", "--format", "kml"], "no such directory"),
    (["export", "{empty}", "--format", "plan"], "no summary.json"),
    (["export", "{run}", "--format", "plan", "-o", "/nonexistent/dir/x.plan"], "does not exist"),
    (["plan", "nosuch", "--pattern", "lawnmower"], "no such file"),
    (["plan", "demo", "--pattern", "spiral"], "invalid choice"),
])
def test_bad_input_is_one_line_and_exit_2(argv: list[str], says: str, run_dir: Path,
                                          tmp_path: Path, capsys: Any) -> None:
    argv = [a.format(empty=tmp_path, run=run_dir) for a in argv]
    try:
        code = cli.main(argv)
    except SystemExit as exc:  # argparse
        code = int(exc.code or 0)
    err = capsys.readouterr().err.strip()
    assert code == 2 and says in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing half-written


@pytest.mark.parametrize(("fmt", "module"), [("kml", "simplekml"), ("geojson", "geojson")])
def test_missing_export_extra_is_named(run_dir: Path, fmt: str, module: str,
                                       monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    monkeypatch.setitem(sys.modules, module, None)  # import fails as if not installed
    assert _export(run_dir, "--format", fmt, "-o", str(run_dir / "never")) == 2
    err = capsys.readouterr().err
    assert "pip install 'mavsearch[export]'" in err and len(err.strip().splitlines()) == 1
    assert not (run_dir / "never").exists()
