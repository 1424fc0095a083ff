"""A run as a GeoJSON FeatureCollection (RFC 7946: [lon, lat(, alt)]), with geojson.

Features, each with a ``kind`` property: ``area`` (Polygon, counter-clockwise,
with ``start_utc``, mission time 0), ``uav_track`` (LineString at the
vehicle's altitude above ground, ``times_s`` per vertex), ``target_track``
(LineString), ``capture`` and ``target_start`` (Points with ``time_s``).
RFC 7946 has no times: the tracks' ``coordTimes`` (ISO 8601 UTC per vertex, as
GPX/KML converters such as togeojson write them) and the points' ``time``
place them in real time, from ``start`` (the flight's start, or ``--start``).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable

from mavsearch.export.output import optional
from mavsearch.export.run import Run, area_ring
from mavsearch.fly.flightlog import utc_text


def _utc(start: dt.datetime, times_s: Iterable[float]) -> list[str]:
    return [utc_text(start + dt.timedelta(seconds=float(t))) for t in times_s]


def run_geojson(run: Run, start: dt.datetime) -> str:
    gj = optional("geojson", "GeoJSON export")
    sc = run.scenario
    feats = [gj.Feature(geometry=gj.Polygon([[(lon, lat) for lat, lon in area_ring(sc.area)]],
                                            precision=7),
                        properties={"kind": "area", "scenario": sc.name,
                                    "cell_m": sc.area.cell_m,
                                    "start_utc": utc_text(start)})]
    for t in run.uavs:
        alt = sc.vehicles[t.number - 1].altitude_m
        feats.append(gj.Feature(
            geometry=gj.LineString([(o, a, alt) for a, o in zip(t.lat, t.lon, strict=True)],
                                   precision=7),
            properties={"kind": "uav_track", "vehicle": t.number, "altitude_m": alt,
                        "times_s": [float(x) for x in t.time_s],
                        "coordTimes": _utc(start, t.time_s)}))
    for t in run.targets:
        feats.append(gj.Feature(
            geometry=gj.LineString(list(zip(t.lon, t.lat, strict=True)), precision=7),
            properties={"kind": "target_track", "target": t.number, "class": t.target_class,
                        "times_s": [float(x) for x in t.time_s],
                        "coordTimes": _utc(start, t.time_s)}))
        feats.append(gj.Feature(geometry=gj.Point((t.lon[0], t.lat[0]), precision=7),
                                properties={"kind": "target_start", "target": t.number,
                                            "class": t.target_class,
                                            "time_s": float(t.time_s[0]),
                                            "time": _utc(start, [t.time_s[0]])[0]}))
    for c in run.captures:
        feats.append(gj.Feature(geometry=gj.Point((c.lon, c.lat), precision=7),
                                properties={"kind": "capture", "target": c.target,
                                            "class": c.target_class, "vehicle": c.vehicle,
                                            "time_s": c.time_s,
                                            "time": _utc(start, [c.time_s])[0]}))
    collection = gj.FeatureCollection(feats, name=sc.name)
    if not collection.is_valid:
        raise ValueError(f"invalid GeoJSON: {collection.errors()}")
    return gj.dumps(collection, indent=1) + "\n"
