"""A vehicle power-cycled mid-mission, and the mission clock a new search restarts (sans-IO)."""

from __future__ import annotations

from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from sim_autopilot.control import ControlError, Extensions
from sim_autopilot.links import Link
from sim_autopilot.mission_server import MissionItem
from sim_autopilot.vehicle import Vehicle, VehicleConfig


class Host:
    """Three real sans-IO vehicles under the extensions, with a settable clock."""

    def __init__(self) -> None:
        self.t = 0.0
        self.vehicles = {i: Vehicle(VehicleConfig(i, 47.4, 8.5, 488.0), 0.0) for i in (1, 2, 3)}
        self.links = {i: Link(i) for i in self.vehicles}
        self.frames: dict[int, list[tuple[float, bytes]]] = {i: [] for i in self.vehicles}
        self.ext = Extensions(self.vehicles, self.links, self.emit, self.kill, lambda: self.t)
        self.ext.install()

    def emit(self, sysid: int, msg: Any, now: float) -> int:
        if msg.get_type() == "TUNNEL":
            self.frames[sysid].append((now, bytes(msg.payload[: msg.payload_length])))
        return 1

    def kill(self, sysid: int, now: float) -> None:
        self.vehicles[sysid].kill(now)

    def camera(self, sysid: int, cmd: int, now: float) -> int:
        self.t = now
        msg = M.MAVLink_command_long_message(sysid, 1, cmd, 0, 0, 5.0, 0, 0, 0, 0, 0)
        return self.vehicles[sysid].command_hooks[cmd](msg, now)

    def tick(self, until: float) -> None:
        while self.t < until - 1e-9:
            self.t = round(self.t + 0.5, 6)
            self.ext.on_tick(self.t)


def frame_numbers(host: Host, sysid: int) -> list[int]:
    from mavsearch.protocol import CameraFrame

    return [CameraFrame.decode(p).frame for _, p in host.frames[sysid]]


def test_reboot_boots_it_on_the_ground_with_its_clock_from_zero_and_params_kept() -> None:
    host = Host()
    v = host.vehicles[2]
    v.params.set("NAV_LOITER_RAD", 33.0)
    v.mission.items = [MissionItem.__new__(MissionItem)]  # some mission
    v.armed, v.kin.alt, v.kin.airborne = True, 70.0, True
    host.camera(2, 2000, 100.0)
    host.t = 250.0
    assert host.ext.control.handle_request({"cmd": "reboot", "vehicle": 2})["ok"]
    assert not v.armed and v.kin.alt == 0.0 and not v.kin.airborne
    assert v.mission.items == []
    assert v._ms(260.0) == 10_000  # time_boot_ms counts from the reboot
    assert v.params["NAV_LOITER_RAD"] == 33.0
    assert not host.ext.cameras[2].running
    assert 2000 in v.command_hooks  # the camera is still installed


def test_a_dead_vehicle_cannot_be_rebooted() -> None:
    host = Host()
    host.vehicles[3].kill(5.0)
    with pytest.raises(ControlError, match="dead"):
        host.ext.control.reboot(3)


def test_the_mission_clock_restarts_only_when_no_camera_captures() -> None:
    host = Host()
    for i in (1, 2, 3):
        host.camera(i, 2000, 10.0)
    assert host.ext.clock.start_s == 10.0
    host.tick(40.0)
    # One camera restarted while the others capture (a rebooted vehicle): same mission,
    # and its frames are numbered by the mission's step.
    host.camera(2, 2001, 40.0)
    host.camera(2, 2000, 40.0)
    assert host.ext.clock.start_s == 10.0
    host.frames[2].clear()
    host.tick(50.0)
    assert frame_numbers(host, 2)[:3] == [6, 7, 8]  # (40 - 10) / 5 = 6
    # Every camera stopped, then started again (a second ground station's search).
    for i in (1, 2, 3):
        host.camera(i, 2001, 60.0)
    host.camera(1, 2000, 70.0)
    assert host.ext.clock.start_s == 70.0
    host.frames[1].clear()
    host.tick(80.0)
    assert frame_numbers(host, 1)[:2] == [0, 1]
