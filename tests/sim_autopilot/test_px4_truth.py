"""PX4 as its SITL behaved (docs/emulator.md), over real UDP with pymavlink.

Behaviours that depend on vehicle time alone (speeds, partial lists) are also
checked sans-IO, where the clock is the test's.
"""

from __future__ import annotations

import math
from typing import Any

import pytest
from emulator_harness import Gcs, waypoint
from pymavlink.dialects.v20 import common as M

from sim_autopilot.dialects import takeoff_landing_missing
from sim_autopilot.vehicle import Vehicle, VehicleConfig

HOME = (47.397742, 8.545594, 488.0)
NAN = math.nan


def connected(emulator_factory: Any, *args: str, speed: float = 10.0) -> Gcs:
    emu = emulator_factory(*args, vehicles=1, speed=speed)
    g = emu.gcs(1)
    g.connect()
    return g


def legacy_item(seq: int, frame: int, lat: float, lon: float, alt: float = 30.0) -> Any:
    return M.MAVLink_mission_item_message(
        1, 1, seq, frame, M.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 5.0, 0.0, NAN, lat, lon, alt, 0
    )


def speed_item(seq: int, speed: float) -> Any:
    return M.MAVLink_mission_item_int_message(
        1, 1, seq, M.MAV_FRAME_MISSION, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1,
        1.0, speed, -1.0, 0.0, 0, 0, 0.0, 0,
    )


def test_mission_current_before_any_upload(emulator_factory: Any) -> None:
    g = connected(emulator_factory)
    mc = g.wait("MISSION_CURRENT")
    assert (mc.seq, mc.total, mc.mission_state) == (0, 65535, M.MISSION_STATE_NO_MISSION)
    assert g.upload([waypoint(0, HOME[0] + 0.001, HOME[1])]).type == M.MAV_MISSION_ACCEPTED
    mc = g.wait("MISSION_CURRENT", cond=lambda m: m.total != 65535)
    assert (mc.seq, mc.total) == (0, 1)


def test_strict_px4_asks_legacy_until_the_client_sends_item_int(emulator_factory: Any) -> None:
    g = connected(emulator_factory, "--px4-strict")
    g.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    first = g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"])
    assert first.get_type() == "MISSION_REQUEST" and first.seq == 0  # _int_mode false at boot
    g.send(waypoint(0, HOME[0] + 0.001, HOME[1]))
    second = g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"])
    assert second.get_type() == "MISSION_REQUEST_INT" and second.seq == 1  # now int mode
    g.send(waypoint(1, HOME[0] + 0.002, HOME[1]))
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


def test_strict_px4_switches_to_int_when_the_client_nacks_legacy(emulator_factory: Any) -> None:
    # MAVSDK's answer to a legacy MISSION_REQUEST: MISSION_ACK UNSUPPORTED, "use int".
    g = connected(emulator_factory, "--px4-strict")
    g.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
    assert g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"]).get_type() == "MISSION_REQUEST"
    g.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_UNSUPPORTED, 0))
    again = g.wait("MISSION_REQUEST_INT")
    assert again is not None and again.seq == 0
    g.send(waypoint(0, HOME[0] + 0.001, HOME[1]))
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


@pytest.mark.parametrize("strict", [False, True])
def test_legacy_item_in_an_int_frame_is_refused(emulator_factory: Any, strict: bool) -> None:
    g = connected(emulator_factory, *(["--px4-strict"] if strict else []))
    g.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
    assert g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"]) is not None
    g.send(legacy_item(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, HOME[0] + 0.001, HOME[1]))
    text = g.wait("STATUSTEXT", cond=lambda m: "Invalid item" in m.text)  # comes first
    assert text.text == "IGN MISSION_ITEM: Invalid item"
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_UNSUPPORTED_FRAME
    # The float frame is fine, and the next request is the legacy one (PX4 answers in kind).
    g.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
    req = g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"])
    assert req.get_type() == "MISSION_REQUEST"
    g.send(legacy_item(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT, HOME[0] + 0.001, HOME[1]))
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED


def test_strict_mission_not_startable_until_validated(emulator_factory: Any) -> None:
    # Half speed: the one vehicle second of validation is two wall seconds of margin.
    g = connected(emulator_factory, "--px4-strict", "--vehicle-type", "multicopter", speed=0.5)
    wp = waypoint(0, HOME[0] + 0.001, HOME[1])
    g.send(M.MAVLink_mission_count_message(1, 1, 1, 0))
    g.wait(["MISSION_REQUEST", "MISSION_REQUEST_INT"])
    g.send(wp)
    assert g.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    ack = g.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4, retries=1)
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert g.command(M.MAV_CMD_MISSION_START, 0, 0, retries=1).result == M.MAV_RESULT_DENIED
    g.wait("STATUSTEXT", 5.0, lambda m: "not available" in m.text)
    for _ in range(20):  # about a (vehicle) second later the same command is accepted
        ack = g.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4, retries=1)
        if ack.result == M.MAV_RESULT_ACCEPTED:
            break
        g.wait("HEARTBEAT", 1.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED


def upload_and_start(g: Gcs, items: list[Any]) -> None:
    assert g.upload(items).type == M.MAV_MISSION_ACCEPTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    for _ in range(40):  # strict: startable once the mission is validated
        if g.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == M.MAV_RESULT_ACCEPTED:
            return
        g.wait("HEARTBEAT", 1.0)
    raise AssertionError("the mission never became startable")


def test_strict_set_current_onto_a_do_item_runs_it(emulator_factory: Any) -> None:
    g = connected(emulator_factory, "--px4-strict", "--vehicle-type", "multicopter")
    far = [waypoint(1, HOME[0] + 0.01, HOME[1]), waypoint(2, HOME[0] + 0.02, HOME[1])]
    upload_and_start(g, [speed_item(0, 4.0), *far])
    g.wait("MISSION_CURRENT", cond=lambda m: m.seq == 1)  # item 0 ran already
    g.send(M.MAVLink_mission_set_current_message(1, 1, 0))
    seen: list[tuple[str, int]] = []
    while ("MISSION_ITEM_REACHED", 0) not in seen or seen[-1][0] != "MISSION_CURRENT":
        m = g.wait(["MISSION_ITEM_REACHED", "MISSION_CURRENT"])
        assert m is not None, seen
        seen.append((m.get_type(), m.seq))
    assert ("MISSION_CURRENT", 0) not in seen  # the DO item ran at once ...
    assert seen[-1] == ("MISSION_CURRENT", 1)  # ... and the next item is current


def test_mission_do_change_speed_is_rebroadcast(emulator_factory: Any) -> None:
    g = connected(emulator_factory, "--vehicle-type", "multicopter")
    upload_and_start(g, [speed_item(0, 4.0), waypoint(1, HOME[0] + 0.01, HOME[1])])
    seen = []
    while len(seen) < 4:
        m = g.wait("COMMAND_LONG", 10.0, lambda m: m.command == M.MAV_CMD_DO_CHANGE_SPEED)
        assert m is not None, seen
        assert m.target_component == 0 and m.param2 == 4.0
        seen.append(m.confirmation)
    assert seen == [0, 1, 2, 3]


def test_px4_default_speeds_and_takeoff_altitude(emulator_factory: Any) -> None:
    g = connected(emulator_factory, "--vehicle-type", "multicopter")
    want = {"MPC_XY_CRUISE": 5.0, "MPC_XY_VEL_MAX": 12.0, "MIS_TAKEOFF_ALT": 2.5,
            "MPC_TKO_SPEED": 1.5, "FW_AIRSPD_TRIM": 15.0, "FW_AIRSPD_MAX": 20.0}
    for name, value in want.items():
        g.send(M.MAVLink_param_request_read_message(1, 1, name.encode(), -1))
        got = g.wait("PARAM_VALUE", cond=lambda m, n=name: m.param_id == n)
        assert got.param_value == pytest.approx(value), name
    # Take-off without an altitude climbs to MIS_TAKEOFF_ALT, at MPC_TKO_SPEED at most.
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
    climbs = []
    for _ in range(200):
        pos = g.wait("GLOBAL_POSITION_INT")
        climbs.append(-pos.vz / 100)
        if pos.relative_alt >= 2400:
            break
    rising = sorted(c for c in climbs if c > 0.1)
    assert rising[len(rising) // 2] == pytest.approx(1.5, abs=0.01)  # MPC_TKO_SPEED, not 3 m/s
    for _ in range(20):  # and it stays there (Hold at the take-off altitude)
        pos = g.wait("GLOBAL_POSITION_INT")
        assert pos.relative_alt / 1000 == pytest.approx(2.5, abs=0.15)


# ------------------------------------------------------------------ sans-IO


def vehicle(vtype: str = "multicopter") -> Vehicle:
    return Vehicle(VehicleConfig(1, *HOME, vehicle_type=vtype), 0.0)


def command(v: Vehicle, cmd: int, *p: float) -> int:
    full = [*p, *[NAN] * (7 - len(p))]
    msg = M.MAVLink_command_long_message(1, 1, cmd, 0, *full)
    msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    return next(m.result for m in v.handle(msg, v.last_tick) if m.get_type() == "COMMAND_ACK")


def test_change_speed_zero_or_negative_resets_to_cruise() -> None:
    v = vehicle()
    assert command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 8.0) == M.MAV_RESULT_ACCEPTED
    assert v._cruise() == 8.0
    assert command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 30.0) == M.MAV_RESULT_ACCEPTED
    assert v._cruise() == 12.0  # MPC_XY_VEL_MAX
    for reset in (0.0, -1.0, -2.0):
        command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 8.0)
        assert command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, reset) == M.MAV_RESULT_ACCEPTED
        assert v._cruise() == 5.0  # MPC_XY_CRUISE


@pytest.mark.parametrize(("p1", "speed"), [(7.0, 7.0), (0.0, 5.0), (-1.0, 5.0), (NAN, 5.0)])
def test_reposition_speed_from_param1(p1: float, speed: float) -> None:
    v = vehicle()
    command(v, M.MAV_CMD_DO_CHANGE_SPEED, 1, 9.0)
    ok = command(v, M.MAV_CMD_DO_REPOSITION, p1, 1, 0, NAN, HOME[0] + 0.001, HOME[1], 520.0)
    assert ok == M.MAV_RESULT_ACCEPTED
    assert v._cruise() == speed  # <= 0 or NaN: PX4's default, not the last DO_CHANGE_SPEED


def test_partial_list_replaces_items_in_place() -> None:
    v = vehicle()
    srv = v.mission
    msgs = [waypoint(i, HOME[0] + 0.001 * (i + 1), HOME[1]) for i in range(3)]

    def send(msg: Any, now: float = 0.0) -> list[Any]:
        msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
        return srv.handle(msg, now)

    send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    for m in msgs:
        out = send(m)
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_ACCEPTED
    srv.current = 2
    req = send(M.MAVLink_mission_write_partial_list_message(1, 1, 1, 1, 0))
    assert req[0].get_type() == "MISSION_REQUEST_INT" and req[0].seq == 1
    new = waypoint(1, HOME[0] + 0.05, HOME[1])
    ack = send(new)[-1]
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ACCEPTED
    assert [it.x for it in srv.items] == [msgs[0].x, new.x, msgs[2].x]
    assert srv.current == 2  # a partial write does not restart the mission
    bad = send(M.MAVLink_mission_write_partial_list_message(1, 1, 2, 5, 0))
    assert bad[0].get_type() == "MISSION_ACK" and bad[0].type == M.MAV_MISSION_ERROR


def test_transfer_timeouts_run_on_vehicle_time() -> None:
    v = vehicle()
    msg = M.MAVLink_mission_count_message(1, 1, 2, 0)
    msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    v.handle(msg, 0.0)
    kinds = [m.get_type() for m in v.mission.tick(0.2)]
    assert kinds == []  # retry after 250 ms of vehicle time, not before
    assert [m.get_type() for m in v.mission.tick(0.3)] == ["MISSION_REQUEST_INT"]
    assert [m.get_type() for m in v.mission.tick(4.9)] == ["MISSION_REQUEST_INT"]  # retrying
    # PX4 (mavlink_mission.cpp) gives up after 5 s without an item and says only this:
    last = v.mission.tick(5.1)
    assert [(m.get_type(), getattr(m, "text", "")) for m in last] == [
        ("STATUSTEXT", "Operation timeout")]
    assert not v.mission.busy
    # ... so a client hears of it from its next item: "IGN MISSION_ITEM: No transfer".
    item = waypoint(0, *HOME[:2])
    item._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    out = v.handle(item, 5.2)
    assert [m.get_type() for m in out] == ["STATUSTEXT", "MISSION_ACK"]
    assert out[0].text == "IGN MISSION_ITEM: No transfer"
    assert out[1].type == M.MAV_MISSION_ERROR and out[1].target_system == 245


def test_ardupilot_cancels_a_timed_out_transfer() -> None:
    v = Vehicle(VehicleConfig(1, *HOME, autopilot="ardupilot"), 0.0)
    msg = M.MAVLink_mission_count_message(1, 1, 2, 0)
    msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    v.handle(msg, 0.0)
    last = v.mission.tick(5.1)
    assert [m.get_type() for m in last] == ["MISSION_ACK"]
    assert last[0].type == M.MAV_MISSION_OPERATION_CANCELLED
    item = waypoint(1, *HOME[:2])
    item._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    assert [(m.get_type(), m.type) for m in v.handle(item, 5.2)] == [
        ("MISSION_ACK", M.MAV_MISSION_ERROR)]  # "no transfer" in ArduPilot too


def run(v: Vehicle, until_s: float, dt: float = 0.1) -> list[Any]:
    """Tick the vehicle to ``until_s`` of its time; everything it sent meanwhile."""
    out: list[Any] = []
    t = v.last_tick
    while t < until_s - 1e-9:
        t = min(until_s, t + dt)
        out.extend(v.tick(t))
    return out


@pytest.mark.parametrize("strict", [False, True])
def test_takeoff_accepted_disarmed_then_climbs_once_armed(strict: bool) -> None:
    # Real PX4 SIH: NAV_TAKEOFF before ARM is ACCEPTED (AUTO.TAKEOFF, altitude kept) and the
    # vehicle climbs the moment it is armed, so no preflight auto-disarm can come between.
    v = Vehicle(VehicleConfig(1, *HOME, strict=strict), 0.0)
    run(v, 1.0)
    assert command(v, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN,
                   HOME[2] + 20.0) == M.MAV_RESULT_ACCEPTED
    assert v.mode.name == "AUTO.TAKEOFF" and not v.armed
    run(v, 20.0)
    assert not v.kin.airborne  # disarmed: it stays on the ground
    assert command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == M.MAV_RESULT_ACCEPTED
    run(v, 60.0)
    assert v.armed and v.kin.alt == pytest.approx(20.0, abs=1.5)


@pytest.mark.parametrize("vtype", ["multicopter", "fixed-wing"])
def test_strict_px4_disarms_when_not_taking_off(vtype: str) -> None:
    # PX4 Commander: armed, not taken off within COM_SPOOLUP_TIME + COM_DISARM_PRFLT
    # (1 + 10 s of its time) -> "Disarmed by auto preflight disarming".
    v = Vehicle(VehicleConfig(1, *HOME, vehicle_type=vtype, strict=True), 0.0)
    assert command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == M.MAV_RESULT_ACCEPTED
    run(v, 10.5)
    assert v.armed
    texts = [m.text for m in run(v, 12.0) if m.get_type() == "STATUSTEXT"]
    assert not v.armed and "Disarmed by auto preflight disarming" in texts
    # Held longer (what a ground station sets for a slow take-off): it waits that long.
    v.params.set("COM_DISARM_PRFLT", 60.0)
    assert command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == M.MAV_RESULT_ACCEPTED
    run(v, 70.0)
    assert v.armed
    run(v, 75.0)
    assert not v.armed


def test_px4_that_took_off_is_not_auto_disarmed() -> None:
    v = Vehicle(VehicleConfig(1, *HOME, strict=True), 0.0)
    assert command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == M.MAV_RESULT_ACCEPTED
    assert command(v, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, NAN, NAN, NAN,
                   HOME[2] + 20.0) == M.MAV_RESULT_ACCEPTED
    run(v, 40.0)
    assert v.armed and v.kin.airborne
    lax = Vehicle(VehicleConfig(1, *HOME), 0.0)  # not strict: clients that arm and wait
    command(lax, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0)
    run(lax, 40.0)
    assert lax.armed


def _upload(v: Vehicle, items: list[Any], now: float) -> None:
    for msg in [M.MAVLink_mission_count_message(1, 1, len(items), 0), *items]:
        msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
        out = v.handle(msg, now)
    assert out[-1].get_type() == "MISSION_ACK" and out[-1].type == M.MAV_MISSION_ACCEPTED


def test_strict_px4_fixed_wing_wants_a_landing_in_its_missions() -> None:
    # PX4 fixed-wing, MIS_TKO_LAND_REQ 2 (its default): a mission without a landing is
    # not valid ("Mission rejected: Landing waypoint/pattern required", then MISSION_START
    # DENIED "No valid mission"), seen on SIH airplanes; 0 takes it.
    v = Vehicle(VehicleConfig(1, *HOME, vehicle_type="fixed-wing", strict=True), 0.0)
    assert v.params["MIS_TKO_LAND_REQ"] == 2
    _upload(v, [waypoint(0, HOME[0] + 0.01, HOME[1])], 0.0)
    run(v, 2.0)  # past the second a fresh mission is not startable
    start = M.MAV_CMD_MISSION_START
    msg = M.MAVLink_command_long_message(1, 1, start, 0, 0, 0, 0, 0, 0, 0, 0)
    msg._header = M.MAVLink_header(0, srcSystem=245, srcComponent=190)
    out = v.handle(msg, 2.0)
    texts = [m.text for m in out if m.get_type() == "STATUSTEXT"]
    assert any(t.startswith("Mission rejected: Landing waypoint") for t in texts)  # 50 chars
    assert [m.result for m in out if m.get_type() == "COMMAND_ACK"] == [M.MAV_RESULT_DENIED]
    v.params.set("MIS_TKO_LAND_REQ", 0)
    assert command(v, M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == M.MAV_RESULT_ACCEPTED
    assert command(v, start, 0, 0) == M.MAV_RESULT_ACCEPTED
    # A multicopter's default asks for nothing.
    mc = VehicleConfig(1, *HOME, vehicle_type="multicopter", strict=True)
    assert Vehicle(mc, 0.0).params["MIS_TKO_LAND_REQ"] == 0


@pytest.mark.parametrize(("requirement", "commands", "missing"), [
    (0, [M.MAV_CMD_NAV_WAYPOINT], None),
    (1, [M.MAV_CMD_NAV_WAYPOINT], "Takeoff waypoint"),
    (2, [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT], "Landing waypoint/pattern"),
    (2, [M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_DO_LAND_START, M.MAV_CMD_NAV_LAND], None),
    (3, [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_LAND], None),
    (4, [M.MAV_CMD_NAV_WAYPOINT], None),
    (4, [M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT], "Landing waypoint/pattern"),
    (5, [M.MAV_CMD_NAV_WAYPOINT], None),
    (5, [M.MAV_CMD_NAV_TAKEOFF], "Landing waypoint/pattern"),
])
def test_takeoff_landing_requirement(requirement: int, commands: list[int],
                                     missing: str | None) -> None:
    assert takeoff_landing_missing(requirement, commands) == missing
