"""Mission upload client (MAVLink mission protocol) and MISSION_SET_CURRENT.

Upload: MISSION_COUNT -> the vehicle asks for each item (MISSION_REQUEST_INT,
or legacy MISSION_REQUEST as ArduPilot does) -> we answer with MISSION_ITEM_INT
(or MISSION_ITEM for a legacy request) -> MISSION_ACK.  Every step is one
:func:`mavsearch.fly.handshake.request`: on a timeout we re-send what we sent
last (the spec's rule for the side that is waiting); a repeated request for
an item is answered again (it means our item was lost) but is not progress;
if the vehicle stays silent the whole upload starts again, up to
``upload_retries`` times.  An error ACK is final (:class:`MissionRejected`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from mavsearch.fly.handshake import Expectations, HandshakeTimeout, request
from mavsearch.fly.link import AUTOPILOT_COMPID, VehicleLink, mavlink

MISSION_TYPE = mavlink.MAV_MISSION_TYPE_MISSION
FRAME_REL_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2, for DO_ items


class MissionRejected(RuntimeError):
    """The vehicle answered the upload with an error MISSION_ACK."""


@dataclass(frozen=True)
class MissionItem:
    """One mission item, in MISSION_ITEM_INT terms (lat/lon in degrees here)."""

    command: int
    frame: int = FRAME_REL_ALT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = math.nan
    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0
    autocontinue: int = 1


def waypoint(lat: float, lon: float, alt_m: float, acceptance_m: float = 0.0) -> MissionItem:
    """NAV_WAYPOINT (16): pass through (hold 0 s), acceptance radius in param2."""
    return MissionItem(
        mavlink.MAV_CMD_NAV_WAYPOINT,
        FRAME_REL_ALT,
        0.0,
        acceptance_m,
        0.0,
        math.nan,
        lat,
        lon,
        alt_m,
    )


def change_speed(speed_mps: float) -> MissionItem:
    """DO_CHANGE_SPEED (178): ground speed (param1 = 1) from here on."""
    return MissionItem(mavlink.MAV_CMD_DO_CHANGE_SPEED, FRAME_MISSION, 1.0, speed_mps, -1.0, 0.0)


@dataclass
class UploadResult:
    items: int
    attempts: int  # whole-upload attempts (1 = first time right)
    resent: int  # items or counts sent again after a timeout or a repeated request


def _item_message(link: VehicleLink, seq: int, item: MissionItem, legacy: bool) -> object:
    """MISSION_ITEM_INT (1e-7 degrees), or the legacy MISSION_ITEM when the vehicle asks so."""
    encode = link.mav.mission_item_encode if legacy else link.mav.mission_item_int_encode
    lat: float = item.lat if legacy else round(item.lat * 1e7)
    lon: float = item.lon if legacy else round(item.lon * 1e7)
    return encode(link.sysid or 0, AUTOPILOT_COMPID, seq, item.frame, item.command, 0,
                  item.autocontinue, item.param1, item.param2, item.param3, item.param4,
                  lat, lon, item.alt, MISSION_TYPE)


def _result_name(code: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else str(code)


_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")


async def upload_mission(
    link: VehicleLink,
    expectations: Expectations,
    items: Sequence[MissionItem],
    *,
    timeout_s: float = 0.4,
    retries: int = 4,
    upload_retries: int = 3,
) -> UploadResult:
    """Upload ``items`` (seq 0 = first item, PX4 style); returns once ACCEPTED."""
    target = link.sysid or 0
    resent = 0
    same_type = {"mission_type": MISSION_TYPE}
    for attempt in range(1, upload_retries + 2):
        last: object = link.mav.mission_count_encode(
            target, AUTOPILOT_COMPID, len(items), MISSION_TYPE
        )
        served: set[int] = set()
        try:
            while True:

                def send(n: int, msg: object = last) -> None:
                    nonlocal resent
                    resent += n > 0
                    link.send(msg)

                reply = await request(
                    expectations, send, _REPLIES, same_type, timeout_s=timeout_s, retries=retries
                )
                if reply.get_type() == "MISSION_ACK":
                    if reply.type == mavlink.MAV_MISSION_ACCEPTED:
                        if served or not items:
                            return UploadResult(len(items), attempt, resent)
                        continue  # a late ACK of the previous upload: not ours
                    why = _result_name(reply.type)
                    raise MissionRejected(f"{link.url}: vehicle {target} refused it: {why}")
                seq = reply.seq
                if not 0 <= seq < len(items):
                    continue  # a request for an item we never announced: ignore it
                if seq in served:
                    resent += 1
                served.add(seq)
                last = _item_message(link, seq, items[seq], reply.get_type() == "MISSION_REQUEST")
                # The item is sent by the next request() round, which then awaits
                # the vehicle's next request or its ACK.
        except HandshakeTimeout:
            continue
    raise HandshakeTimeout(
        f"mission upload to vehicle {target} ({link.url}) failed "
        f"after {upload_retries + 1} attempts"
    )


async def set_current(
    link: VehicleLink,
    expectations: Expectations,
    seq: int,
    *,
    timeout_s: float = 0.4,
    retries: int = 4,
) -> None:
    """MISSION_SET_CURRENT, confirmed by a MISSION_CURRENT naming ``seq``."""
    target = link.sysid or 0
    await request(
        expectations,
        lambda _n: link.send(link.mav.mission_set_current_encode(target, AUTOPILOT_COMPID, seq)),
        "MISSION_CURRENT",
        {"seq": seq},
        timeout_s=timeout_s,
        retries=retries,
    )
