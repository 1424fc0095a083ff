"""QGroundControl's files: the JSON ``.plan`` and the plain-text QGC WPL 110.

.plan (QGC's "Plan File Format"): ``fileType`` "Plan", ``version`` 1, a
``mission`` of version 2 with ``firmwareType`` (MAV_AUTOPILOT),
``vehicleType`` (MAV_TYPE), ``plannedHomePosition`` [lat, lon, AMSL m] and
SimpleItems (frame, command, params with null for NaN, doJumpId from 1), and
the search area as an inclusion polygon in ``geoFence``.

WPL 110: a header line, then tab-separated ``seq current frame command p1..p4
lat lon alt autocontinue``; line 0 is home (frame 0, AMSL), as QGC and
MAVProxy write it, and MAVProxy's ``wp load`` uploads every line as an item.
"""

from __future__ import annotations

import json
import math
from typing import Any

from mavsearch.export.route import Route
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import MissionItem

PLAN_VERSION = 1
MISSION_VERSION = 2
GEOFENCE_VERSION = 2
# Files carry the float frames; on the wire fly sends their *_INT twins.
FILE_FRAME = {
    mavlink.MAV_FRAME_GLOBAL_INT: mavlink.MAV_FRAME_GLOBAL,
    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
    mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
}
ALTITUDE_MODE_RELATIVE = 1  # QGC's AltitudeMode: relative to home


def _frame(item: MissionItem) -> int:
    return FILE_FRAME.get(item.frame, item.frame)


def _params(item: MissionItem) -> list[float | None]:
    values = [item.param1, item.param2, item.param3, item.param4, item.lat, item.lon, item.alt]
    return [None if math.isnan(v) else float(v) for v in values]


def _is_nav(item: MissionItem) -> bool:
    return _frame(item) != mavlink.MAV_FRAME_MISSION


def plan_document(r: Route, fence: list[tuple[float, float]], autopilot: int,
                  mav_type: int) -> dict[str, Any]:
    """One vehicle's route as a QGC .plan document (a dict, ready for ``json.dump``)."""
    items = []
    for jump, it in enumerate(r.items, start=1):
        entry: dict[str, Any] = {
            "autoContinue": bool(it.autocontinue),
            "command": int(it.command),
            "doJumpId": jump,
            "frame": _frame(it),
            "params": _params(it),
            "type": "SimpleItem",
        }
        if _is_nav(it):
            entry |= {"AMSLAltAboveTerrain": None, "Altitude": float(it.alt),
                      "AltitudeMode": ALTITUDE_MODE_RELATIVE}
        items.append(entry)
    ring = fence[:-1] if fence and fence[0] == fence[-1] else fence  # QGC closes it itself
    return {
        "fileType": "Plan",
        "version": PLAN_VERSION,
        "groundStation": "mavsearch",
        "mission": {
            "version": MISSION_VERSION,
            "firmwareType": int(autopilot),
            "vehicleType": int(mav_type),
            "cruiseSpeed": r.speed_mps,
            "hoverSpeed": r.speed_mps,
            "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "plannedHomePosition": list(r.home),
            "items": items,
        },
        "geoFence": {
            "version": GEOFENCE_VERSION,
            "circles": [],
            "polygons": [{"inclusion": True, "polygon": [[lat, lon] for lat, lon in ring],
                          "version": 1}],
        },
        "rallyPoints": {"version": 2, "points": []},
    }


def plan_text(r: Route, fence: list[tuple[float, float]], autopilot: int, mav_type: int) -> str:
    return json.dumps(plan_document(r, fence, autopilot, mav_type), indent=4) + "\n"


def _num(v: float) -> str:
    return "nan" if math.isnan(v) else f"{v:.8f}".rstrip("0").rstrip(".") or "0"


def wpl_text(r: Route) -> str:
    """QGC WPL 110 with home as line 0 and the route's items after it."""
    lat, lon, amsl = r.home
    rows = ["QGC WPL 110",
            "\t".join(["0", "1", str(mavlink.MAV_FRAME_GLOBAL), str(mavlink.MAV_CMD_NAV_WAYPOINT),
                       "0", "0", "0", "0", _num(lat), _num(lon), _num(amsl), "1"])]
    for seq, it in enumerate(r.items, start=1):
        rows.append("\t".join([str(seq), "0", str(_frame(it)), str(it.command),
                               *(_num(v) for v in (it.param1, it.param2, it.param3, it.param4,
                                                   it.lat, it.lon, it.alt)),
                               str(int(it.autocontinue))]))
    return "\n".join(rows) + "\n"
