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
from mavsearch.protocol import CAMERA_FRAME, MAX_DETECTIONS, CameraFrame, Detection
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.telemetry import clamp_i16
from sim_autopilot.tunnel import Emit, tunnel

MAV_CMD_IMAGE_START_CAPTURE = mavlink2.MAV_CMD_IMAGE_START_CAPTURE  # 2000
MAV_CMD_IMAGE_STOP_CAPTURE = mavlink2.MAV_CMD_IMAGE_STOP_CAPTURE  # 2001
MIN_INTERVAL_S = 0.01  # vehicle time; a faster "camera" would only burn the tick loop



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
    frames_lost: int = 0  # of those, dropped by the link's faults
    detections: int = 0
    detections_truncated: int = 0  # more than fit one TUNNEL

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

    def install(self) -> None:
        self.vehicle.command_hooks[MAV_CMD_IMAGE_START_CAPTURE] = self.start_command
        self.vehicle.command_hooks[MAV_CMD_IMAGE_STOP_CAPTURE] = self.stop_command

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
        self.start(now, interval, int(count), self.others_capturing())
        return mavlink2.MAV_RESULT_ACCEPTED

    def stop_command(self, msg: Any, now: float) -> int:
        self.running = False
        return mavlink2.MAV_RESULT_ACCEPTED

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
        # Frame 0 is due now and goes out on the fleet's next tick (it asks
        # for one at next_due()), so the COMMAND_ACK reaches the ground first.

    # ------------------------------------------------------------------ frames

    def next_due(self) -> float | None:
        """Vehicle time of the next frame, None when not capturing (or dead: never again)."""
        if not (self.running and self.vehicle.alive):
            return None
        return self.start_s + self.next_frame * self.interval_s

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
        frame = self.frame(n, at_s)
        self.counters.frames += 1
        if not self.emit(self.sysid, tunnel(CAMERA_FRAME, frame.encode()), at_s):
            self.counters.frames_lost += 1
