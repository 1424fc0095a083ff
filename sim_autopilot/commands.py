"""COMMAND_LONG and COMMAND_INT: normalised, dispatched, answered with COMMAND_ACK.

:func:`answer` is the whole path for one command message: the vehicle's
``command_hooks`` (the camera's) take precedence, then :data:`HANDLERS`, else
UNSUPPORTED.  Every command gets a COMMAND_ACK to its sender; a few (GET_HOME,
REQUEST_MESSAGE ...) send a message after it.  The handlers are the vehicle's
own operations split out for reading, so they use its package-internal
helpers (``_set_mode``, ``_announce``, ``_outbox`` ...).  NaN means "unset",
and hostile values are clamped or denied, never raised.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as M

from sim_autopilot import modes
from sim_autopilot.mission_server import GLOBAL_FRAMES

if TYPE_CHECKING:
    from sim_autopilot.vehicle import Vehicle

log = logging.getLogger("sim_autopilot.vehicle")

FORCE_DISARM = 21196.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 magic (PX4)
MAX_SPEED_MPS = 1_000.0  # what a command may ask for
_OK = M.MAV_RESULT_ACCEPTED
NO_ANSWER = -1  # a personality's verdict: no COMMAND_ACK at all (the autopilot died)


@dataclass
class Command:
    """A command normalised from COMMAND_LONG or COMMAND_INT."""

    command: int
    p: tuple[float, float, float, float, float, float, float]
    frame: int  # COMMAND_LONG: MAV_FRAME_GLOBAL (altitudes AMSL)
    sender: tuple[int, int]
    msg: M.MAVLink_message


Handler = Callable[["Vehicle", Command, float], int]


class _Reply(Exception):  # control flow: a command that answers with a message
    def __init__(self, result: int, messages: list[M.MAVLink_message]) -> None:
        self.result = result
        self.messages = messages


def normalise(msg: M.MAVLink_message) -> Command:
    """COMMAND_INT's x/y are degrees * 1e7 in global frames; COMMAND_LONG's are floats."""
    sender = (msg.get_srcSystem(), msg.get_srcComponent())
    if msg.get_type() == "COMMAND_INT":
        glob = msg.frame in GLOBAL_FRAMES
        x = msg.x / 1e7 if glob else float(msg.x)
        y = msg.y / 1e7 if glob else float(msg.y)
        return Command(
            msg.command,
            (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z),
            msg.frame,
            sender,
            msg,
        )
    return Command(
        msg.command,
        (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        ),
        M.MAV_FRAME_GLOBAL,
        sender,
        msg,
    )


def answer(v: Vehicle, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
    """One COMMAND_LONG/INT -> COMMAND_ACK, any reply message, and events it caused."""
    cmd = normalise(msg)
    sender = cmd.sender
    hook = v.command_hooks.get(cmd.command)
    extra: list[M.MAVLink_message] = []
    screened = v.dialect.screen(v, cmd, now)  # the autopilot's own rules come first
    if screened == NO_ANSWER:
        return []
    if screened is not None:
        result = screened
    elif hook is not None:
        result = hook(msg, now)
    elif cmd.command in HANDLERS:
        try:
            result = HANDLERS[cmd.command](v, cmd, now)
        except _Reply as reply:  # a command that answers with a message after its ACK
            result, extra = reply.result, reply.messages
    else:
        result = M.MAV_RESULT_UNSUPPORTED
    log.debug("vehicle %d: command %d -> %d", v.sysid, cmd.command, result)
    ack = M.MAVLink_command_ack_message(cmd.command, result, 0, 0, sender[0], sender[1])
    return [ack, *extra, *v._drain()]


def answer_set_mode(v: Vehicle, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
    """SET_MODE (11), as PX4 and ArduPilot take it: a DO_SET_MODE from the sender, ACKed as 176."""
    p1, p2, p3 = v.dialect.set_mode_params(int(msg.base_mode), int(msg.custom_mode))
    cmd = Command(
        M.MAV_CMD_DO_SET_MODE,
        (p1, p2, p3, 0.0, 0.0, 0.0, 0.0),
        M.MAV_FRAME_GLOBAL,
        (msg.get_srcSystem(), msg.get_srcComponent()),
        msg,
    )
    result = _set_mode(v, cmd, now)
    ack = M.MAVLink_command_ack_message(cmd.command, result, 0, 0, *cmd.sender)
    return [ack, *v._drain()]


def _arm(v: Vehicle, c: Command, now: float) -> int:
    if c.p[0] == 1.0:
        if not v.armed:
            v.armed = True
            v.mission_done = False
            v._announce(now)
            log.info("vehicle %d: armed at %.1f s", v.sysid, now)
        return _OK
    if c.p[0] == 0.0:
        if v.kin.airborne and c.p[1] != FORCE_DISARM:
            return M.MAV_RESULT_DENIED  # PX4 refuses to disarm in flight
        v.armed = False
        v._announce(now)
        return _OK
    return M.MAV_RESULT_DENIED


def _takeoff(v: Vehicle, c: Command, now: float) -> int:
    # PX4 takes NAV_TAKEOFF disarmed too: into AUTO.TAKEOFF with the altitude kept; the
    # vehicle climbs once armed (docs/emulator.md).  ArduPilot's personality screens it.
    v.takeoff_alt = v._alt_rel(c.p[6], c.frame, v.params["MIS_TAKEOFF_ALT"])
    v._set_mode(modes.AUTO_TAKEOFF, now)
    return _OK


def _land(v: Vehicle, c: Command, now: float) -> int:
    v._set_mode(modes.AUTO_LAND, now)
    lat, lon = c.p[4], c.p[5]
    if valid_latlon(lat, lon) and not (lat == 0 and lon == 0):
        e, n = v.geo.latlon_to_metres(lat, lon)
        v.hold = (e, n, 0.0)
    return _OK


def _rtl(v: Vehicle, c: Command, now: float) -> int:
    v._set_mode(modes.AUTO_RTL, now)
    return _OK


def _mission_start(v: Vehicle, c: Command, now: float) -> int:
    items = v.mission.items
    if len(items) <= v.dialect.first_item:
        return M.MAV_RESULT_DENIED
    first = c.p[0]  # PX4: param1 >= 0 sets the first item (0 restarts); unset keeps it
    if math.isfinite(first) and 0 <= first < len(items):
        v.mission.set_current(int(first))
    v._set_mode(modes.AUTO_MISSION, now)
    return _OK


def _set_mode(v: Vehicle, c: Command, now: float) -> int:
    mode = v.dialect.requested_mode(*c.p[:3])
    if mode is None:
        return M.MAV_RESULT_DENIED
    if mode == modes.AUTO_MISSION and len(v.mission.items) <= v.dialect.first_item:
        return M.MAV_RESULT_DENIED
    if mode == modes.OFFBOARD and v.armed and not v.offboard_signal(now):
        # PX4: an armed vehicle enters OFFBOARD only while setpoints stream in.
        return M.MAV_RESULT_TEMPORARILY_REJECTED
    v._set_mode(mode, now)
    return _OK


def _reposition(v: Vehicle, c: Command, now: float) -> int:
    lat, lon = c.p[4], c.p[5]
    kin = v.kin
    if math.isfinite(lat) and math.isfinite(lon):
        if not valid_latlon(lat, lon):
            return M.MAV_RESULT_DENIED
        e, n = v.geo.latlon_to_metres(lat, lon)
    else:
        e, n = kin.east, kin.north
    alt = v._alt_rel(c.p[6], c.frame, kin.alt if kin.airborne else v.takeoff_alt)
    v.dialect.reposition_speed(v, c.p[0])
    v.kin.limits = v._limits()
    v._set_mode(modes.AUTO_LOITER, now)
    v.hold = (e, n, alt)
    return _OK


def _change_speed(v: Vehicle, c: Command, now: float) -> int:
    return _OK if v._change_speed(c.p[1]) else M.MAV_RESULT_DENIED


def _set_mission_current(v: Vehicle, c: Command, now: float) -> int:
    seq = c.p[0]
    if not math.isfinite(seq) or not 0 <= seq < len(v.mission.items):
        return M.MAV_RESULT_DENIED
    v._outbox.extend(v.mission.set_current(int(seq)))
    return _OK


def _set_home(v: Vehicle, c: Command, now: float) -> int:
    if c.p[0] == 1.0:
        v.home_lat, v.home_lon = v.lat, v.lon
        v.home_alt = v.alt_amsl_m
    else:
        lat, lon, alt = c.p[4], c.p[5], c.p[6]
        if not valid_latlon(lat, lon) or not -1000.0 <= alt <= 20_000.0:
            return M.MAV_RESULT_DENIED
        v.home_lat, v.home_lon, v.home_alt = lat, lon, alt
    v.home_e, v.home_n = v.geo.latlon_to_metres(v.home_lat, v.home_lon)
    v._outbox.append(v.build(M.MAVLINK_MSG_ID_HOME_POSITION, now))
    return _OK


def _set_interval(v: Vehicle, c: Command, now: float) -> int:
    msg_id, interval_us = c.p[0], c.p[1]
    if not v.dialect.set_interval_allowed(c):
        return M.MAV_RESULT_DENIED
    if not math.isfinite(msg_id) or int(msg_id) not in v._builders:
        return M.MAV_RESULT_DENIED
    mid = int(msg_id)
    if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        return M.MAV_RESULT_DENIED  # on request only
    if not math.isfinite(interval_us) or interval_us == 0:
        hz = v.dialect.default_rates().get(mid, 0.0)
        interval = 1.0 / hz if hz else -1.0
    elif interval_us < 0:
        interval = -1.0
    else:
        interval = min(interval_us, 2**31 - 1) / 1e6  # MESSAGE_INTERVAL's int32
    v.set_interval(mid, interval, now)
    return _OK


def _get_interval(v: Vehicle, c: Command, now: float) -> int:
    msg_id = c.p[0]
    if not math.isfinite(msg_id) or int(msg_id) not in v._builders:
        return M.MAV_RESULT_DENIED
    interval = v._streams.interval_s(int(msg_id))
    us = -1 if interval is None or interval <= 0 else round(interval * 1e6)
    raise _Reply(_OK, [M.MAVLink_message_interval_message(int(msg_id), us)])


def _request_message(v: Vehicle, c: Command, now: float) -> int:
    msg_id = c.p[0]
    if not math.isfinite(msg_id) or int(msg_id) not in v._builders:
        return M.MAV_RESULT_DENIED
    raise _Reply(_OK, [v.build(int(msg_id), now)])


def _capabilities(v: Vehicle, c: Command, now: float) -> int:
    raise _Reply(_OK, [v._autopilot_version(now)])


def _get_home(v: Vehicle, c: Command, now: float) -> int:
    raise _Reply(_OK, [v.build(M.MAVLINK_MSG_ID_HOME_POSITION, now)])


HANDLERS: dict[int, Handler] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: _arm,
    M.MAV_CMD_NAV_TAKEOFF: _takeoff,
    M.MAV_CMD_NAV_LAND: _land,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: _rtl,
    M.MAV_CMD_MISSION_START: _mission_start,
    M.MAV_CMD_DO_SET_MODE: _set_mode,
    M.MAV_CMD_DO_REPOSITION: _reposition,
    M.MAV_CMD_DO_CHANGE_SPEED: _change_speed,
    M.MAV_CMD_DO_SET_MISSION_CURRENT: _set_mission_current,
    M.MAV_CMD_DO_SET_HOME: _set_home,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: _set_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: _get_interval,
    M.MAV_CMD_REQUEST_MESSAGE: _request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: _capabilities,
    M.MAV_CMD_GET_HOME_POSITION: _get_home,
}


def valid_latlon(lat: float, lon: float) -> bool:
    return -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0  # False for NaN too
