"""Autopilot dialects: picked from HEARTBEAT.autopilot, mode numbers, how to start a mission."""

from __future__ import annotations

from mavsearch.fly.autopilots import ArduPilot, Autopilot, Px4, dialect_for, px4_custom_mode
from mavsearch.fly.link import mavlink


def test_registry_picks_the_dialect_from_the_heartbeat() -> None:
    assert isinstance(dialect_for(mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_FIXED_WING), Px4)
    ap = dialect_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_QUADROTOR)
    assert isinstance(ap, ArduPilot) and ap.copter
    plane = dialect_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_FIXED_WING)
    assert isinstance(plane, ArduPilot) and not plane.copter
    assert type(dialect_for(mavlink.MAV_AUTOPILOT_GENERIC, 0)) is Autopilot


def test_px4_modes_and_mission_start() -> None:
    px4 = Px4()
    assert px4_custom_mode(4, 4) == 0x04040000  # AUTO.MISSION: main << 16 | sub << 24
    assert px4.mode_name(0, px4_custom_mode(4, 4)) == "AUTO.MISSION"
    assert px4.mode_name(0, px4_custom_mode(4, 3)) == "AUTO.LOITER"
    assert px4.mode_name(0, px4_custom_mode(3)) == "POSCTL"
    # MAVSDK's way first (DO_SET_MODE 1, 4, 4), then MISSION_START as MAVProxy users do.
    (cmd1, p1), (cmd2, _) = px4.start_mission()
    assert cmd1 == mavlink.MAV_CMD_DO_SET_MODE and p1 == (1.0, 4.0, 4.0)
    assert cmd2 == mavlink.MAV_CMD_MISSION_START
    assert px4.loiter()[0][1] == (1.0, 4.0, 3.0)
    assert px4.first_waypoint_seq() == 0 and px4.supports_mission_int
    assert px4.is_armed(mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1) and not px4.is_armed(1)


def test_ardupilot_quirks() -> None:
    plane, copter = ArduPilot(), ArduPilot(copter=True)
    assert plane.mode_name(0, 10) == "AUTO" and copter.mode_name(0, 3) == "AUTO"
    assert plane.start_mission()[0][1] == (1.0, 10.0)
    assert copter.before_arm()[0][1] == (1.0, 4.0)  # GUIDED before arming a copter
    assert plane.first_waypoint_seq() == 1  # item 0 is home
    assert not plane.supports_mission_int and plane.position_zero_until_fix
