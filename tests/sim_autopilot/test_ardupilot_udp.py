"""``sim-autopilot --autopilot ardupilot``: ArduCopter and ArduPlane as their SITL
behaved (docs/emulator.md), over real UDP with pymavlink's ardupilotmega dialect.

Commands carry zeros, never NaN, in unused parameters (a NaN is what kills the
vehicle, tested on its own).
"""

from __future__ import annotations

import time
from typing import Any

import pytest
from emulator_harness import GCS_COMPID, GCS_SYSID, Gcs, control
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from sim_autopilot.dialects import EKF_GOOD

HOME = (47.397742, 8.545594, 488.0)
COPTER = ("--autopilot", "ardupilot", "--vehicle-type", "multicopter")
PLANE = ("--autopilot", "ardupilot", "--vehicle-type", "fixed-wing")
POS_HORIZ_ABS = 0x10


def ap_gcs(emulator_factory: Any, *args: str, speed: float = 10.0) -> Gcs:
    emu = emulator_factory(*args, vehicles=1, speed=speed)
    g = emu.gcs(1)
    g.conn.close()  # the same port, with ArduPilot's dialect (EKF_STATUS_REPORT)
    g.conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{g.port}",
        source_system=GCS_SYSID,
        source_component=GCS_COMPID,
        dialect="ardupilotmega",
    )
    g.connect()
    return g


def cmd(g: Gcs, command: int, *p: float, timeout: float = 5.0) -> Any:
    """COMMAND_LONG with zeros in the unused parameters, as MAVProxy sends."""
    full = [*p, *[0.0] * (7 - len(p))]
    for _ in range(3):
        g.send(M.MAVLink_command_long_message(1, 1, command, 0, *full))
        ack = g.wait("COMMAND_ACK", timeout / 3, lambda m: m.command == command)
        if ack is not None:
            return ack
    return None


def stream_all(g: Gcs, hz: int = 10) -> None:
    g.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, hz, 1))


def wait_ekf(g: Gcs) -> None:
    ekf = g.wait("EKF_STATUS_REPORT", 60.0, lambda m: m.flags == EKF_GOOD)
    assert ekf is not None, "the EKF never got a position"


def home_item() -> Any:
    return M.MAVLink_mission_item_int_message(
        1, 1, 0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
        round(HOME[0] * 1e7), round(HOME[1] * 1e7), HOME[2], 0,
    )


def item(seq: int, north_deg: float, alt: float = 20.0, command: int = 16, p2: float = 0.0
         ) -> Any:
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, command, 0, 1, 0, p2, 0, 0,
        round((HOME[0] + north_deg) * 1e7), round(HOME[1] * 1e7), alt, 0,
    )


def speed_item(seq: int, speed: float) -> Any:
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 1, speed, -1, 0, 0, 0,
        0.0, 0,
    )


def upload(g: Gcs, items: list[Any]) -> Any:
    """Answers ArduPilot's legacy MISSION_REQUESTs with MISSION_ITEM_INT."""
    g.send(M.MAVLink_mission_count_message(1, 1, len(items), 0))
    while True:
        m = g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK"])
        assert m is not None
        if m.get_type() == "MISSION_ACK":
            return m
        assert m.get_type() == "MISSION_REQUEST"  # ArduPilot never asks for the int form
        g.send(items[m.seq])


def mode_of(g: Gcs) -> int:
    return g.wait("HEARTBEAT").custom_mode


def test_copter_heartbeat_streams_and_prearm(emulator_factory: Any) -> None:
    # Real time: the EKF's few vehicle seconds are as many wall seconds of margin.
    g = ap_gcs(emulator_factory, *COPTER, speed=1.0)
    hb = g.wait("HEARTBEAT")
    assert (hb.autopilot, hb.type, hb.custom_mode) == (
        M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_QUADROTOR, 0,  # STABILIZE
    )
    assert g.wait("GLOBAL_POSITION_INT", 1.5) is None  # MAV1_POSITION is 0: nothing streams
    stream_all(g)
    pos = g.wait("GLOBAL_POSITION_INT")
    assert (pos.lat, pos.lon) == (0, 0)  # no position estimate yet
    ekf = g.wait("EKF_STATUS_REPORT")
    assert not ekf.flags & POS_HORIZ_ABS
    g.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    got: dict[str, Any] = {}
    while len(got) < 2:
        m = g.wait(["STATUSTEXT", "COMMAND_ACK"], cond=lambda m: m.get_type() == "COMMAND_ACK"
                   or m.text.startswith("PreArm"))
        assert m is not None, got
        got[m.get_type()] = m
    assert got["STATUSTEXT"].text == "PreArm: Need Position Estimate"
    assert got["COMMAND_ACK"].result == M.MAV_RESULT_FAILED
    g.send(M.MAVLink_param_request_read_message(1, 1, b"MAV1_POSITION", -1))
    assert g.wait("PARAM_VALUE", cond=lambda m: m.param_id == "MAV1_POSITION").param_value == 10
    wait_ekf(g)
    pos = g.wait("GLOBAL_POSITION_INT")
    assert pos.lat / 1e7 == pytest.approx(HOME[0], abs=1e-4)
    assert cmd(g, 400, 1).result == M.MAV_RESULT_ACCEPTED  # STABILIZE is armable


def test_copter_message_interval_needs_param3_zero(emulator_factory: Any) -> None:
    g = ap_gcs(emulator_factory, *COPTER)
    gpi = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
    assert cmd(g, 511, gpi, 200_000, 1).result == M.MAV_RESULT_DENIED
    assert g.wait("GLOBAL_POSITION_INT", 1.0) is None
    assert cmd(g, 511, gpi, 200_000, 0).result == M.MAV_RESULT_ACCEPTED
    assert g.wait("GLOBAL_POSITION_INT") is not None


def test_nan_parameter_kills_the_vehicle(emulator_factory: Any) -> None:
    emu = emulator_factory(*COPTER, "--control-port", "0", vehicles=2, speed=10.0)
    g = emu.gcs(1)
    g.connect()
    assert control(emu, cmd="counters")["fpe_traps"] == {"1": 0, "2": 0}
    g.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, float("nan"), 0, 0, 0, 0, 0))
    assert g.wait("COMMAND_ACK", 2.0) is None  # no answer ...
    g.wait("HEARTBEAT", 1.0)  # (one may have been on its way)
    assert g.wait("HEARTBEAT", 3.0) is None  # ... and silence: the SITL process died
    counters = control(emu, cmd="counters")
    assert counters["fpe_traps"] == {"1": 1, "2": 0}
    assert counters["alive"] == {"1": False, "2": True}  # the other vehicle flies on


def test_copter_guided_takeoff_mission_and_a_completed_mission(emulator_factory: Any) -> None:
    g = ap_gcs(emulator_factory, *COPTER)
    stream_all(g)
    wait_ekf(g)
    assert cmd(g, 22, 0, 0, 0, 0, 0, 0, 10).result == M.MAV_RESULT_FAILED  # not in GUIDED
    assert cmd(g, 176, 1, 3).result == M.MAV_RESULT_DENIED  # AUTO with no mission (home only)
    assert cmd(g, 176, 1, 4).result == M.MAV_RESULT_ACCEPTED
    assert mode_of(g) == 4  # GUIDED
    assert cmd(g, 400, 1).result == M.MAV_RESULT_ACCEPTED
    assert cmd(g, 22, 0, 0, 0, 0, 0, 0, 10).result == M.MAV_RESULT_ACCEPTED  # 10 m above home
    pos = g.wait("GLOBAL_POSITION_INT", 60.0, lambda m: m.relative_alt > 9_500)
    assert pos is not None and pos.alt / 1000 == pytest.approx(HOME[2] + 10, abs=0.6)
    assert mode_of(g) == 4  # still GUIDED

    # Item 0 is home; DO_CHANGE_SPEED does not change what AUTO flies (WPNAV_SPEED).
    ack = upload(g, [home_item(), speed_item(1, 3.0), item(2, 0.003), item(3, 0.006)])
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert cmd(g, 176, 1, 3).result == M.MAV_RESULT_ACCEPTED
    assert g.wait("MISSION_CURRENT", cond=lambda m: m.seq >= 1) is not None
    # It reaches WPNAV_SPEED's 10 m/s (not the item's 3): a sample within 0.05 of it
    # (the first above 9.9 may still be accelerating).
    fast = g.wait("VFR_HUD", 60.0, lambda m: abs(m.groundspeed - 10.0) <= 0.05)
    assert fast is not None
    assert g.wait("MISSION_ITEM_REACHED", 120.0, lambda m: m.seq == 3) is not None
    done = g.wait("MISSION_CURRENT", cond=lambda m: m.mission_state == M.MISSION_STATE_COMPLETE)
    assert done is not None and mode_of(g) == 3  # complete, still AUTO, holding
    end = g.wait("GLOBAL_POSITION_INT", 30.0, lambda m: m.vx == m.vy == 0)  # settled on it
    assert end is not None

    def moved() -> float:
        p = g.wait("GLOBAL_POSITION_INT")
        return abs(p.lat - end.lat) / 1e7 * 111_000

    # A new mission, SET_CURRENT and AUTO-in-AUTO: accepted, and nothing moves.
    ack = upload(g, [home_item(), item(1, 0.001), item(2, 0.0015)])
    assert ack.type == M.MAV_MISSION_ACCEPTED
    g.send(M.MAVLink_mission_set_current_message(1, 1, 1))
    assert g.wait("MISSION_CURRENT", cond=lambda m: m.seq == 1) is not None
    assert cmd(g, 176, 1, 3).result == M.MAV_RESULT_ACCEPTED
    for _ in range(10):
        assert moved() < 1.0
    # MISSION_START resumes it (from the index SET_CURRENT moved to).
    assert cmd(g, 300, 0, 0).result == M.MAV_RESULT_ACCEPTED
    assert g.wait("MISSION_ITEM_REACHED", 120.0, lambda m: m.seq == 1) is not None
    assert moved() > 100.0


def test_copter_downloads_home_as_item_0_and_answers_partial_lists(
    emulator_factory: Any,
) -> None:
    g = ap_gcs(emulator_factory, *COPTER)
    got = g.download(legacy=True)
    assert got is not None and len(got) == 1  # home, even with no mission
    assert (got[0].seq, got[0].frame) == (0, M.MAV_FRAME_GLOBAL)
    assert got[0].x == pytest.approx(HOME[0], abs=1e-5)
    # A legacy MISSION_ITEM is taken, with ArduPilot's warning.
    g.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    for seq in range(2):
        req = g.wait("MISSION_REQUEST", cond=lambda m, s=seq: m.seq == s)
        assert req is not None
        g.send(M.MAVLink_mission_item_message(
            1, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, 16, 0, 1, 0, 0, 0, 0,
            HOME[0] + 0.001 * seq, HOME[1], 20.0, 0))
        if seq == 0:
            warn = g.wait("STATUSTEXT", cond=lambda m: "MISSION_ITEM_INT" in m.text)
            assert warn.text == "got MISSION_ITEM; GCS should send MISSION_ITEM_INT"
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    g.send(M.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0))
    req = g.wait("MISSION_REQUEST", cond=lambda m: m.seq == 1)
    assert req is not None
    g.send(item(1, 0.005))
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    got = g.download()
    assert got is not None and got[1].x == round((HOME[0] + 0.005) * 1e7)


@pytest.mark.xdist_group("fast-clock-flights")
def test_plane_takes_off_from_its_mission_and_returns_at_the_end(emulator_factory: Any) -> None:
    g = ap_gcs(emulator_factory, *PLANE, speed=20.0)
    hb = g.wait("HEARTBEAT")
    assert (hb.autopilot, hb.type, hb.custom_mode) == (
        M.MAV_AUTOPILOT_ARDUPILOTMEGA, M.MAV_TYPE_FIXED_WING, 0,  # MANUAL
    )
    stream_all(g)
    wait_ekf(g)
    for name, value in (("AIRSPEED_CRUISE", 12.0), ("AIRSPEED_MIN", 9.0), ("TKOFF_ALT", 50.0)):
        g.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        assert g.wait("PARAM_VALUE", cond=lambda m, n=name: m.param_id == n).param_value == value
    assert cmd(g, 400, 1).result == M.MAV_RESULT_ACCEPTED
    assert cmd(g, 22, 0, 0, 0, 0, 0, 0, 50).result == M.MAV_RESULT_FAILED  # quadplanes only
    takeoff = item(1, 0.0, 40.0, M.MAV_CMD_NAV_TAKEOFF)
    ack = upload(g, [home_item(), takeoff, item(2, 0.01, 60.0), item(3, 0.02, 60.0)])
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert cmd(g, 176, 1, 10).result == M.MAV_RESULT_ACCEPTED
    assert mode_of(g) == 10  # AUTO
    assert g.wait("MISSION_ITEM_REACHED", 60.0, lambda m: m.seq == 1) is not None  # airborne
    hud = g.wait("VFR_HUD", 60.0, lambda m: m.airspeed > 11.9)
    assert hud is not None and hud.airspeed == pytest.approx(12.0, abs=0.05)  # AIRSPEED_CRUISE
    assert g.wait("MISSION_ITEM_REACHED", 120.0, lambda m: m.seq == 3) is not None
    rtl = g.wait("HEARTBEAT", 10.0, lambda m: m.custom_mode == 11)
    assert rtl is not None  # ArduPlane: RTL at the end of the mission


def test_plane_stays_on_the_ground_without_a_takeoff_item(emulator_factory: Any) -> None:
    g = ap_gcs(emulator_factory, *PLANE)
    stream_all(g)
    wait_ekf(g)
    assert upload(g, [home_item(), item(1, 0.01, 60.0)]).type == M.MAV_MISSION_ACCEPTED
    assert cmd(g, 400, 1).result == M.MAV_RESULT_ACCEPTED
    assert cmd(g, 176, 1, 10).result == M.MAV_RESULT_ACCEPTED
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        assert g.wait("GLOBAL_POSITION_INT").relative_alt == 0
    g.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 13))  # TAKEOFF
    assert g.wait("HEARTBEAT", 5.0, lambda m: m.custom_mode == 13) is not None
    assert g.wait("GLOBAL_POSITION_INT", 60.0, lambda m: m.relative_alt > 45_000) is not None

