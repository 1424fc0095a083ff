"""The vehicle sans-IO: real pymavlink messages in, what PX4 would answer out."""

from __future__ import annotations

import math
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from mavsearch.geo import WGS84, GridGeo
from sim_autopilot import modes
from sim_autopilot.commands import HANDLERS
from sim_autopilot.vehicle import Vehicle, VehicleConfig

HOME = (47.397742, 8.545594, 488.0)
NAN = float("nan")
_GCS = M.MAVLink(None, srcSystem=245, srcComponent=190)


def gcs(msg: Any) -> Any:
    """Stamp a message as coming from a MAVSDK-like ground station."""
    msg.pack(_GCS)
    return msg


def make(vehicle_type: str = "fixed-wing", **kw: Any) -> Vehicle:
    """A vehicle of a scenario's airframe (20 m/s, 100 m unless told)."""
    kw.setdefault("cruise_speed_mps", 20.0)
    kw.setdefault("altitude_m", 100.0)
    return Vehicle(VehicleConfig(1, *HOME, vehicle_type=vehicle_type, **kw), 0.0)


def cmd(v: Vehicle, command: int, *params: float, now: float = 0.0) -> list[Any]:
    p = [*params, *[NAN] * (7 - len(params))]
    return v.handle(gcs(M.MAVLink_command_long_message(1, 1, command, 0, *p)), now)


def ack_of(out: list[Any], command: int) -> int:
    acks = [m for m in out if m.get_type() == "COMMAND_ACK" and m.command == command]
    assert len(acks) == 1, [m.get_type() for m in out]
    assert (acks[0].target_system, acks[0].target_component) == (245, 190)
    return acks[0].result


def run(v: Vehicle, t0: float, t1: float, dt: float = 0.05) -> list[Any]:
    out: list[Any] = []
    n = round((t1 - t0) / dt)
    for i in range(1, n + 1):
        out.extend(v.tick(t0 + i * dt))
    return out


def of(out: list[Any], kind: str) -> list[Any]:
    return [m for m in out if m.get_type() == kind]


# ---------------------------------------------------------------- heartbeat and streams


@pytest.mark.parametrize(
    ("vtype", "mav_type"),
    [("fixed-wing", M.MAV_TYPE_FIXED_WING), ("multicopter", M.MAV_TYPE_QUADROTOR)],
)
def test_heartbeat_is_px4_at_1hz_vehicle_time(vtype: str, mav_type: int) -> None:
    v = make(vtype)
    hbs = of(v.tick(0.0) + run(v, 0.0, 10.0), "HEARTBEAT")
    assert len(hbs) == 11  # t = 0, 1, ..., 10
    hb = hbs[0]
    assert (hb.type, hb.autopilot) == (mav_type, M.MAV_AUTOPILOT_PX4)
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_STANDBY
    assert (
        ack_of(
            cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0, now=10.0),
            M.MAV_CMD_COMPONENT_ARM_DISARM,
        )
        == M.MAV_RESULT_ACCEPTED
    )
    hb = of(v.tick(10.01), "HEARTBEAT")[0]  # a mode/arm change is announced at once
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == M.MAV_STATE_ACTIVE


def test_default_streams_and_health_bits() -> None:
    v = make()
    out = v.tick(0.0) + run(v, 0.0, 2.0)
    kinds = {m.get_type() for m in out}
    for kind in (
        "GLOBAL_POSITION_INT",
        "ATTITUDE",
        "SYS_STATUS",
        "VFR_HUD",
        "BATTERY_STATUS",
        "EXTENDED_SYS_STATE",
        "HOME_POSITION",
        "SYSTEM_TIME",
        "MISSION_CURRENT",
    ):
        assert kind in kinds
    sys_status = of(out, "SYS_STATUS")[0]
    for bit in (M.MAV_SYS_STATUS_SENSOR_GPS, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert sys_status.onboard_control_sensors_present & bit
        assert sys_status.onboard_control_sensors_health & bit
    pos = of(out, "GLOBAL_POSITION_INT")[0]
    assert (pos.lat, pos.lon, pos.alt) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7), 488000)
    assert of(out, "EXTENDED_SYS_STATE")[0].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    # GLOBAL_POSITION_INT at PX4's 5 Hz over 2 s of vehicle time.
    assert len(of(out, "GLOBAL_POSITION_INT")) == 11


def test_set_message_interval_and_request_message() -> None:
    v = make()
    v.tick(0.0)
    out = cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 500_000)
    assert ack_of(out, M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
    assert len(of(run(v, 0.0, 10.0), "GLOBAL_POSITION_INT")) in (20, 21)
    cmd(v, M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1, now=10.0)
    assert of(run(v, 10.0, 12.0), "ATTITUDE") == []
    out = cmd(v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now=12.0)
    assert ack_of(out, M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
    (version,) = of(out, "AUTOPILOT_VERSION")
    for cap in (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
    ):
        assert version.capabilities & cap
    out = cmd(v, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, now=12.0)
    assert ack_of(out, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES) == M.MAV_RESULT_ACCEPTED
    assert len(of(out, "AUTOPILOT_VERSION")) == 1
    out = cmd(v, M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, now=12.0)
    assert of(out, "HOME_POSITION")[0].latitude == round(HOME[0] * 1e7)
    assert (
        ack_of(cmd(v, M.MAV_CMD_REQUEST_MESSAGE, 9999), M.MAV_CMD_REQUEST_MESSAGE)
        == M.MAV_RESULT_DENIED
    )


def test_ping_is_answered_to_its_sender() -> None:
    v = make()
    (pong,) = v.handle(gcs(M.MAVLink_ping_message(123456, 7, 0, 0)), 0.0)
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (
        123456,
        7,
        245,
        190,
    )


def test_unknown_commands_are_unsupported_and_others_ignored() -> None:
    v = make()
    assert ack_of(cmd(v, 31337), 31337) == M.MAV_RESULT_UNSUPPORTED
    # Addressed to another system: not ours to answer.
    other = gcs(
        M.MAVLink_command_long_message(7, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    )
    assert v.handle(other, 0.0) == []
    assert not v.armed


def test_command_hooks_answer_their_commands() -> None:
    v = make()
    seen: list[float] = []
    v.command_hooks[M.MAV_CMD_IMAGE_START_CAPTURE] = lambda msg, now: seen.append(msg.param2) or 0
    out = cmd(v, M.MAV_CMD_IMAGE_START_CAPTURE, 0, 5.0, 0)
    assert ack_of(out, M.MAV_CMD_IMAGE_START_CAPTURE) == M.MAV_RESULT_ACCEPTED
    assert seen == [5.0]


ALL_MODES = [
    modes.MANUAL,
    modes.POSCTL,
    modes.ALTCTL,
    modes.OFFBOARD,
    modes.AUTO_TAKEOFF,
    modes.AUTO_LOITER,
    modes.AUTO_RTL,
    modes.AUTO_LAND,
    modes.AUTO_MISSION,
]


@pytest.mark.parametrize("how", ["long", "int", "set_mode"])
def test_px4_modes_round_trip(how: str) -> None:
    v = make()
    load_mission(v, [(100.0, 0.0)])
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for mode in ALL_MODES:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if mode == modes.OFFBOARD:  # PX4 wants a setpoint stream first
            v.handle(gcs(setpoint()), 0.0)
        if how == "int":
            msg = M.MAVLink_command_int_message(
                1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, base, mode.main, mode.sub, NAN, 0, 0, NAN
            )
            out = v.handle(gcs(msg), 0.0)
        elif how == "set_mode":  # PX4 turns it into a DO_SET_MODE and ACKs that
            out = v.handle(gcs(M.MAVLink_set_mode_message(1, base, mode.custom_mode)), 0.0)
        else:
            out = cmd(v, M.MAV_CMD_DO_SET_MODE, base, mode.main, mode.sub)
        assert ack_of(out, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
        hb = v.build(M.MAVLINK_MSG_ID_HEARTBEAT, 0.0)
        assert hb.custom_mode == (mode.main << 16) | (mode.sub << 24)
        assert modes.decode_custom_mode(hb.custom_mode) == mode
        auto = bool(hb.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED)
        assert auto == (mode.main in (modes.MAIN_AUTO, modes.MAIN_OFFBOARD))
    # AUTO without a sub mode is no PX4 mode.
    assert (
        ack_of(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, 4, 0), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_DENIED
    )


def setpoint() -> Any:
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 0, 0, -20, 0, 0, 0, 0, 0, 0, 0, 0
    )


def test_offboard_needs_a_setpoint_stream_when_armed() -> None:
    v = make()
    off = modes.OFFBOARD
    # Disarmed, the mode may be chosen ahead (PX4 checks it at arming).
    assert ack_of(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, off.main), M.MAV_CMD_DO_SET_MODE) == 0
    cmd(v, M.MAV_CMD_DO_SET_MODE, 1, modes.AUTO_LOITER.main, modes.AUTO_LOITER.sub)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    rejected = M.MAV_RESULT_TEMPORARILY_REJECTED
    assert ack_of(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, off.main), M.MAV_CMD_DO_SET_MODE) == rejected
    v.handle(gcs(setpoint()), 10.0)
    late = cmd(v, M.MAV_CMD_DO_SET_MODE, 1, off.main, now=11.5)  # beyond COM_OF_LOSS_T
    assert ack_of(late, M.MAV_CMD_DO_SET_MODE) == rejected and v.mode == modes.AUTO_LOITER
    v.handle(gcs(setpoint()), 12.0)
    ok = cmd(v, M.MAV_CMD_DO_SET_MODE, 1, off.main, now=12.5)
    assert ack_of(ok, M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED and v.mode == off


def test_mission_mode_needs_a_mission() -> None:
    v = make()
    assert (
        ack_of(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, 4, 4), M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_DENIED
    )
    assert (
        ack_of(cmd(v, M.MAV_CMD_MISSION_START, 0, 0), M.MAV_CMD_MISSION_START)
        == M.MAV_RESULT_DENIED
    )


def test_no_disarm_in_flight_without_force() -> None:
    v = make()
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF, now=0.0)
    run(v, 0.0, 30.0)
    assert v.airborne
    assert (
        ack_of(cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, now=30.0), M.MAV_CMD_COMPONENT_ARM_DISARM)
        == M.MAV_RESULT_DENIED
    )
    assert v.armed


# ---------------------------------------------------------------- parameters


def test_params_list_read_set_persist() -> None:
    v = make()
    listing = v.handle(gcs(M.MAVLink_param_request_list_message(1, 1)), 0.0)
    names = {m.param_id for m in listing}
    assert {
        "FW_AIRSPD_TRIM",
        "NAV_ACC_RAD",
        "NAV_LOITER_RAD",
        "COM_DL_LOSS_T",
        "NAV_DLL_ACT",
    } <= names
    assert all(m.param_count == len(listing) for m in listing)
    (val,) = v.handle(
        gcs(M.MAVLink_param_set_message(1, 1, b"NAV_ACC_RAD", 25.0, M.MAV_PARAM_TYPE_REAL32)), 0.0
    )
    assert val.param_value == 25.0
    (read,) = v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, b"NAV_ACC_RAD", -1)), 1.0)
    assert read.param_value == 25.0
    # Integers travel bytewise, as PX4 sends them.
    from sim_autopilot.params import decode, encode

    raw = encode(2, M.MAV_PARAM_TYPE_INT32)
    (val,) = v.handle(
        gcs(M.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", raw, M.MAV_PARAM_TYPE_INT32)), 0.0
    )
    assert val.param_type == M.MAV_PARAM_TYPE_INT32
    assert decode(val.param_value, val.param_type) == 2
    assert v.params["NAV_DLL_ACT"] == 2
    assert (
        v.handle(gcs(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH_PARAM", -1)), 0.0) == []
    )


# ---------------------------------------------------------------- flight


def load_mission(
    v: Vehicle,
    legs: list[tuple[float, float]],
    alt: float = 50.0,
    now: float = 0.0,
    speed: float | None = None,
) -> Any:
    """Upload waypoints at (east, north) metres from home through the mission protocol."""
    geo = GridGeo(HOME[0], HOME[1], 1.0)
    items = []
    for i, (e, n) in enumerate(legs):
        lat, lon = geo.metres_to_latlon(e, n)
        items.append(
            M.MAVLink_mission_item_int_message(
                1,
                1,
                i,
                M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                M.MAV_CMD_NAV_WAYPOINT,
                0,
                1,
                0,
                10.0,
                0,
                NAN,
                round(lat * 1e7),
                round(lon * 1e7),
                alt,
                0,
            )
        )
    if speed is not None:
        items.insert(
            1,
            M.MAVLink_mission_item_int_message(
                1,
                1,
                1,
                M.MAV_FRAME_MISSION,
                M.MAV_CMD_DO_CHANGE_SPEED,
                0,
                1,
                1,
                speed,
                -1,
                0,
                0,
                0,
                0,
                0,
            ),
        )
        for i, it in enumerate(items):
            it.seq = i
    out = v.handle(gcs(M.MAVLink_mission_count_message(1, 1, len(items), 0)), now)
    for it in items:
        assert of(out, "MISSION_REQUEST_INT")[-1].seq == it.seq
        out = v.handle(gcs(it), now)
    assert of(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    return geo


def local(v: Vehicle, geo: GridGeo) -> tuple[float, float]:
    return geo.latlon_to_metres(v.lat, v.lon)


def test_takeoff_climbs_then_holds() -> None:
    v = make(altitude_m=80.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(cmd(v, M.MAV_CMD_NAV_TAKEOFF), M.MAV_CMD_NAV_TAKEOFF) == M.MAV_RESULT_ACCEPTED
    assert v.mode == modes.AUTO_TAKEOFF
    run(v, 0.0, 60.0)
    assert v.mode == modes.AUTO_LOITER  # PX4: takeoff ends in Hold
    assert v.alt_rel_m == pytest.approx(80.0, abs=2.0)
    assert v.alt_amsl_m == pytest.approx(488.0 + 80.0, abs=2.0)


@pytest.mark.parametrize("vtype", ["fixed-wing", "multicopter"])
def test_mission_reaches_every_item_in_order(vtype: str) -> None:
    v = make(vtype, cruise_speed_mps=20.0 if vtype == "fixed-wing" else 8.0)
    geo = load_mission(v, [(0.0, 400.0), (400.0, 400.0), (400.0, 0.0)], speed=15.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert (
        ack_of(cmd(v, M.MAV_CMD_DO_SET_MODE, 1, 4, 4), M.MAV_CMD_DO_SET_MODE)
        == M.MAV_RESULT_ACCEPTED
    )
    out = run(v, 0.0, 300.0)
    reached = [m.seq for m in of(out, "MISSION_ITEM_REACHED")]
    assert reached == [0, 1, 2, 3]  # waypoint, change-speed, waypoint, waypoint
    currents = [m.seq for m in of(out, "MISSION_CURRENT")]
    assert currents == sorted(currents) and currents[-1] == 3
    assert of(out, "MISSION_CURRENT")[-1].mission_state == M.MISSION_STATE_COMPLETE
    e, n = local(v, geo)
    if vtype == "multicopter":  # it stops and hovers on the last item
        assert math.hypot(e - 400.0, n) < 1.0
        assert v.kin.speed == pytest.approx(0.0, abs=0.01)
    else:  # it circles the last item at the loiter radius
        radius = math.hypot(e - 400.0, n)
        assert 40.0 < radius < 200.0
        assert v.kin.speed == pytest.approx(15.0, abs=0.5)  # DO_CHANGE_SPEED as a mission item
    assert v.alt_rel_m == pytest.approx(50.0, abs=1.0)


def test_new_mission_in_flight_replaces_the_old_without_stalling() -> None:
    v = make()
    geo = load_mission(v, [(0.0, 3000.0), (0.0, 6000.0)])
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    run(v, 0.0, 60.0)
    assert v.airborne and v.mission.current == 0
    load_mission(v, [(-1500.0, 1200.0)], now=60.0)  # replace: one waypoint to the west
    speeds = []
    out: list[Any] = []
    for i in range(1, 2001):
        out.extend(v.tick(60.0 + i * 0.05))
        speeds.append(v.kin.speed)
    assert min(speeds) > 15.0  # never stalls
    assert v.alt_rel_m == pytest.approx(50.0, abs=1.0)
    assert [m.seq for m in of(out, "MISSION_ITEM_REACHED")] == [0]
    e, n = local(v, geo)
    assert math.hypot(e + 1500.0, n - 1200.0) < 200.0


def test_reposition_and_change_speed_and_rtl() -> None:
    v = make()
    geo = GridGeo(HOME[0], HOME[1], 1.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 40.0)
    lat, lon = geo.metres_to_latlon(2000.0, 0.0)
    out = cmd(v, M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat, lon, 488.0 + 120.0, now=40.0)
    assert ack_of(out, M.MAV_CMD_DO_REPOSITION) == M.MAV_RESULT_ACCEPTED
    assert (
        ack_of(cmd(v, M.MAV_CMD_DO_CHANGE_SPEED, 0, 26.0, -1, now=40.0), M.MAV_CMD_DO_CHANGE_SPEED)
        == M.MAV_RESULT_ACCEPTED
    )
    run(v, 40.0, 240.0)
    e, n = local(v, geo)
    assert math.hypot(e - 2000.0, n) < 250.0
    assert v.alt_rel_m == pytest.approx(120.0, abs=1.0)
    assert v.kin.speed == pytest.approx(26.0, abs=0.5)
    cmd(v, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, now=240.0)
    run(v, 240.0, 400.0)
    e, n = local(v, geo)
    assert math.hypot(e, n) < 250.0  # circling over home (fixed-wing RTL)


def test_an_airframe_cruising_at_the_scenario_speed_has_half_again_above_it() -> None:
    """A scenario's cruise is the airframe's, with a ceiling 1.5 x above it (PX4 copter
    as plane): a late vehicle told to speed up does, up to the ceiling."""
    v = make("multicopter", cruise_speed_mps=20.0)
    assert v.params["MPC_XY_VEL_MAX"] == pytest.approx(30.0)
    geo = GridGeo(HOME[0], HOME[1], 1.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 60.0)
    lat, lon = geo.metres_to_latlon(20_000.0, 0.0)
    cmd(v, M.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat, lon, 488.0 + 50.0, now=60.0)
    for asked, flown, t in ((26.0, 26.0, 60.0), (45.0, 30.0, 120.0)):
        cmd(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, asked, -1, now=t)
        run(v, t, t + 60.0)
        assert v.kin.speed == pytest.approx(flown, abs=0.5)


def test_multicopter_rtl_lands_and_disarms() -> None:
    v = make("multicopter", cruise_speed_mps=6.0, altitude_m=15.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 20.0)
    assert v.alt_rel_m == pytest.approx(15.0, abs=1.0)
    cmd(v, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, now=20.0)
    run(v, 20.0, 80.0)
    assert not v.airborne and not v.armed
    assert v.alt_rel_m == 0.0


def test_position_agrees_with_pyproj_geodesy() -> None:
    v = make(heading_deg=90.0, altitude_m=400.0)  # east, a long straight climb
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 60.0, dt=0.2)
    assert v.mode == modes.AUTO_TAKEOFF
    travelled = v.kin.distance_to(v.home_e, v.home_n)
    _, _, geodesic = WGS84.inv(HOME[1], HOME[0], v.lon, v.lat)
    assert travelled > 500.0
    assert geodesic == pytest.approx(travelled, rel=1e-6)


@pytest.mark.parametrize(
    ("action", "mode"), [(0, modes.AUTO_MISSION), (2, modes.AUTO_RTL), (1, modes.AUTO_LOITER)]
)
def test_data_link_loss_follows_nav_dll_act(action: int, mode: modes.Px4Mode) -> None:
    v = make()
    v.params.set("NAV_DLL_ACT", action)
    load_mission(v, [(0.0, 5000.0)])
    v.handle(gcs(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)), 0.0)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    run(v, 0.0, 9.0)
    assert v.mode == modes.AUTO_MISSION  # COM_DL_LOSS_T = 10 s not yet over
    assert v.datalink_losses == 0
    run(v, 9.0, 20.0)
    assert v.mode == mode
    assert v.datalink_losses == 1  # counted whatever the action, once per loss
    run(v, 20.0, 40.0)
    assert v.datalink_losses == 1
    v.handle(gcs(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)), 40.0)
    run(v, 40.0, 41.0)
    assert not v.link_lost and not v.failsafe
    run(v, 41.0, 60.0)
    assert v.datalink_losses == 2


def test_killed_vehicle_falls_silent_for_good() -> None:
    v = make()
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 30.0)
    v.kill(30.0)
    assert not v.alive
    assert run(v, 30.0, 60.0) == []
    assert cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=60.0) == []
    assert v.alt_rel_m == 0.0  # it fell


def _nav(
    seq: int,
    command: int,
    e: float,
    n: float,
    alt: float,
    p1: float = 0.0,
    geo: GridGeo | None = None,
) -> Any:
    geo = geo or GridGeo(HOME[0], HOME[1], 1.0)
    lat, lon = geo.metres_to_latlon(e, n)
    return gcs(
        M.MAVLink_mission_item_int_message(
            1,
            1,
            seq,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            command,
            0,
            1,
            p1,
            0,
            0,
            NAN,
            round(lat * 1e7),
            round(lon * 1e7),
            alt,
            0,
        )
    )


@pytest.mark.parametrize("vtype", ["fixed-wing", "multicopter"])
def test_takeoff_loiter_time_and_land_items(vtype: str) -> None:
    v = make(vtype, cruise_speed_mps=18.0 if vtype == "fixed-wing" else 6.0)
    plan = [
        _nav(0, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 40.0),
        _nav(1, M.MAV_CMD_NAV_LOITER_TIME, 0, 300.0, 40.0, p1=30.0),
        _nav(2, M.MAV_CMD_NAV_LAND, 300.0, 300.0, 0.0),
    ]
    out = v.handle(gcs(M.MAVLink_mission_count_message(1, 1, 3, 0)), 0.0)
    for it in plan:
        out = v.handle(it, 0.0)
    assert of(out, "MISSION_ACK")[0].type == M.MAV_MISSION_ACCEPTED
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_MISSION_START, 0, 0)
    reached: dict[int, float] = {}
    t = 0.0
    while t < 900.0 and v.armed:
        t += 0.1
        for m in of(v.tick(t), "MISSION_ITEM_REACHED"):
            reached.setdefault(m.seq, t)
    assert sorted(reached) == [0, 1, 2]
    assert reached[0] < reached[1] < reached[2]
    assert not v.airborne and not v.armed  # landed and disarmed, as PX4
    e, n = v.geo.latlon_to_metres(v.lat, v.lon)
    assert math.hypot(e - (v.home_e + 300.0), n - (v.home_n + 300.0)) < 250.0


def test_fixed_wing_land_command_descends_and_disarms() -> None:
    v = make()
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    cmd(v, M.MAV_CMD_NAV_TAKEOFF)
    run(v, 0.0, 40.0)
    assert ack_of(cmd(v, M.MAV_CMD_NAV_LAND, now=40.0), M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    states = {m.landed_state for m in of(run(v, 40.0, 200.0), "EXTENDED_SYS_STATE")}
    assert M.MAV_LANDED_STATE_LANDING in states
    assert not v.airborne and not v.armed


def test_hostile_command_parameters_never_break_the_vehicle() -> None:
    """NaN, infinities and absurd numbers in every command: answered, and telemetry still packs."""
    import random

    rng = random.Random(1)
    odd = [0.0, 1.0, -1.0, -2.0, NAN, math.inf, -math.inf, 1e30, -1e30, 4.0, 21196.0, 47.4, 500.0]
    for vtype in ("fixed-wing", "multicopter"):
        v = make(vtype)
        commands = [*HANDLERS, 31337]
        t = 0.0
        for _ in range(1500):
            t += 0.2
            c = rng.choice(commands)
            p = [rng.choice(odd) for _ in range(7)]
            if rng.random() < 0.5:
                msg = M.MAVLink_command_long_message(1, 1, c, 0, *p)
            else:
                msg = M.MAVLink_command_int_message(
                    1,
                    1,
                    rng.choice([0, 2, 3, 5, 6]),
                    c,
                    0,
                    0,
                    *p[:4],
                    rng.randint(-(2**31), 2**31 - 1),
                    rng.randint(-(2**31), 2**31 - 1),
                    p[6],
                )
            out = v.handle(gcs(msg), t) + v.tick(t)
            assert len(of(out, "COMMAND_ACK")) == 1
            for m in out:
                m.pack(_GCS)  # every field within its wire range
        assert math.isfinite(v.lat) and math.isfinite(v.lon) and math.isfinite(v.alt_amsl_m)


@pytest.mark.parametrize(("first", "expected"), [(0.0, 0), (1.0, 1), (NAN, 2)])
def test_mission_start_param1_picks_the_first_item_as_px4(first: float, expected: int) -> None:
    v = make()
    load_mission(v, [(0.0, 1000.0), (1000.0, 1000.0), (1000.0, 0.0), (0.0, 0.0)])
    cmd(v, M.MAV_CMD_DO_SET_MISSION_CURRENT, 2)
    assert v.mission.current == 2
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack_of(cmd(v, M.MAV_CMD_MISSION_START, first, NAN), M.MAV_CMD_MISSION_START) == 0
    assert v.mission.current == expected  # 0 restarts (MAVProxy's MISSION_START 0 0)


# ---------------------------------------------------------------- when a vehicle is advanced


def test_a_vehicle_is_due_for_a_stream_a_handled_message_or_its_longest_idle() -> None:
    from sim_autopilot.vehicle import MAX_IDLE_S

    v = make()
    v.advance(0.0)  # every stream sent at boot
    first = min(1.0 / hz for hz in v.dialect.default_rates().values())  # ATTITUDE, 15 Hz
    assert not v.due(first / 2)  # nothing due between
    assert v.due(first)
    v.advance(first)
    assert not v.due(first + 0.01)
    cmd(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, now=first + 0.01)  # a handled message
    assert v.due(first + 0.01)
    v.advance(first + 0.01)
    for mid in v.dialect.default_rates():  # every stream off: only the idle bound is left
        v.set_interval(mid, -1.0, first + 0.01)
    v.advance(first + 0.02)
    assert not v.due(first + 0.02 + MAX_IDLE_S / 2)
    assert v.due(first + 0.02 + MAX_IDLE_S)


def test_the_fleet_advances_only_due_vehicles_and_all_at_a_camera_frame() -> None:
    import asyncio

    from sim_autopilot import cli

    class Clock:
        t = 0.0
        speed = 1.0

        def now(self) -> float:
            return self.t

    async def go() -> tuple[list[float], list[float], list[float]]:
        args = cli.build_parser().parse_args(["--vehicles", "3", "--gcs-port-base", "9",
                                              "--port-step", "1"])
        fleet, scenario = cli.build(args)
        clock = Clock()
        fleet.clock = clock  # type: ignore[assignment]
        ext = cli.install_extensions(fleet, scenario, 0, **cli.control.extension_options(args))
        t0 = fleet.vehicles[0].boot  # all booted together, on the process clock
        ticks = []
        for t in (1.0, 1.01, 1.02, 2.0):
            if t == 1.02:  # a frame falls due: every vehicle is where it is at that time
                cam = ext.cameras[2]
                cam.running, cam.start_s, cam.next_frame, cam.interval_s = True, t0 + t, 0, 10.0
            clock.t = t0 + t
            fleet.step(t0 + t)
            ticks.append([round(v.last_tick - t0, 6) for v in fleet.vehicles])
        return ticks[1], ticks[2], ticks[3]

    idle, framed, later = asyncio.run(go())
    assert idle == [1.0, 1.0, 1.0]  # at 1.01 nothing was due: nobody moved
    assert framed == [1.02, 1.02, 1.02]
    assert later == [2.0, 2.0, 2.0]
