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
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from mavsearch.fly import commands
from mavsearch.fly.craft import FAILED, RELAUNCHING, Craft
from mavsearch.fly.handshake import HandshakeTimeout, request
from mavsearch.fly.launch import FlyError, launch
from mavsearch.fly.link import mavlink
from mavsearch.fly.mission_protocol import MissionRejected
from mavsearch.protocol import ACK_HELLO

if TYPE_CHECKING:
    from mavsearch.fly.runner import Runner

MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_CMD_IMAGE_STOP_CAPTURE = 2001
CAMERA_LEAD = 0.02  # of a step: the camera command is sent this much before the step time
CAMERA_START_TRIES = 12  # IMAGE_START_CAPTURE tries before a vehicle counts as camera-less
CAMERA_TRY_STEPS = 0.1  # of a step (vehicle time): how long each try waits for its answer
CAMERA_TRY_FLOOR_S = 0.2  # and at least this much wall time (a starved ground station)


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


async def start_camera(craft: Craft, step_s: float, *, tries: int = CAMERA_START_TRIES,
                       try_s: float | None = None) -> int | None:
    """IMAGE_START_CAPTURE (interval ``step_s``) until it is answered: the MAV_RESULT, or
    None if nothing came back after ``tries``.

    One lost reply concludes nothing: each try waits ``try_s`` of the vehicle's time
    (default a tenth of a step) for its COMMAND_ACK, and a camera frame stamped after
    the first try counts as ACCEPTED (the camera runs, its ACK was lost).  Retries
    carry ``confirmation`` > 0, which our camera answers without restarting the
    capture.  First a CAMERA_ACK hello, so the camera repeats frames until we
    acknowledge them.
    """
    link, exp = craft.link, craft.expectations
    wait_s = CAMERA_TRY_STEPS * step_s if try_s is None else try_s
    since = len(craft.frames)  # frames of this capture (on our clock: camera_since_s)
    for _ in range(3):  # three copies: one is enough (a lossy link loses some)
        craft.ack_frame(ACK_HELLO)
    for attempt in range(tries):
        fut = exp.expect("COMMAND_ACK", {"command": MAV_CMD_IMAGE_START_CAPTURE},
                         commands.ours(link))
        link.send(link.mav.command_long_encode(
            link.sysid or 0, 1, MAV_CMD_IMAGE_START_CAPTURE, min(attempt, 255),
            *commands.image_start_capture(step_s).params))
        end, floor = link.vehicle_now() + wait_s, time.monotonic() + CAMERA_TRY_FLOOR_S
        try:
            while not fut.done() and len(craft.frames) == since:
                if link.vehicle_now() >= end and time.monotonic() >= floor:
                    break
                # Woken by the ACK or a frame at once: frame 0 is step 0, and at 200x
                # a millisecond of polling is a fifth of a second of the step.
                craft.new_frame.clear()
                frame = asyncio.ensure_future(craft.new_frame.wait())
                try:
                    await asyncio.wait({fut, frame}, timeout=min(link.wall_for(wait_s) / 10,
                                                                 0.05))
                finally:
                    frame.cancel()
        finally:
            if not fut.done():
                fut.cancel()
        if not fut.cancelled() and fut.done():
            ack = fut.result()
            if ack.result != mavlink.MAV_RESULT_IN_PROGRESS:
                return int(ack.result)
        if len(craft.frames) != since:
            return mavlink.MAV_RESULT_ACCEPTED  # its frames say so: our ACK was lost
    return None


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
