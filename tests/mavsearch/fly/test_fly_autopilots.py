"""Autopilot dialects: picked from HEARTBEAT.autopilot, mode numbers, how to start a mission."""

from __future__ import annotations

import math

from mavsearch.fly.autopilots import (
    FLIGHT,
    TAKEOFF,
    ArduPilot,
    Autopilot,
    Px4,
    dialect_for,
    px4_custom_mode,
)
from mavsearch.fly.commands import param_from_wire, param_to_wire
from mavsearch.fly.link import mavlink
from sim_autopilot.params import decode, encode


def test_registry_picks_the_dialect_from_the_heartbeat() -> None:
    fw = dialect_for(mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_FIXED_WING)
    assert isinstance(fw, Px4) and not fw.rotorcraft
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
    assert px4.in_mission(px4_custom_mode(4, 4)) and not px4.in_mission(px4_custom_mode(4, 3))
    # MAVSDK's way first (DO_SET_MODE 1, 4, 4), then MISSION_START as MAVProxy users do.
    ((cmd1, p1),), ((cmd2, _),) = px4.start_mission()
    assert cmd1 == mavlink.MAV_CMD_DO_SET_MODE and p1 == (1.0, 4.0, 4.0, 0.0, 0.0, 0.0, 0.0)
    assert cmd2 == mavlink.MAV_CMD_MISSION_START
    assert px4.loiter()[0][0].params[:3] == (1.0, 4.0, 3.0)
    assert px4.first_waypoint_seq() == 0
    assert px4.is_armed(mavlink.MAV_MODE_FLAG_SAFETY_ARMED | 1) and not px4.is_armed(1)
    # PX4 reads NAV_TAKEOFF's param7 as AMSL; yaw NaN = unchanged, lat/lon NaN = here
    # (PX4 SITL given 0, 0 switches to TAKEOFF and never climbs), every other param 0.
    _, params = px4.takeoff(488.0, 30.0)
    assert params[6] == 518.0 and all(math.isnan(params[i]) for i in (3, 4, 5))
    assert [p for i, p in enumerate(params) if i not in (3, 4, 5, 6)] == [0.0] * 3


def test_ardupilot_quirks() -> None:
    plane, copter = ArduPilot(), ArduPilot(rotorcraft=True)
    assert plane.mode_name(0, 10) == "AUTO" and copter.mode_name(0, 3) == "AUTO"
    assert plane.in_mission(10) and copter.in_mission(3) and not copter.in_mission(4)
    # MISSION_START also restarts a completed mission; the mode way goes through the hold
    # mode: GUIDED for a copter (its LOITER follows the pilot's throttle), LOITER for a plane.
    (first,), (hold, auto) = copter.start_mission()
    assert first.command == mavlink.MAV_CMD_MISSION_START
    assert (hold.params[1], auto.params[1]) == (4.0, 3.0)
    assert copter.loiter()[0][0].params[1] == 4.0 and plane.loiter()[0][0].params[1] == 12.0
    assert plane.start_mission()[1][0].params[1] == 12.0
    assert copter.before_arm()[0].params[:2] == (1.0, 4.0)  # GUIDED before arming a copter
    assert plane.first_waypoint_seq() == 1  # item 0 is home
    assert plane.position_zero_until_fix and plane.takeoff_by_mission
    assert not copter.takeoff_by_mission
    # ArduCopter reads param7 above home; nothing NaN (ArduPilot SITL dies on it).
    _, params = copter.takeoff(488.0, 30.0)
    assert params[6] == 30.0 and not any(math.isnan(p) for p in params)
    assert plane.speed_type == 0 and copter.speed_type == 1  # ArduPlane: airspeed


def test_integer_parameters_go_bytewise_to_px4_and_cast_to_ardupilot() -> None:
    int32, real32 = mavlink.MAV_PARAM_TYPE_INT32, mavlink.MAV_PARAM_TYPE_REAL32
    wire = param_to_wire(2, int32, bytewise=True)
    assert wire != 2.0 and param_from_wire(wire, int32, bytewise=True) == 2.0
    assert wire == encode(2, int32) and decode(wire, int32) == 2.0  # as PX4's bytes
    assert param_to_wire(2, int32, bytewise=False) == 2.0  # ArduPilot casts
    assert param_to_wire(0.5, real32, bytewise=True) == 0.5  # floats are floats


def test_px4_holds_the_mission_landing_requirement_for_the_flight() -> None:
    px4 = dialect_for(mavlink.MAV_AUTOPILOT_PX4, mavlink.MAV_TYPE_FIXED_WING)
    assert px4.params_bytewise
    [held] = [p for p in px4.held_params() if p.scope == FLIGHT]
    # rc.fw_defaults sets 2 (landing required): "Mission rejected: Landing waypoint/pattern
    # required" on a rolling search mission, then MISSION_START DENIED "No valid mission".
    assert held.name == "MIS_TKO_LAND_REQ" and held.stopping is not None
    assert 2.0 in held.stopping and 0.0 not in held.stopping
    assert held.value == 0.0 and held.param_type == mavlink.MAV_PARAM_TYPE_INT32
    # Only for the take-off: PX4 disarms 10 s after arming without taking off.
    assert [(p.name, p.value) for p in px4.held_params() if p.scope == TAKEOFF] == [
        ("COM_DISARM_PRFLT", 60.0)]
    ardupilot = dialect_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, mavlink.MAV_TYPE_FIXED_WING)
    assert not ardupilot.params_bytewise and ardupilot.held_params() == ()
