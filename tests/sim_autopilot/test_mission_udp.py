"""Mission protocol, commands, modes and parameters over real UDP with pymavlink."""

from __future__ import annotations

from typing import Any

import pytest
from emulator_harness import Gcs, waypoint
from pymavlink.dialects.v20 import common as M

from sim_autopilot import modes

HOME = (47.397742, 8.545594)


@pytest.fixture
def gcs(emulator_factory: Any) -> Gcs:
    emu = emulator_factory(vehicles=1, speed=10.0)
    g = emu.gcs(1)
    g.connect()
    return g


def items(n: int, target: int = 1) -> list[Any]:
    return [
        waypoint(i, HOME[0] + 0.001 * (i + 1), HOME[1] - 0.0005 * i, 30.0 + i, target=target)
        for i in range(n)
    ]


def test_upload_download_round_trip_int_and_legacy(gcs: Gcs) -> None:
    sent = items(5)
    ack = gcs.upload(sent)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    for legacy in (False, True):
        got = gcs.download(legacy=legacy)
        assert got is not None and len(got) == 5
        for a, b in zip(got, sent, strict=True):
            assert (a.seq, a.command, a.frame) == (b.seq, b.command, b.frame)
            if legacy:
                assert a.x == pytest.approx(b.x / 1e7, abs=1e-5)  # float32 degrees
            else:
                assert (a.x, a.y, a.z) == (b.x, b.y, b.z)


def test_timeout_re_requests_the_missing_item(gcs: Gcs) -> None:
    sent = items(2)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    req = gcs.wait("MISSION_REQUEST_INT")
    assert req.seq == 0
    gcs.send(sent[0])
    first = gcs.wait("MISSION_REQUEST_INT", cond=lambda m: m.seq == 1)
    assert first is not None  # ... and we "lose" it: no answer
    again = gcs.wait("MISSION_REQUEST_INT", cond=lambda m: m.seq == 1)
    assert again is not None  # the vehicle asks again on its own
    gcs.send(sent[1])
    ack = gcs.wait("MISSION_ACK")
    assert ack.type == M.MAV_MISSION_ACCEPTED


def test_out_of_order_items_are_ignored(gcs: Gcs) -> None:
    sent = items(3)
    gcs.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert gcs.wait("MISSION_REQUEST_INT").seq == 0
    gcs.send(sent[2])  # out of order
    gcs.send(sent[0])
    assert gcs.wait("MISSION_REQUEST_INT", cond=lambda m: m.seq == 1) is not None
    gcs.send(sent[1])
    gcs.send(sent[1])  # a duplicate as MAVProxy sends them
    assert gcs.wait("MISSION_REQUEST_INT", cond=lambda m: m.seq == 2) is not None
    gcs.send(sent[2])
    assert gcs.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert [m.x for m in gcs.download()] == [m.x for m in sent]


def test_error_ack_keeps_the_old_mission_and_clear_all(gcs: Gcs) -> None:
    good = items(2)
    assert gcs.upload(good).type == M.MAV_MISSION_ACCEPTED
    bad = items(2)
    bad[1].command = 31337
    assert gcs.upload(bad).type == M.MAV_MISSION_UNSUPPORTED
    assert [m.x for m in gcs.download()] == [m.x for m in good]
    gcs.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert gcs.wait("MISSION_ACK").type == M.MAV_MISSION_ACCEPTED
    assert gcs.download() == []


def test_set_current_is_reported(gcs: Gcs) -> None:
    gcs.upload(items(4))
    gcs.send(M.MAVLink_mission_set_current_message(1, 1, 2))
    cur = gcs.wait("MISSION_CURRENT", cond=lambda m: m.seq == 2)
    assert cur is not None and cur.total == 4


@pytest.mark.parametrize("use_int", [False, True])
def test_commands_are_acknowledged(gcs: Gcs, use_int: bool) -> None:
    assert gcs.command(31337, use_int=use_int).result == M.MAV_RESULT_UNSUPPORTED
    assert (
        gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0, use_int=use_int).result
        == M.MAV_RESULT_ACCEPTED
    )
    hb = gcs.wait("HEARTBEAT", cond=lambda m: m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None
    gcs.upload(items(2))
    assert (
        gcs.command(M.MAV_CMD_MISSION_START, 0, 0, use_int=use_int).result == M.MAV_RESULT_ACCEPTED
    )
    assert gcs.wait("HEARTBEAT", cond=lambda m: m.custom_mode == modes.AUTO_MISSION.custom_mode)
    assert gcs.command(M.MAV_CMD_DO_CHANGE_SPEED, 0, 25, -1, use_int=use_int).result == 0
    ack = gcs.command(
        M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, use_int=use_int
    )
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert gcs.wait("AUTOPILOT_VERSION") is not None


def test_px4_mode_round_trips_on_the_wire(gcs: Gcs) -> None:
    gcs.upload(items(1))
    gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    for mode in (
        modes.AUTO_TAKEOFF,
        modes.POSCTL,
        modes.AUTO_LOITER,
        modes.AUTO_MISSION,
        modes.AUTO_RTL,
        modes.MANUAL,
        modes.OFFBOARD,
        modes.AUTO_LAND,
    ):
        if mode == modes.OFFBOARD:  # armed: PX4 wants setpoints streaming first
            gcs.send(M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8, 0, 0, -20, 0, 0, 0, 0, 0, 0, 0, 0))
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, 1, mode.main, mode.sub)
        assert ack.result == M.MAV_RESULT_ACCEPTED, mode.name
        hb = gcs.wait("HEARTBEAT", cond=lambda m, c=mode.custom_mode: m.custom_mode == c)
        assert hb is not None, mode.name
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_params_persist_for_the_process(emulator_factory: Any) -> None:
    emu = emulator_factory(vehicles=1, speed=10.0)
    g = emu.gcs(1)
    g.connect()
    g.send(M.MAVLink_param_set_message(1, 1, b"NAV_LOITER_RAD", 123.0, M.MAV_PARAM_TYPE_REAL32))
    val = g.wait("PARAM_VALUE", cond=lambda m: m.param_id == "NAV_LOITER_RAD")
    assert val.param_value == 123.0
    g.close()
    emu._gcs.clear()
    g2 = emu.gcs(1)  # a new ground station later on
    g2.connect()
    g2.send(M.MAVLink_param_request_list_message(1, 1))
    seen = {}
    while True:
        m = g2.wait("PARAM_VALUE", timeout=3.0)
        if m is None:
            break
        seen[m.param_id] = m.param_value
        if len(seen) == m.param_count:
            break
    assert seen["NAV_LOITER_RAD"] == 123.0
    assert "COM_DL_LOSS_T" in seen and "NAV_DLL_ACT" in seen
