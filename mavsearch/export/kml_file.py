"""A run as KML (Google Earth), built with simplekml.

One folder per vehicle (its track as a LineString at its altitude above the
ground, its start and end, and the targets it captured, as placemarks named
with their mission times), a folder of the true targets (their tracks on the
ground, where they started and where they were last seen inside the area),
and the search area as a polygon.  Times are mission seconds (vehicle time
since the search began), also in each placemark's ExtendedData.
"""

from __future__ import annotations

from typing import Any

from mavsearch.export.output import optional
from mavsearch.export.run import Run, area_ring
from mavsearch.report.plots import CLASS_STYLE, uav_style


def _kml_colour(simplekml: Any, name: str) -> str:
    import matplotlib.colors as mcolors

    r, g, b = (round(255 * v) for v in mcolors.to_rgb(name))
    return simplekml.Color.rgb(r, g, b)


def _point(folder: Any, name: str, lat: float, lon: float, time_s: float, **data: Any) -> Any:
    p = folder.newpoint(name=name, coords=[(lon, lat)])
    p.extendeddata.newdata("mission_s", f"{time_s:g}")
    for k, v in data.items():
        p.extendeddata.newdata(k, str(v))
    p.description = f"mission time {time_s:g} s"
    return p


def run_kml(run: Run) -> str:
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
        _point(folder, f"UAV {t.number} start", t.lat[0], t.lon[0], t.time_s[0])
        _point(folder, f"UAV {t.number} end", t.lat[-1], t.lon[-1], t.time_s[-1])
        for c in (c for c in run.captures if c.vehicle == t.number):
            p = _point(folder, f"captured target {c.target} (class {c.target_class}) at "
                       f"{c.time_s:g} s", c.lat, c.lon, c.time_s, target=c.target,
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
        for label, i in (("start", 0), ("last seen", -1)):
            p = _point(targets, f"target {t.number} {label} at {t.time_s[i]:g} s",
                       t.lat[i], t.lon[i], t.time_s[i], target=t.number,
                       target_class=t.target_class)
            p.style.iconstyle.color = colour
    return str(doc.kml())
