"""Each vehicle's camera: MAV_CMD_IMAGE_START_CAPTURE -> TUNNEL CAMERA_FRAME every interval.

``MAV_CMD_IMAGE_START_CAPTURE`` (2000; param2 = interval s, param3 = count,
0 = until stopped) starts capturing and ``MAV_CMD_IMAGE_STOP_CAPTURE`` (2001)
stops it; both arrive through the vehicle's ``command_hooks`` and the vehicle
sends the COMMAND_ACK.  Frame n (n = 0, 1, ...) is taken at vehicle time
``start + n * interval`` (frame 0 at once, on the tick right after the
COMMAND_ACK, stamped with the start time): the camera finds the cell the
vehicle is in (``GridGeo.latlon_to_cell``), asks the world what the sensor sees
over its footprint there (``World.observe(sysid, n, footprint)``: frame n is
decision step n) and sends a ``CameraFrame`` (``mavsearch/protocol.py``) to
the ground side through the vehicle's link.  The first camera to start starts
the mission clock (R(t) and the fault schedule count from it).

Frames that survive a lossy link: a ground side that sends ``CAMERA_ACK``
(any frame, or ``ACK_HELLO`` before the first) gets each frame sent again
every ``RESEND_FRACTION`` of the interval until it acknowledges that frame or
half an interval has passed (the ground decides a step by then), all in
vehicle time.  A ground side that never acknowledges gets each frame once.
A start repeated while capturing with the same interval (COMMAND_LONG
``confirmation`` > 0: the ground did not hear our ACK) is acknowledged again
and keeps the capture running on its schedule, rather than restarting it.

An interval that is missing (NaN, as MAVSDK sends unused params) or not
positive means the scenario's decision step ``step_s``; one below 10 ms or
infinite is denied.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.geo import GridGeo, footprint_cells
from mavsearch.protocol import (
    ACK_HELLO,
    CAMERA_ACK,
    CAMERA_FRAME,
    MAX_DETECTIONS,
    CameraFrame,
    Detection,
    PayloadError,
    decode_camera_ack,
)
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.telemetry import clamp_i16
from sim_autopilot.tunnel import Emit, tunnel

MAV_CMD_IMAGE_START_CAPTURE = mavlink2.MAV_CMD_IMAGE_START_CAPTURE  # 2000
MAV_CMD_IMAGE_STOP_CAPTURE = mavlink2.MAV_CMD_IMAGE_STOP_CAPTURE  # 2001
MIN_INTERVAL_S = 0.01  # vehicle time; a faster "camera" would only burn the tick loop
RESEND_FRACTION = 0.05  # of the interval: an unacknowledged frame goes again this often
KEEP_FRACTION = 0.5  # of the interval: and for this long after it was due


class VehicleFacts(Protocol):
    alive: bool
    lat: float
    lon: float
    command_hooks: dict[int, Callable[[Any, float], int]]


class WorldLike(Protocol):
    def observe(self, vehicle: int, step: int, cells: Any) -> Any: ...


@dataclass
class CameraCounters:
    frames: int = 0  # frames taken
    frames_lost: int = 0  # of those, dropped by the link's faults (first copy)
    resent: int = 0  # copies sent again, unacknowledged
    acked: int = 0  # frames the ground side acknowledged
    never_acked: int = 0  # given up on after KEEP_FRACTION of the interval, unacknowledged
    bad_acks: int = 0  # CAMERA_ACK payloads that do not decode
    detections: int = 0
    detections_truncated: int = 0  # more than fit one TUNNEL
    blinded: int = 0  # frames due while the camera was blind (control "blind"): never sent

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Camera:
    """One vehicle's camera (see the module docstring)."""

    def __init__(
        self,
        sysid: int,
        vehicle: VehicleFacts,
        emit: Emit,
        *,
        geo: GridGeo,
        grid_size: tuple[int, int],
        footprint_radius: int = 0,
        world: WorldLike | None = None,
        default_interval_s: float = 1.0,
        mission_clock: MissionClock | None = None,
    ) -> None:
        self.sysid = sysid
        self.vehicle = vehicle
        self.emit = emit
        self.geo = geo
        self.width, self.height = grid_size
        self.radius = footprint_radius
        self.world = world
        self.default_interval_s = default_interval_s
        self.clock = mission_clock if mission_clock is not None else MissionClock()
        self.counters = CameraCounters()
        self.running = False
        self.interval_s = default_interval_s
        self.count = 0  # 0 = until stopped
        self.start_s = 0.0
        self.first_frame = 0
        self.next_frame = 0
        self.others_capturing: Callable[[], bool] = lambda: False  # set by the fleet's extension
        self.ground_acks = False  # the ground side acknowledges frames: repeat until it does
        self._unacked: dict[int, tuple[Any, float, float]] = {}  # n -> (TUNNEL, due, last sent)
        self.blind_until = -math.inf  # vehicle time: a camera that takes nothing till then

    def install(self) -> None:
        self.vehicle.command_hooks[MAV_CMD_IMAGE_START_CAPTURE] = self.start_command
        self.vehicle.command_hooks[MAV_CMD_IMAGE_STOP_CAPTURE] = self.stop_command

    def take_acks(self, vehicle: Any) -> None:
        """Route CAMERA_ACK TUNNELs from the ground to us, the rest to the hook before
        (the radio's): install after the radio."""
        inner = vehicle.tunnel_hook

        def hook(msg: Any, now: float) -> None:
            if msg.payload_type == CAMERA_ACK:
                self.on_ack(bytes(msg.payload[: msg.payload_length]))
            elif inner is not None:
                inner(msg, now)

        vehicle.tunnel_hook = hook

    def on_ack(self, payload: bytes) -> None:
        try:
            n = decode_camera_ack(payload)
        except PayloadError:
            self.counters.bad_acks += 1
            return
        self.ground_acks = True
        if n != ACK_HELLO and self._unacked.pop(n, None) is not None:
            self.counters.acked += 1

    # ---------------------------------------------------------------- commands

    def start_command(self, msg: Any, now: float) -> int:
        interval, count = float(msg.param2), float(msg.param3)
        if math.isnan(count):
            count = 0.0
        if count < 0 or not math.isfinite(count) or count != int(count):
            return mavlink2.MAV_RESULT_DENIED
        if math.isnan(interval) or interval <= 0:
            interval = self.default_interval_s
        if not MIN_INTERVAL_S <= interval < math.inf:
            return mavlink2.MAV_RESULT_DENIED  # no camera shoots faster (nor every ~0 s)
        if getattr(msg, "confirmation", 0) > 0 and self.running and \
                (interval, int(count)) == (self.interval_s, self.count):
            return mavlink2.MAV_RESULT_ACCEPTED  # a retry of the start we run: keep its schedule
        self.start(now, interval, int(count), self.others_capturing())
        return mavlink2.MAV_RESULT_ACCEPTED

    def stop_command(self, msg: Any, now: float) -> int:
        self.stop()
        return mavlink2.MAV_RESULT_ACCEPTED

    def stop(self) -> None:
        self.running = False
        self._unacked.clear()

    def start(self, now: float, interval_s: float, count: int = 0,
              others_capturing: bool = False) -> None:
        self.clock.start(now, others_capturing)
        self.running = True
        self.interval_s = interval_s
        self.count = count
        self.start_s = now
        # Frames are numbered on the mission clock: a camera (re)started while the
        # mission runs (a rebooted vehicle) sends the step it shoots, not 0.
        self.first_frame = round(self.clock.mission_time(now) / interval_s)
        self.next_frame = 0
        self._unacked.clear()
        # Frame 0 is due now and goes out on the fleet's next tick (it asks
        # for one at next_due()), so the COMMAND_ACK reaches the ground first.

    # ------------------------------------------------------------------ frames

    def next_due(self) -> float | None:
        """Vehicle time of the next frame, None when not capturing (or dead: never again)."""
        if not self.vehicle.alive or not (self.running or self._unacked):
            return None  # (the fleet asks every camera on every tick)
        due = [t + self.resend_s for _, _, t in self._unacked.values()]
        if self.running:
            due.append(self.start_s + self.next_frame * self.interval_s)
        return min(due) if due else None

    @property
    def resend_s(self) -> float:
        return RESEND_FRACTION * self.interval_s

    def on_tick(self, now: float) -> None:
        # A late tick (high --speed) takes every frame that fell due, in order.
        while self.running and self.vehicle.alive:
            due = self.start_s + self.next_frame * self.interval_s
            if due > now + 1e-9:
                break
            self.shoot(self.first_frame + self.next_frame, due)
            self.next_frame += 1
            if self.count and self.next_frame >= self.count:
                self.running = False
        self._resend(now)

    def _resend(self, now: float) -> None:
        """Unacknowledged frames again, until acknowledged or KEEP_FRACTION of the
        interval after they were due."""
        if not self._unacked:
            return
        if not self.vehicle.alive:
            self._unacked.clear()
            return
        for n, (msg, due, last) in list(self._unacked.items()):
            if now - due > KEEP_FRACTION * self.interval_s:
                del self._unacked[n]
                self.counters.never_acked += 1
            elif now - last >= self.resend_s - 1e-9:
                self.emit(self.sysid, msg, now)
                self.counters.resent += 1
                self._unacked[n] = (msg, due, now)

    def frame(self, n: int, at_s: float) -> CameraFrame:
        """Frame n as seen from where the vehicle is now, stamped with its due time."""
        x, y = self.geo.latlon_to_cell(self.vehicle.lat, self.vehicle.lon)
        detections: list[tuple[int, int, int]] = []
        if self.world is not None:
            cells = footprint_cells(x, y, self.radius, self.width, self.height)
            detections = self.world.observe(self.sysid, n, cells).detections()
        if len(detections) > MAX_DETECTIONS:
            self.counters.detections_truncated += len(detections) - MAX_DETECTIONS
            detections = detections[:MAX_DETECTIONS]
        self.counters.detections += len(detections)
        return CameraFrame(
            frame=n,
            # On the vehicle's own boot clock, as its telemetry (a rebooted one restarts it).
            time_boot_ms=round((at_s - getattr(self.vehicle, "boot", 0.0)) * 1000),
            # Far off the grid the cell may not fit the frame's int16: any
            # cell out there is equally "outside", so clamp rather than fail.
            x=clamp_i16(x),
            y=clamp_i16(y),
            detections=tuple(Detection(*d) for d in detections),
        )

    def shoot(self, n: int, at_s: float) -> None:
        if at_s < self.blind_until:  # a camera fault: the vehicle flies on, no frame
            self.counters.blinded += 1
            return
        frame = self.frame(n, at_s)
        self.counters.frames += 1
        msg = tunnel(CAMERA_FRAME, frame.encode())
        if not self.emit(self.sysid, msg, at_s):
            self.counters.frames_lost += 1
        if self.ground_acks:
            self._unacked[n] = (msg, at_s, at_s)
