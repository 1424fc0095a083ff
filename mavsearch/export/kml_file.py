"""A run as KML (Google Earth), built with simplekml.

One folder per vehicle (its track as a LineString at its altitude above the
ground, its start and end, and the targets it captured, as placemarks named
with their mission times), a folder of the true targets (their tracks on the
ground, where they started and where they were last seen inside the area),
and the search area as a polygon.  Times are mission seconds (vehicle time
since the search began), also in each placemark's ExtendedData, and UTC times
for Google Earth's time slider: mission time 0 is ``start`` (the flight's
start, or ``--start``).  Each placemark has a TimeStamp, each track a
TimeSpan, and every vehicle and target also moves along a gx:Track (a time per
step), so the slider plays the search.
"""

from __future__ import annotations

import datetime as dt
from typing import Any

import numpy as np

from mavsearch.export.output import optional
from mavsearch.export.run import Run, area_ring
from mavsearch.fly.flightlog import utc_text
from mavsearch.report.plots import CLASS_STYLE, uav_style


def _kml_colour(simplekml: Any, name: str) -> str:
    import matplotlib.colors as mcolors

    r, g, b = (round(255 * v) for v in mcolors.to_rgb(name))
    return simplekml.Color.rgb(r, g, b)


def _at(start: dt.datetime, time_s: float) -> str:
    return utc_text(start + dt.timedelta(seconds=float(time_s)))


def _point(folder: Any, name: str, lat: float, lon: float, time_s: float, start: dt.datetime,
           **data: Any) -> Any:
    p = folder.newpoint(name=name, coords=[(lon, lat)])
    p.timestamp.when = _at(start, time_s)
    p.extendeddata.newdata("mission_s", f"{time_s:g}")
    for k, v in data.items():
        p.extendeddata.newdata(k, str(v))
    p.description = f"mission time {time_s:g} s"
    return p


def _span(feature: Any, start: dt.datetime, times_s: np.ndarray) -> None:
    feature.timespan.begin = _at(start, times_s[0])
    feature.timespan.end = _at(start, times_s[-1])


def _moving(simplekml: Any, folder: Any, name: str, start: dt.datetime, times_s: np.ndarray,
            coords: list[tuple[float, ...]], colour: str, altitude: Any) -> None:
    """A gx:Track: where it was at each step's time, for the time slider."""
    track = folder.newgxtrack(name=name, altitudemode=altitude)
    track.newwhen([_at(start, t) for t in times_s])
    track.newgxcoord(coords)
    track.style.linestyle.color = colour
    track.style.iconstyle.color = colour


def run_kml(run: Run, start: dt.datetime) -> str:
    simplekml = optional("simplekml", "KML export")
    sc = run.scenario
    doc = simplekml.Kml(name=f"mavsearch: {sc.name}")
    doc.document.description = (f"{sc.description} (seed {run.summary.get('seed')}, "
                                f"policy {run.summary.get('policy')})")
    ring = area_ring(sc.area)
    area = doc.newpolygon(name="search area", outerboundaryis=[(lon, lat) for lat, lon in ring])
    area.style.polystyle.fill = 0
    area.style.linestyle.width = 3
    for t in run.uavs:
        spec = sc.vehicles[t.number - 1]
        colour = _kml_colour(simplekml, uav_style(t.number - 1)[0])
        folder = doc.newfolder(name=f"UAV {t.number}")
        line = folder.newlinestring(
            name=f"UAV {t.number} track",
            coords=[(o, a, spec.altitude_m) for a, o in zip(t.lat, t.lon, strict=True)])
        line.altitudemode = simplekml.AltitudeMode.relativetoground
        line.style.linestyle.color = colour
        line.style.linestyle.width = 3
        line.description = (f"{len(t.time_s)} steps, {t.time_s[0]:g}-{t.time_s[-1]:g} s, "
                            f"{spec.altitude_m:g} m above ground")
        _span(line, start, t.time_s)
        _moving(simplekml, folder, f"UAV {t.number}", start, t.time_s,
                [(o, a, spec.altitude_m) for a, o in zip(t.lat, t.lon, strict=True)], colour,
                simplekml.AltitudeMode.relativetoground)
        _point(folder, f"UAV {t.number} start", t.lat[0], t.lon[0], t.time_s[0], start)
        _point(folder, f"UAV {t.number} end", t.lat[-1], t.lon[-1], t.time_s[-1], start)
        for c in (c for c in run.captures if c.vehicle == t.number):
            p = _point(folder, f"captured target {c.target} (class {c.target_class}) at "
                       f"{c.time_s:g} s", c.lat, c.lon, c.time_s, start, target=c.target,
                       target_class=c.target_class, vehicle=c.vehicle)
            p.style.iconstyle.color = _kml_colour(simplekml, CLASS_STYLE[c.target_class][0])
    targets = doc.newfolder(name="true targets")
    for t in run.targets:
        colour = _kml_colour(simplekml, CLASS_STYLE[t.target_class][0])
        line = targets.newlinestring(name=f"target {t.number} (class {t.target_class})",
                                     coords=list(zip(t.lon, t.lat, strict=True)))
        line.altitudemode = simplekml.AltitudeMode.clamptoground
        line.style.linestyle.color = colour
        line.style.linestyle.width = 2
        _span(line, start, t.time_s)
        _moving(simplekml, targets, f"target {t.number} (class {t.target_class})", start,
                t.time_s, list(zip(t.lon, t.lat, strict=True)), colour,
                simplekml.AltitudeMode.clamptoground)
        for label, i in (("start", 0), ("last seen", -1)):
            p = _point(targets, f"target {t.number} {label} at {t.time_s[i]:g} s",
                       t.lat[i], t.lon[i], t.time_s[i], start, target=t.number,
                       target_class=t.target_class)
            p.style.iconstyle.color = colour
    return str(doc.kml())
