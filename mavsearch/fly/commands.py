"""Commands (COMMAND_LONG -> COMMAND_ACK) and parameter sets, via the handshake helper."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from mavsearch.fly.handshake import Expectations, request
from mavsearch.fly.link import AUTOPILOT_COMPID, VehicleLink, mavlink


class CommandFailed(RuntimeError):
    """The vehicle answered a command with a result other than ACCEPTED."""

    def __init__(self, command: int, result: int, url: str) -> None:
        self.command = command
        self.result = result
        cmd = mavlink.enums["MAV_CMD"].get(command)
        res = mavlink.enums["MAV_RESULT"].get(result)
        super().__init__(f"{url}: {cmd.name if cmd else command} -> {res.name if res else result}")


def _params(params: Sequence[float]) -> list[float]:
    # MAVSDK sends unused params as NaN; we do the same so vehicles see one convention.
    out = [float(p) for p in params][:7]
    return out + [math.nan] * (7 - len(out))


async def _acked(link: VehicleLink, expectations: Expectations, command: int,
                 send: Callable[[int], None], timeout_s: float, retries: int,
                 check: bool) -> int:
    """Send (retrying) until the final COMMAND_ACK for ``command``; IN_PROGRESS is skipped."""
    ack = await request(expectations, send, "COMMAND_ACK", {"command": command},
                        lambda m: m.result != mavlink.MAV_RESULT_IN_PROGRESS,
                        timeout_s=timeout_s, retries=retries)
    if check and ack.result != mavlink.MAV_RESULT_ACCEPTED:
        raise CommandFailed(command, ack.result, link.url)
    return int(ack.result)


async def command_long(
    link: VehicleLink,
    expectations: Expectations,
    command: int,
    params: Sequence[float] = (),
    *,
    timeout_s: float = 0.5,
    retries: int = 4,
    check: bool = True,
) -> int:
    """Send COMMAND_LONG and await its COMMAND_ACK; returns the MAV_RESULT.

    A retry bumps ``confirmation`` as the spec asks.  IN_PROGRESS acks are
    skipped (the final one follows).  With ``check`` a result other than
    ACCEPTED raises :class:`CommandFailed`.
    """
    p = _params(params)
    target = link.sysid or 0

    def send(attempt: int) -> None:
        link.send(
            link.mav.command_long_encode(target, AUTOPILOT_COMPID, command, min(attempt, 255), *p)
        )

    return await _acked(link, expectations, command, send, timeout_s, retries, check)


async def param_set(
    link: VehicleLink,
    expectations: Expectations,
    name: str,
    value: float,
    *,
    param_type: int = mavlink.MAV_PARAM_TYPE_REAL32,
    timeout_s: float = 0.5,
    retries: int = 4,
) -> float:
    """PARAM_SET, confirmed by the PARAM_VALUE echo; returns the value the vehicle holds."""
    target = link.sysid or 0
    reply = await request(
        expectations,
        lambda _n: link.send(
            link.mav.param_set_encode(
                target, AUTOPILOT_COMPID, name.encode(), float(value), param_type
            )
        ),
        "PARAM_VALUE",
        predicate=lambda m: m.param_id.rstrip("\x00") == name,
        timeout_s=timeout_s,
        retries=retries,
    )
    return float(reply.param_value)


async def command_int(
    link: VehicleLink,
    expectations: Expectations,
    command: int,
    params: Sequence[float],
    lat: float,
    lon: float,
    alt: float,
    *,
    frame: int = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    timeout_s: float = 0.5,
    retries: int = 4,
    check: bool = True,
) -> int:
    """COMMAND_INT (lat/lon as 1e-7 degrees, no float32 rounding) and its COMMAND_ACK."""
    p = _params(params)[:4]
    target = link.sysid or 0
    x, y = round(lat * 1e7), round(lon * 1e7)

    def send(_attempt: int) -> None:
        link.send(link.mav.command_int_encode(target, AUTOPILOT_COMPID, frame, command, 0, 0,
                                              *p, x, y, alt))

    return await _acked(link, expectations, command, send, timeout_s, retries, check)
