"""A fresh mission state on every vehicle, and vehicles brought back after a reboot.

:func:`establish` runs once per vehicle after connecting: whatever a previous
ground station left running (the emulator still flying the last search, a
camera still capturing, an old mission), fly starts from its own state: the
camera is stopped (so that the emulator's mission clock starts again with our
camera start, ``docs/protocol.md``) and the mission is cleared.  A vehicle
that refuses to clear its mission is refused with one line saying why.

:func:`relaunch` brings back a vehicle heard again after a reboot (its boot
clock went backwards, or it is disarmed): armed and taken off again to its
holding point (:func:`mavsearch.fly.launch.launch`), its clock tied to the
swarm's (its own vehicle time of mission time 0), its camera started on a step
boundary of the swarm clock, so that its frames are numbered by decision step
like everyone else's; then it rejoins the search from the cell it reports.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import TYPE_CHECKING

from mavsearch.fly import commands
from mavsearch.fly.craft import FAILED, RELAUNCHING, Craft
from mavsearch.fly.handshake import HandshakeTimeout, request
from mavsearch.fly.launch import FlyError, launch
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import MissionRejected

if TYPE_CHECKING:
    from mavsearch.fly.runner import Runner

MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_CMD_IMAGE_STOP_CAPTURE = 2001
CAMERA_LEAD = 0.02  # of a step: the camera command is sent this much before the step time


async def stop_camera(craft: Craft) -> int | None:
    """IMAGE_STOP_CAPTURE, best effort: the MAV_RESULT, None if unanswered."""
    try:
        return await commands.command_long(craft.link, craft.expectations,
                                           MAV_CMD_IMAGE_STOP_CAPTURE, (0.0,), retries=2,
                                           check=False)
    except HandshakeTimeout:
        return None


async def clear_mission(craft: Craft) -> None:
    """MISSION_CLEAR_ALL until its MISSION_ACK; raises FlyError if refused."""
    link = craft.link

    def send(_attempt: int) -> None:
        link.send(link.mav.mission_clear_all_encode(link.sysid or 0, 1,
                                                    mavlink.MAV_MISSION_TYPE_MISSION))

    try:
        # Sent once: a repeated clear landing during the first upload would cancel it.
        ack = await request(craft.expectations, send, "MISSION_ACK",
                            {"mission_type": mavlink.MAV_MISSION_TYPE_MISSION},
                            timeout_s=2.0, retries=0)
    except HandshakeTimeout:
        return  # some autopilots do not answer a clear; the first upload replaces it anyway
    if ack.type != mavlink.MAV_MISSION_ACCEPTED:
        raise FlyError(f"vehicle {craft.number} ({link.url}) refused to clear its mission "
                       f"(MAV_MISSION_RESULT {ack.type}): another ground station may be "
                       "flying it")


async def establish(craft: Craft) -> None:
    """Fly's own mission state on one vehicle (see the module docstring)."""
    await stop_camera(craft)
    await clear_mission(craft)
    craft.frames.clear()
    craft.camera_since_s = None  # frames from a capture not ours are dropped
    craft.mission_t0_s = None


async def start_camera_at_step(craft: Craft, vehicle_now: Callable[[Craft], float],
                               mission_now: Callable[[], float], step_s: float,
                               timeout_s: float) -> int:
    """Tie the craft's clock to the swarm's and start its camera at the next step time.

    Returns the step of its first frame.  ``vehicle_now(craft)``: its own clock;
    ``mission_now()``: the swarm's mission time.
    """
    craft.mission_t0_s = vehicle_now(craft) - mission_now()
    first = math.floor((vehicle_now(craft) - craft.mission_t0_s) / step_s) + 1
    due = craft.mission_t0_s + first * step_s - CAMERA_LEAD * step_s
    deadline = asyncio.get_running_loop().time() + timeout_s
    while vehicle_now(craft) < due:
        if asyncio.get_running_loop().time() > deadline:
            raise FlyError(f"vehicle {craft.number}: its clock did not reach step {first}")
        await asyncio.sleep(0.002)
    craft.frames.clear()
    craft.camera_since_s = craft.link.vehicle_time_s  # its clock when last heard: <= now
    await commands.command_long(craft.link, craft.expectations, MAV_CMD_IMAGE_START_CAPTURE,
                                (0.0, step_s, 0.0), retries=2)
    return first


RELAUNCH_ERRORS = (FlyError, HandshakeTimeout, commands.CommandFailed, MissionRejected,
                   TimeoutError)


async def relaunch(runner: Runner, c: Craft) -> None:
    """Bring a rebooted vehicle back into the search, or mark it failed (module docstring)."""
    sc = runner.scenario
    c.status = RELAUNCHING
    runner.pause_dispatch(c)
    c.relaunches += 1
    c.camera_since_s = None  # whatever its camera sent before now is not on our clock
    c.mission_t0_s = None
    c.frames.clear()
    runner.event("relaunching", c, armed=c.armed,
                 rel_alt_m=None if c.position is None else round(c.position.rel_alt_m, 1))
    timeout = runner.opt.prepare_timeout_s  # the first launch's bound
    try:
        c.got_position.clear()
        if not await runner._wait_event(c.got_position, timeout):
            raise FlyError(f"vehicle {c.number}: no position after its reboot")
        await stop_camera(c)
        await launch(c, sc.vehicles[c.index], sc.area.cell_m, runner.geo, runner.log, timeout)
        first = await start_camera_at_step(c, runner.vehicle_now, runner.mission_now, sc.step_s,
                                           timeout)
    except RELAUNCH_ERRORS as exc:
        c.status = FAILED
        runner.event("relaunch_failed", c, why=str(exc) or type(exc).__name__)
        return
    runner.rejoin(c, first)
    runner.event("relaunched", c, first_step=first, cell=[c.agent.state.x, c.agent.state.y])
