"""Commands: the one place each command is built, and COMMAND_LONG/INT -> COMMAND_ACK.

Builders (:func:`arm`, :func:`takeoff`, :func:`set_mode`, ...) give every
parameter its meaning from the MAVLink spec: an unused parameter is 0, NaN
only where the command defines it ("yaw unchanged"); the caller says whether
its autopilot tolerates even that (ArduPilot SITL traps floating-point
exceptions, so a NaN kills it: docs/architecture.md, "Real autopilots").

Sending: each try waits :data:`COMMAND_VEHICLE_S` of the vehicle's time (at
least 0.2 wall s; while its clock stands still, :data:`COMMAND_WALL_S` wall
seconds at most: handshake.request), so the set-up's patience does not depend
on the speed-up; a late ACK still counts during the next try; a retry bumps
``confirmation``;
COMMAND_ACK IN_PROGRESS extends the wait instead of re-sending; replies
addressed to another ground station are not ours.  Every failure names the
command (its MAV_CMD name).  During the search (``vehicle_s``) each try waits
that much of the vehicle's own time instead, so a lost reply costs the same
share of a step whatever the speed-up.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import struct
from collections.abc import Callable, Sequence
from typing import NamedTuple

from mavsearch.fly.handshake import Expectations, HandshakeTimeout, addressed_to, request
from mavsearch.fly.link import AUTOPILOT_COMPID, REPEAT_FLOOR_S, VehicleLink, mavlink

IN_PROGRESS_LIMIT = 60  # IN_PROGRESS acks that may extend one command's wait
# Patience per try: this much of the vehicle's own time (a loaded SITL answers after
# 2-10 s of wall time, its clock running slow meanwhile), and this much wall time while
# its clock stands still.
COMMAND_WALL_S = 3.0
COMMAND_VEHICLE_S = 3.0


class CommandFailed(RuntimeError):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, url: str) -> None:
        self.command = command
        self.result = result
        super().__init__(f"{url}: {command_name(command)} -> {result_name(result)}")


class Command(NamedTuple):
    """One command and its seven parameters (unused ones 0)."""

    command: int
    params: tuple[float, ...]


def command_name(command: int) -> str:
    entry = mavlink.enums["MAV_CMD"].get(command)
    return entry.name if entry else str(command)


def result_name(result: int) -> str:
    entry = mavlink.enums["MAV_RESULT"].get(result)
    return entry.name if entry else str(result)


def build(command: int, *params: float) -> Command:
    """``command`` with ``params`` first, the rest 0 (the spec's "unused")."""
    p = [float(x) for x in params][:7]
    return Command(command, tuple(p + [0.0] * (7 - len(p))))


# ---------------------------------------------------------------------- builders


def arm(on: bool = True) -> Command:
    """COMPONENT_ARM_DISARM: param2 0 = obey the vehicle's checks (21196 would force)."""
    return build(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0)


def takeoff(alt_m: float, *, yaw: float = math.nan, here: float = math.nan) -> Command:
    """NAV_TAKEOFF: param4 yaw (NaN = unchanged), param5/6 latitude/longitude (``here``
    NaN = the current position: PX4 SITL reads 0, 0 as a place and never climbs),
    param7 altitude in the frame the autopilot reads (PX4: AMSL; ArduCopter: above home)."""
    return build(mavlink.MAV_CMD_NAV_TAKEOFF, 0.0, 0.0, 0.0, yaw, here, here, alt_m)


def set_mode(custom_main: float, custom_sub: float = 0.0) -> Command:
    """DO_SET_MODE with a custom mode (PX4: main, sub; ArduPilot: the mode number)."""
    return build(mavlink.MAV_CMD_DO_SET_MODE, float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                 custom_main, custom_sub)


def mission_start(first: int = 0, last: int = 0) -> Command:
    """MISSION_START from item ``first`` (0, 0 = the whole mission from its current item)."""
    return build(mavlink.MAV_CMD_MISSION_START, float(first), float(last))


def change_speed(speed_mps: float, speed_type: int = 1) -> Command:
    """DO_CHANGE_SPEED: type (0 airspeed, 1 ground speed), speed, throttle -1 = unchanged."""
    return build(mavlink.MAV_CMD_DO_CHANGE_SPEED, float(speed_type), speed_mps, -1.0)


def reposition(speed_mps: float, *, yaw: float = math.nan) -> Command:
    """DO_REPOSITION (a COMMAND_INT: lat/lon/alt go with it): speed, switch to guided."""
    return build(mavlink.MAV_CMD_DO_REPOSITION, speed_mps,
                 float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, yaw)


def loiter_unlimited() -> Command:
    return build(mavlink.MAV_CMD_NAV_LOITER_UNLIM)


def return_to_launch() -> Command:
    return build(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)


def message_interval(msg_id: int, rate_hz: float) -> Command:
    """SET_MESSAGE_INTERVAL: param3 must be 0 (ArduPilot denies anything else)."""
    return build(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate_hz)


def request_message(msg_id: int) -> Command:
    """REQUEST_MESSAGE: send ``msg_id`` once (e.g. HOME_POSITION)."""
    return build(mavlink.MAV_CMD_REQUEST_MESSAGE, float(msg_id))


def image_start_capture(interval_s: float) -> Command:
    return build(mavlink.MAV_CMD_IMAGE_START_CAPTURE, 0.0, interval_s, 0.0)


# ---------------------------------------------------------------------- sending


def ours(link: VehicleLink) -> Callable[[object], bool]:
    """The predicate "addressed to this link's ground station"."""
    me = (link.mav.srcSystem, link.mav.srcComponent)
    return lambda msg: addressed_to(msg, me)


def send_once(link: VehicleLink, cmd: Command) -> None:
    """Send ``cmd`` without awaiting its ACK (a request repeated until what it asks for
    arrives, e.g. REQUEST_MESSAGE HOME_POSITION)."""
    link.send(link.mav.command_long_encode(link.sysid or 0, AUTOPILOT_COMPID, cmd.command, 0,
                                           *cmd.params))


async def _acked(link: VehicleLink, expectations: Expectations, command: int,
                 send: Callable[[int], None], timeout_s: float | None, retries: int,
                 check: bool, vehicle_s: float | None = None) -> int:
    """Send (retrying) until the final COMMAND_ACK for ``command``; IN_PROGRESS waits on.
    ``timeout_s`` None: the patient default (wall floor and vehicle time per try);
    ``vehicle_s``: each try waits that much of the vehicle's time (``link.wall_for``)."""
    mine = ours(link)
    if vehicle_s is not None:  # a command of the search: a repeat does no harm
        timeout_s = link.wall_for(vehicle_s, REPEAT_FLOOR_S)
    patient = timeout_s is None
    ack = await request(expectations, send, "COMMAND_ACK", {"command": command},
                        lambda m: mine(m) and m.result != mavlink.MAV_RESULT_IN_PROGRESS,
                        progress=lambda m: mine(m) and m.result == mavlink.MAV_RESULT_IN_PROGRESS,
                        progress_limit=IN_PROGRESS_LIMIT,
                        timeout_s=COMMAND_WALL_S if timeout_s is None else timeout_s,
                        retries=retries,
                        vehicle_clock=(lambda: link.vehicle_time_s) if patient else None,
                        vehicle_s=COMMAND_VEHICLE_S, what=command_name(command))
    if check and ack.result != mavlink.MAV_RESULT_ACCEPTED:
        raise CommandFailed(command, ack.result, link.url)
    return int(ack.result)


async def send_command(
    link: VehicleLink,
    expectations: Expectations,
    cmd: Command,
    *,
    timeout_s: float | None = None,
    retries: int = 4,
    check: bool = True,
    vehicle_s: float | None = None,
) -> int:
    """:func:`command_long` for a built :class:`Command`."""
    return await command_long(link, expectations, cmd.command, cmd.params,
                              timeout_s=timeout_s, retries=retries, check=check,
                              vehicle_s=vehicle_s)


async def command_long(
    link: VehicleLink,
    expectations: Expectations,
    command: int,
    params: Sequence[float] = (),
    *,
    timeout_s: float | None = None,
    retries: int = 4,
    check: bool = True,
    vehicle_s: float | None = None,
) -> int:
    """Send COMMAND_LONG and await its COMMAND_ACK; returns the MAV_RESULT.

    Missing parameters are 0.  With ``check`` a result other than ACCEPTED
    raises :class:`CommandFailed`.
    """
    p = build(command, *params).params
    target = link.sysid or 0

    def send(attempt: int) -> None:
        link.send(
            link.mav.command_long_encode(target, AUTOPILOT_COMPID, command, min(attempt, 255), *p)
        )

    return await _acked(link, expectations, command, send, timeout_s, retries, check,
                        vehicle_s)


async def command_int(
    link: VehicleLink,
    expectations: Expectations,
    cmd: Command,
    lat: float,
    lon: float,
    alt: float,
    *,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    timeout_s: float | None = None,
    retries: int = 4,
    check: bool = True,
    vehicle_s: float | None = None,
) -> int:
    """COMMAND_INT (lat/lon as 1e-7 degrees, no float32 rounding) and its COMMAND_ACK."""
    p = cmd.params[:4]
    target = link.sysid or 0
    x, y = round(lat * 1e7), round(lon * 1e7)

    def send(_attempt: int) -> None:
        link.send(link.mav.command_int_encode(target, AUTOPILOT_COMPID, frame, cmd.command, 0, 0,
                                              *p, x, y, alt))

    return await _acked(link, expectations, cmd.command, send, timeout_s, retries, check,
                        vehicle_s)


# ---------------------------------------------------------------------- parameters


INT_PARAM_TYPES = frozenset({
    mavlink.MAV_PARAM_TYPE_UINT8, mavlink.MAV_PARAM_TYPE_INT8, mavlink.MAV_PARAM_TYPE_UINT16,
    mavlink.MAV_PARAM_TYPE_INT16, mavlink.MAV_PARAM_TYPE_UINT32, mavlink.MAV_PARAM_TYPE_INT32})


def param_to_wire(value: float, param_type: int, bytewise: bool) -> float:
    """The float a PARAM_SET carries: an integer's own bytes where the autopilot encodes
    parameters bytewise (PX4: MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE), else the value
    cast (ArduPilot)."""
    if bytewise and param_type in INT_PARAM_TYPES:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def param_from_wire(value: float, param_type: int, bytewise: bool) -> float:
    """The value a PARAM_VALUE carries (see :func:`param_to_wire`)."""
    if bytewise and param_type in INT_PARAM_TYPES:
        return float(struct.unpack("<i", struct.pack("<f", value))[0])
    return float(value)


async def param_set(
    link: VehicleLink,
    expectations: Expectations,
    name: str,
    value: float,
    *,
    param_type: int = mavlink.MAV_PARAM_TYPE_REAL32,
    bytewise: bool = False,
    timeout_s: float | None = None,
    retries: int = 4,
) -> float:
    """PARAM_SET, confirmed by the PARAM_VALUE echo; returns the value the vehicle holds."""
    target = link.sysid or 0
    wire = param_to_wire(value, param_type, bytewise)
    reply = await request(
        expectations,
        lambda _n: link.send(
            link.mav.param_set_encode(
                target, AUTOPILOT_COMPID, name.encode(), wire, param_type
            )
        ),
        "PARAM_VALUE",
        predicate=lambda m: m.param_id.rstrip("\x00") == name,
        timeout_s=COMMAND_WALL_S if timeout_s is None else timeout_s,
        retries=retries,
        vehicle_clock=(lambda: link.vehicle_time_s) if timeout_s is None else None,
        vehicle_s=COMMAND_VEHICLE_S,
        what=f"PARAM_SET {name}",
    )
    return param_from_wire(reply.param_value, reply.param_type, bytewise)


async def param_get(
    link: VehicleLink,
    expectations: Expectations,
    name: str,
    *,
    timeout_s: float = 0.4,
    retries: int = 2,
    bytewise: bool = False,
) -> float | None:
    """PARAM_REQUEST_READ by name; None if the vehicle has no such parameter (no answer).
    ``bytewise``: the autopilot encodes integer parameters bytewise (:func:`param_to_wire`)."""
    target = link.sysid or 0
    with contextlib.suppress(HandshakeTimeout):
        reply = await request(
            expectations,
            lambda _n: link.send(link.mav.param_request_read_encode(
                target, AUTOPILOT_COMPID, name.encode(), -1)),
            "PARAM_VALUE",
            predicate=lambda m: m.param_id.rstrip("\x00") == name,
            timeout_s=timeout_s,
            retries=retries,
        )
        return param_from_wire(reply.param_value, reply.param_type, bytewise)
    return None


async def first_param(link: VehicleLink, expectations: Expectations,
                      names: Sequence[str]) -> tuple[str, float] | None:
    """The first of ``names`` the vehicle has (parameters renamed between releases)."""
    for name in names:
        value = await param_get(link, expectations, name)
        if value is not None:
            return name, value
    return None


# ---------------------------------------------------------------------- alternatives

# Results that mean "not now" (PX4 validates a fresh mission for about a second after
# its ACK: DO_SET_MODE is TEMPORARILY_REJECTED, MISSION_START DENIED meanwhile).
NOT_YET = frozenset({mavlink.MAV_RESULT_TEMPORARILY_REJECTED, mavlink.MAV_RESULT_DENIED})


async def perform(
    link: VehicleLink,
    expectations: Expectations,
    alternatives: Sequence[Sequence[Command]],
    *,
    patience_s: float = 0.0,
    pause_s: float = 0.2,
    retries: int = 4,
    vehicle_s: float | None = None,
) -> None:
    """Do one of ``alternatives`` (each a sequence of commands), tried in order.

    While the answers are "not now" (:data:`NOT_YET`) the whole list is tried
    again, for up to ``patience_s`` of the vehicle's time, ``pause_s`` of its
    time apart; then the last failure is raised.
    """
    start = link.vehicle_time_s
    while True:
        last: Exception | None = None
        not_yet = False
        for steps in alternatives:
            try:
                for cmd in steps:
                    await send_command(link, expectations, cmd, retries=retries,
                                       vehicle_s=vehicle_s)
                return
            except CommandFailed as exc:
                last = exc
                not_yet = not_yet or exc.result in NOT_YET
            except HandshakeTimeout as exc:
                last = exc
        assert last is not None
        if not not_yet or link.vehicle_time_s - start >= patience_s:
            raise last
        mark = link.vehicle_time_s
        for _ in range(500):  # at most 5 s of wall time, whatever the vehicle's clock does
            if link.vehicle_time_s - mark >= pause_s:
                break
            await asyncio.sleep(0.01)


# ---------------------------------------------------------------------- streams


def stop_streams(link: VehicleLink, msg_ids: Sequence[int]) -> None:
    """SET_MESSAGE_INTERVAL -1 (stop) for each of ``msg_ids`` on this link, unanswered:
    what a ground station never reads, it does not let the vehicle send (PX4's onboard
    link streams about 2000 messages a second per vehicle at x5; with three on a
    loaded machine the ground station's socket overflowed and COMMAND_ACKs were lost).
    The ground-to-vehicle direction does not overflow, so sending once is enough; the
    setting holds for this link only (PX4 keeps intervals per MAVLink instance)."""
    for msg_id in msg_ids:
        send_once(link, build(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), -1.0))


async def ask_stream(
    link: VehicleLink,
    expectations: Expectations,
    msg_id: int,
    rate_hz: float,
    *,
    data_stream: int,
    stream_params: Sequence[str] = (),
    arrived: asyncio.Event | None = None,
    wait_s: float = 2.0,
) -> str:
    """Ask for ``msg_id`` at ``rate_hz``; returns how it was asked.

    SET_MESSAGE_INTERVAL first (param3 0: ArduPilot denies anything else); if it
    is refused, unanswered, or accepted but nothing ``arrived`` within
    ``wait_s``, the older ways too: REQUEST_DATA_STREAM for ``data_stream`` and
    the autopilot's stream-rate parameters (ArduPilot MAV1_POSITION / SR0_POSITION).
    """
    try:
        result = await send_command(link, expectations, message_interval(msg_id, rate_hz),
                                    retries=1, check=False)
    except HandshakeTimeout:
        result = None
    if result == mavlink.MAV_RESULT_ACCEPTED:
        if arrived is None:
            return "SET_MESSAGE_INTERVAL"
        waiter = asyncio.ensure_future(arrived.wait())
        try:
            await asyncio.wait({waiter}, timeout=wait_s)  # not wait_for: see upload_mission
        finally:
            waiter.cancel()
        if arrived.is_set():
            return "SET_MESSAGE_INTERVAL"
    how = "REQUEST_DATA_STREAM"
    link.send(link.mav.request_data_stream_encode(link.sysid or 0, AUTOPILOT_COMPID,
                                                  data_stream, max(1, round(rate_hz)), 1))
    for name in stream_params:
        with contextlib.suppress(HandshakeTimeout):
            await param_set(link, expectations, name, max(1, round(rate_hz)), retries=1)
            return f"{how} and {name}"
    return how
