"""Links on the real emulator: the mission protocol under 20 % loss, corruption, garbage.

The emulator runs as a subprocess on free ports (conftest.py); faults are set
through its UDP JSON control port; the ground side is pymavlink.
"""

from __future__ import annotations

import os
import time
from typing import Any

from emulator_harness import control
from pymavlink.dialects.v20 import common as M

GEO0 = (47.397742, 8.545594)
WAIT = 0.3  # wall seconds before a client retries (the emulator runs at 20x)


def items(n: int, target: int = 1) -> list[Any]:
    return [
        M.MAVLink_mission_item_int_message(
            target, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
            0, 1, 0.0, 3.0 + seq, 0.0, 0.0,
            round((GEO0[0] + 0.001 * seq) * 1e7), round((GEO0[1] + 0.0007 * seq) * 1e7),
            40.0 + seq, 0,
        )
        for seq in range(n)
    ]


def upload(gcs: Any, mission: list[Any], deadline_s: float = 30.0) -> Any:
    """A client that retries as the mission protocol says; returns the final MISSION_ACK."""
    kinds = ["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"]
    deadline = time.monotonic() + deadline_s
    last_sent: Any = None
    gcs.send(M.MAVLink_mission_count_message(gcs.target, 1, len(mission), 0))
    while time.monotonic() < deadline:
        msg = gcs.wait(kinds, WAIT)
        if msg is None:
            if last_sent is None:  # our MISSION_COUNT or the first request got lost
                gcs.send(M.MAVLink_mission_count_message(gcs.target, 1, len(mission), 0))
            else:  # our item or the vehicle's ACK got lost: the vehicle repeats either
                gcs.send(last_sent)
            continue
        if msg.get_type() == "MISSION_ACK":
            if msg.type == M.MAV_MISSION_ACCEPTED:
                return msg
            last_sent = None  # the vehicle gave up (e.g. cancelled): start over
            gcs.send(M.MAVLink_mission_count_message(gcs.target, 1, len(mission), 0))
            continue
        last_sent = mission[msg.seq]
        gcs.send(last_sent)
    return None


def download(gcs: Any, deadline_s: float = 30.0) -> list[Any] | None:
    deadline = time.monotonic() + deadline_s

    def ask(request: Any, kind: str, cond: Any) -> Any:
        while time.monotonic() < deadline:
            gcs.send(request)
            reply = gcs.wait(kind, WAIT, cond)
            if reply is not None:
                return reply
        return None

    count = ask(M.MAVLink_mission_request_list_message(gcs.target, 1, 0), "MISSION_COUNT", None)
    if count is None:
        return None
    out = []
    for seq in range(count.count):
        req = M.MAVLink_mission_request_int_message(gcs.target, 1, seq, 0)
        item = ask(req, "MISSION_ITEM_INT", lambda m, s=seq: m.seq == s)
        if item is None:
            return None
        out.append(item)
    gcs.send(M.MAVLink_mission_ack_message(gcs.target, 1, M.MAV_MISSION_ACCEPTED, 0))
    return out


FIELDS = ("seq", "frame", "command", "param2", "x", "y", "z")


def test_mission_upload_and_download_complete_under_20_percent_loss(emulator_factory: Any) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=1, speed=20.0)
    gcs = emu.gcs(1)
    gcs.connect()
    control(emu, cmd="loss", vehicle=1, rate=0.2)  # both directions
    mission = items(12)
    ack = upload(gcs, mission)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    got = download(gcs)
    assert got is not None
    assert [tuple(getattr(m, f) for f in FIELDS) for m in got] == [
        tuple(getattr(m, f) for f in FIELDS) for m in mission
    ]
    link = control(emu, cmd="counters", vehicle=1)["links"]["1"]
    # The loss really happened, both ways.
    assert link["dropped_loss_up"] > 0 and link["dropped_loss_down"] > 0


def test_corrupted_datagrams_are_garbage_on_both_sides_and_never_fatal(
    emulator_factory: Any,
) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=1, speed=20.0)
    gcs = emu.gcs(1)
    gcs.connect()
    control(emu, cmd="corrupt", vehicle=1, rate=0.3)
    bad = good = 0
    for _ in range(40):
        gcs.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
        end = time.monotonic() + 0.05
        while (left := end - time.monotonic()) > 0:
            msg = gcs.conn.recv_match(blocking=True, timeout=left)
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                bad += 1
            else:
                good += 1
    counters = control(emu, cmd="counters", vehicle=1)["links"]["1"]
    assert counters["corrupted_up"] > 0 and bad > 0 and good > 0
    assert counters["corrupted_down"] > 0
    assert counters["garbage"] == counters["corrupted_down"]  # each is one bad frame
    control(emu, cmd="restore", vehicle=1)
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED


def test_garbage_datagrams_are_counted_and_the_vehicle_carries_on(emulator_factory: Any) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=1, speed=20.0)
    gcs = emu.gcs(1)
    gcs.connect()
    junk = [b"", b"\xfd", b"\xfd\x09\x00", os.urandom(300), b"\xfe" * 20, b"hello world"]
    for data in junk:
        gcs.conn.write(data)
    ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    counters = control(emu, cmd="counters", vehicle=1)["links"]["1"]
    assert counters["garbage"] >= len(junk) - 1  # the empty datagram holds nothing to count


def test_a_second_ground_station_on_the_vehicle_port_does_not_take_the_first_ones_downlink(
    emulator_factory: Any,
) -> None:
    """MAVProxy or a script beside the planner: both are served (a router's behaviour),
    each gets the replies to its own requests, and the first keeps its telemetry."""
    from emulator_harness import GCS_SYSID
    from pymavlink import mavutil

    emu = emulator_factory(vehicles=1, speed=20.0)
    gcs = emu.gcs(1)
    gcs.connect()
    other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{emu.vehicle_ports[0]}",
                                       source_system=200, source_component=190,
                                       dialect="common")
    try:
        def ask(conn: Any, sysid: int) -> Any:
            """REQUEST_MESSAGE HOME_POSITION from ``conn``: its ACK (to ``sysid``), or None."""
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                conn.mav.command_long_send(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                           M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
                ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                if ack is not None and ack.target_system == sysid:
                    return ack
            return None

        other.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        assert ask(other, 200) is not None  # the second station is answered ...
        # ... and the first still hears the vehicle while the second keeps talking,
        # and is answered too.
        heard = 0
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            other.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if gcs.wait("HEARTBEAT", 0.2) is not None:
                heard += 1
        assert heard >= 5
        assert ask(gcs.conn, GCS_SYSID) is not None
        assert other.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None
    finally:
        other.close()
