"""Camera: frames at the interval, the vehicle's cell, detections as World.observe says.

The vehicle is a stand-in holding a position and command hooks (what the
camera reads of a vehicle); frames travel through a real Link and are parsed
by pymavlink on the ground side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.geo import GridGeo, footprint_cells
from mavsearch.protocol import ACK_HELLO, CAMERA_FRAME, CameraFrame, encode_camera_ack
from mavsearch.scenario import load_scenario
from mavsearch.world import World
from sim_autopilot.camera import KEEP_FRACTION, RESEND_FRACTION, Camera
from sim_autopilot.links import Link
from sim_autopilot.mission_clock import MissionClock

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo.toml"


@dataclass
class Spot:
    lat: float
    lon: float
    alive: bool = True
    command_hooks: dict[int, Any] = field(default_factory=dict)


def command(cmd: int, p2: float = 0.0, p3: float = 0.0) -> mavlink2.MAVLink_command_long_message:
    return mavlink2.MAVLink_command_long_message(1, 1, cmd, 0, 0, p2, p3, 0, 0, 0, 0)


class Rig:
    def __init__(self, radius: int = 0, seed: int = 5) -> None:
        self.scenario = load_scenario(DEMO)
        self.geo = GridGeo.from_area(self.scenario.area)
        self.vehicle = Spot(*self.geo.cell_center_latlon(4, 8))
        self.link = Link(2)
        self.ground = mavlink2.MAVLink(None, 255, 190)
        self.frames: list[CameraFrame] = []
        self.clock = MissionClock()
        area = self.scenario.area
        self.camera = Camera(
            2,
            self.vehicle,
            self.emit,
            geo=self.geo,
            grid_size=(area.width, area.height),
            footprint_radius=radius,
            world=World(self.scenario, seed),
            default_interval_s=self.scenario.step_s,
            mission_clock=self.clock,
        )
        self.camera.install()

    def emit(self, sysid: int, msg: Any, now: float) -> int:
        assert sysid == 2
        out = self.link.send(msg, now)
        for _, data in out:
            for m in self.ground.parse_buffer(data) or []:
                assert m.get_type() == "TUNNEL" and m.payload_type == CAMERA_FRAME
                self.frames.append(CameraFrame.decode(bytes(m.payload[: m.payload_length])))
        return len(out)

    def run(self, until: float, dt: float = 0.1, t: float = 0.0) -> None:
        while t <= until + 1e-9:
            self.camera.on_tick(t)
            t += dt

    def hook(self, cmd: int, now: float, p2: float = 0.0, p3: float = 0.0) -> int:
        return self.vehicle.command_hooks[cmd](command(cmd, p2, p3), now)


def test_frames_arrive_at_the_interval_counting_from_zero() -> None:
    rig = Rig()
    assert rig.hook(2000, 10.0, p2=2.0) == mavlink2.MAV_RESULT_ACCEPTED
    assert rig.frames == []  # the ACK goes first ...
    assert rig.camera.next_due() == 10.0
    rig.camera.on_tick(10.0)
    assert [f.frame for f in rig.frames] == [0]  # ... and frame 0 on the very next tick
    rig.run(17.0, t=10.0)
    assert [f.frame for f in rig.frames] == [0, 1, 2, 3]
    assert [f.time_boot_ms for f in rig.frames] == [10_000, 12_000, 14_000, 16_000]
    assert rig.clock.start_s == 10.0  # the first camera starts the mission


def test_count_limits_the_frames_and_stop_ends_them() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=1.0, p3=3.0)
    rig.run(10.0)
    assert [f.frame for f in rig.frames] == [0, 1, 2]
    rig.frames.clear()
    rig.hook(2000, 20.0, p2=1.0)  # until stopped
    rig.run(22.5, t=20.0)
    assert rig.hook(2001, 22.5) == mavlink2.MAV_RESULT_ACCEPTED
    rig.run(30.0, t=22.5)
    assert [f.frame for f in rig.frames] == [0, 1, 2]


def test_missing_interval_means_the_decision_step() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=math.nan, p3=math.nan)  # MAVSDK sends NaN for unused params
    rig.run(11.0)
    assert [f.time_boot_ms for f in rig.frames] == [0, 5000, 10_000]


@pytest.mark.parametrize(("p2", "p3"), [(1.0, -1.0), (1.0, 2.5), (1e-6, 0.0), (math.inf, 0.0)])
def test_bad_count_or_interval_is_denied(p2: float, p3: float) -> None:
    rig = Rig()
    assert rig.hook(2000, 0.0, p2=p2, p3=p3) == mavlink2.MAV_RESULT_DENIED
    rig.run(3.0)
    assert rig.frames == [] and not rig.camera.running


def test_a_late_tick_takes_every_frame_that_fell_due() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=1.0)
    rig.camera.on_tick(3.5)
    assert [f.frame for f in rig.frames] == [0, 1, 2, 3]


@pytest.mark.parametrize("radius", [0, 2])
def test_frames_carry_the_vehicles_cell_and_what_the_world_observes(radius: int) -> None:
    rig = Rig(radius=radius)
    truth = World(rig.scenario, 5)  # same scenario, same seed: the same world
    area = rig.scenario.area
    path = [(4, 8), (5, 8), (6, 9), (13, 3), (3, 3), (0, 0), (15, 11)]
    rig.hook(2000, 0.0, p2=1.0)
    for k, (x, y) in enumerate(path):
        lat, lon = rig.geo.grid_to_latlon(x + 0.3, y + 0.7)  # anywhere inside the cell
        rig.vehicle.lat, rig.vehicle.lon = lat, lon
        rig.camera.on_tick(float(k))
    assert [(f.x, f.y) for f in rig.frames[1:]] == path[1:]
    seen = 0
    for f in rig.frames:
        cells = footprint_cells(f.x, f.y, radius, area.width, area.height)
        expect = truth.observe(2, f.frame, cells).detections()
        assert [(d.x, d.y, d.target_id) for d in f.detections] == expect
        seen += len(expect)
    assert rig.camera.counters.detections == seen


def test_dead_vehicle_takes_no_frames() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=1.0)
    rig.camera.on_tick(0.0)
    rig.vehicle.alive = False
    rig.run(5.0)
    assert len(rig.frames) == 1
    assert rig.camera.next_due() is None  # the fleet must not keep waking up for it


def test_frames_the_link_drops_are_counted() -> None:
    rig = Rig()
    rig.link.faults.set("up", loss=1.0)
    rig.hook(2000, 0.0, p2=1.0)
    rig.run(4.0)
    assert rig.frames == []
    assert rig.camera.counters.frames == rig.camera.counters.frames_lost == 5


def test_detections_over_a_target_cell_are_reported() -> None:
    # Put the vehicle on a target's cell with pd = 0.9: over 40 seeds the
    # world detects it most of the time, and every report names that target.
    rig0 = Rig()
    hits = 0
    for seed in range(40):
        rig = Rig(seed=seed)
        cells, alive = World(rig0.scenario, seed).target_cells(0)
        x, y = (int(v) for v in cells[0])
        assert alive[0]
        rig.vehicle.lat, rig.vehicle.lon = rig.geo.cell_center_latlon(x, y)
        rig.hook(2000, 0.0, p2=1.0, p3=1.0)
        rig.camera.on_tick(0.0)
        ids = {d.target_id for d in rig.frames[0].detections}
        hits += 0 in ids
        assert ids <= set(np.flatnonzero(alive).tolist()) | {-1}
    assert hits >= 28  # Binomial(40, 0.9): P(< 28) < 1e-4


def test_a_vehicle_far_off_the_grid_still_gets_frames() -> None:
    rig = Rig()
    rig.vehicle.lat, rig.vehicle.lon = -47.0, -171.0  # the other side of the Earth
    rig.hook(2000, 0.0, p2=1.0, p3=1.0)
    rig.camera.on_tick(0.0)
    [frame] = rig.frames
    assert frame.detections == ()
    assert not (0 <= frame.x < 16 and 0 <= frame.y < 12)


def _ack(rig: Rig, n: int) -> None:
    rig.camera.on_ack(encode_camera_ack(n))


def test_a_ground_that_acknowledges_gets_each_frame_until_it_acknowledges_it() -> None:
    rig = Rig()
    _ack(rig, ACK_HELLO)  # "I acknowledge frames": from now on they are repeated
    rig.hook(2000, 0.0, p2=2.0)
    gap = RESEND_FRACTION * 2.0
    rig.camera.on_tick(0.0)
    assert rig.camera.next_due() == pytest.approx(gap)  # the repeat wakes the fleet
    rig.run(2 * gap + 1e-6, dt=gap / 2)
    assert [f.frame for f in rig.frames] == [0, 0, 0]  # sent, then again every gap
    _ack(rig, 0)
    rig.run(1.9, dt=gap / 2, t=2 * gap + 0.01)
    assert [f.frame for f in rig.frames] == [0, 0, 0]  # acknowledged: no more copies
    assert rig.camera.counters.acked == 1 and rig.camera.counters.resent == 2


def test_an_unacknowledged_frame_is_given_up_after_half_an_interval() -> None:
    rig = Rig()
    _ack(rig, ACK_HELLO)
    rig.link.faults.set("up", loss=1.0)  # nothing arrives, so nothing is acknowledged
    rig.hook(2000, 0.0, p2=2.0)
    rig.run(1.99, dt=0.01)
    c = rig.camera.counters
    assert c.frames == 1 and c.never_acked == 1
    # Every gap within the half interval (the tick's rounding may take the last one).
    assert round(KEEP_FRACTION / RESEND_FRACTION) - 1 <= c.resent <= round(
        KEEP_FRACTION / RESEND_FRACTION)
    assert rig.camera.next_due() == pytest.approx(2.0)  # only the next frame now


def test_a_ground_that_never_acknowledges_gets_each_frame_once() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=1.0)
    rig.run(3.0, dt=0.01)
    assert [f.frame for f in rig.frames] == [0, 1, 2, 3]
    assert rig.camera.counters.resent == 0


def test_a_repeated_start_keeps_the_capture_on_its_schedule() -> None:
    rig = Rig()
    rig.hook(2000, 0.0, p2=2.0)
    rig.run(3.0)  # frames 0 and 1 at 0 s and 2 s
    retry = mavlink2.MAVLink_command_long_message(1, 1, 2000, 1, 0, 2.0, 0, 0, 0, 0, 0)
    assert rig.vehicle.command_hooks[2000](retry, 3.0) == mavlink2.MAV_RESULT_ACCEPTED
    rig.run(4.5, t=3.1)
    assert [f.time_boot_ms for f in rig.frames] == [0, 2000, 4000]  # not restarted at 3 s
    # A fresh start (confirmation 0) is a new capture, as before.
    rig.hook(2000, 5.0, p2=2.0)
    rig.camera.on_tick(5.0)
    assert rig.frames[-1].time_boot_ms == 5000


def test_a_malformed_ack_is_counted() -> None:
    rig = Rig()
    rig.camera.on_ack(b"\x01\x02")
    assert rig.camera.counters.bad_acks == 1 and not rig.camera.ground_acks
