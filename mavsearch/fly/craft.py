"""What the ground side knows about one vehicle: its link, its agent, its telemetry.

A :class:`Craft` is fed by its link (a listener): heartbeat (mode, armed,
last heard), GLOBAL_POSITION_INT, MISSION_CURRENT, and TUNNEL payloads
(camera frames for this vehicle, radio snapshots from its neighbours).  It
holds no policy: the runner decides what to do with it.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field, replace

from mavsearch.core.agent import Agent, Decision
from mavsearch.fly.autopilots import Autopilot, HeldParam
from mavsearch.fly.handshake import Expectations
from mavsearch.fly.link import AUTOPILOT_COMPID, Message, VehicleLink, tunnel_message
from mavsearch.protocol import (
    CAMERA_ACK,
    CAMERA_FRAME,
    CameraFrame,
    PayloadError,
    encode_camera_ack,
)

# Link states shown to the operator.
CONNECTING, READY, SEARCHING, LOST, DONE = "connecting", "ready", "searching", "lost", "done"
RELAUNCHING, FAILED = "relaunching", "failed"  # after a reboot: flying back in, or given up
REBOOT_BACKWARDS_S = 10.0  # time_boot_ms this far behind the last sample: the vehicle rebooted


@dataclass
class Position:
    lat: float
    lon: float
    rel_alt_m: float
    alt_amsl_m: float
    heading_deg: float
    time_s: float  # vehicle time of the sample


@dataclass
class Craft:
    index: int  # 0-based, as the agents
    link: VehicleLink
    agent: Agent
    dialect: Autopilot = field(default_factory=Autopilot)
    expectations: Expectations = field(default_factory=Expectations)
    status: str = CONNECTING
    position: Position | None = None
    mode: str = "?"
    armed: bool = False
    mission_current: int = -1
    home: tuple[float, float] | None = None  # HOME_POSITION lat, lon: the autopilot has a fix
    home_at_s: float | None = None  # the last vehicle time when it arrived
    gps_fix: int | None = None  # GPS_RAW_INT.fix_type, where it reaches us
    frames: dict[int, CameraFrame] = field(default_factory=dict)
    frame_garbage: int = 0
    last_decision: Decision | None = None
    neighbours: int = 0
    uploads: int = 0
    upload_retries: int = 0
    upload_failures: int = 0
    uploads_skipped: int = 0  # plans its confirmed mission already flew (dispatch.py)
    plans_superseded: int = 0  # plans replaced by a newer one before they were sent
    refused_outside: int = 0  # missions not sent: a waypoint outside the area's margin
    # Parameters fly set, with the vehicle's own values: given back when their scope ends.
    held_params: list[tuple[HeldParam, float]] = field(default_factory=list)
    lost_count: int = 0
    rejoined_count: int = 0
    lost_since_step: int | None = None
    lost_wall: float = 0.0  # monotonic time it was marked lost
    lost_vehicle_s: float = 0.0  # its clock (last message) when it was marked lost
    in_time_wall: float = 0.0  # monotonic time of its last news not behind the swarm's
    boots: int = 0  # reboots seen (its boot clock went backwards)
    boots_handled: int = 0  # of those, relaunched (or given up on) by the runner
    relaunches: int = 0
    last_heard_vehicle_s: float | None = None  # its own clock at its last message
    # Camera frames on the swarm's clock: frames stamped before camera_since_s are a
    # previous capture's (dropped, counted); with mission_t0_s (its own vehicle time
    # of mission time 0) frames are numbered by their stamp, so a camera restarted
    # after a reboot still numbers frames by decision step.
    step_s: float = 1.0
    camera_since_s: float | None = None
    mission_t0_s: float | None = None
    stale_frames: int = 0
    no_frames_noted: bool = False  # said once: camera started, no frame came
    camera_frames: int = 0  # frames its own camera sent, ever (not only those kept)
    duplicate_frames: int = 0  # copies of a frame already in (a repeat for a lost ack)
    # A gap in its positions (vehicle time of the last before, the first after) that the
    # step loop has yet to judge: a loss found on its return, or a stalled vehicle.
    silence: tuple[float, float] | None = None
    mode_changes: int = 0  # during the search (the runner counts them)
    foreign_mode_changes: int = 0  # of those, not after a command of ours
    # (craft, mode before, mode now): the autopilot's heartbeat names another mode.
    on_mode: Callable[[Craft, str, str], None] | None = None
    on_radio: Callable[[int, Message], None] | None = None
    on_frame: Callable[[Craft, CameraFrame], None] | None = None
    got_position: asyncio.Event = field(default_factory=asyncio.Event)
    new_frame: asyncio.Event = field(default_factory=asyncio.Event)
    # The dispatcher (one per craft) takes the newest plan; older ones are dropped.
    pending_plan: object = None
    plan_ready: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def number(self) -> int:
        return self.index + 1

    def attach(self) -> None:
        self.link.listeners.append(self.expectations.feed)
        self.link.listeners.append(self._on_message)

    def _on_message(self, msg: Message) -> None:
        mtype = msg.get_type()
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() != AUTOPILOT_COMPID:
                return  # another component of the vehicle (a camera): not its mode
            was, self.mode = self.mode, self.dialect.mode_name(msg.base_mode, msg.custom_mode)
            self.armed = self.dialect.is_armed(msg.base_mode)
            if was != self.mode and self.on_mode is not None:
                self.on_mode(self, was, self.mode)
        elif mtype == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0 and self.dialect.position_zero_until_fix:
                return  # ArduPilot before its EKF has a fix
            t = msg.time_boot_ms / 1000.0
            if self.position is not None and t < self.position.time_s - REBOOT_BACKWARDS_S:
                self.boots += 1  # the runner sees it and relaunches the vehicle
            self.last_heard_vehicle_s = t
            hdg = msg.hdg / 100.0 if msg.hdg != 65535 else float("nan")
            self.position = Position(msg.lat / 1e7, msg.lon / 1e7, msg.relative_alt / 1000.0,
                                     msg.alt / 1000.0, hdg, msg.time_boot_ms / 1000.0)
            self.got_position.set()
        elif mtype == "HOME_POSITION":
            if msg.latitude or msg.longitude:
                self.home = (msg.latitude / 1e7, msg.longitude / 1e7)
                self.home_at_s = self.link.vehicle_time_s
        elif mtype == "GPS_RAW_INT":
            self.gps_fix = int(msg.fix_type)
        elif mtype == "MISSION_CURRENT":
            self.mission_current = int(msg.seq)
        elif mtype == "TUNNEL":
            if msg.payload_type == CAMERA_FRAME:
                try:
                    frame = CameraFrame.decode(bytes(msg.payload[: msg.payload_length]))
                except PayloadError:
                    self.frame_garbage += 1
                    return
                # Every copy is acknowledged (our last ack may have been lost); the
                # camera repeats a frame until it is (docs/protocol.md).
                self.ack_frame(frame.frame)
                self.camera_frames += 1
                on_clock = self.on_swarm_clock(frame)
                if on_clock is None:
                    self.stale_frames += 1
                    return
                self.add_frame(on_clock)
            elif self.on_radio is not None:
                self.on_radio(self.index, msg)

    def ack_frame(self, n: int) -> None:
        """CAMERA_ACK for frame ``n`` as its camera numbered it (ACK_HELLO: none yet)."""
        self.link.send(tunnel_message(self.link, CAMERA_ACK, encode_camera_ack(n)))

    def on_swarm_clock(self, frame: CameraFrame) -> CameraFrame | None:
        """The frame numbered by decision step, None if from before our camera start."""
        t = frame.time_boot_ms / 1000.0
        if self.camera_since_s is None or t < self.camera_since_s - 1e-3:
            return None
        if self.mission_t0_s is None:  # the first start: frame n is step n
            self.mission_t0_s = t - frame.frame * self.step_s
            return frame
        n = round((t - self.mission_t0_s) / self.step_s)
        return frame if n == frame.frame else replace(frame, frame=n)

    def add_frame(self, frame: CameraFrame) -> None:
        if frame.frame in self.frames:
            self.duplicate_frames += 1
        else:
            self.frames[frame.frame] = frame
            if self.on_frame is not None:
                self.on_frame(self, frame)
            self.new_frame.set()

    @property
    def dropped(self) -> int:
        return self.link.counters.dropped + self.frame_garbage
