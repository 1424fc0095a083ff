"""Signing on the real emulator: --signing-key-file, pymavlink's signing on the ground side."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from emulator_harness import control
from pymavlink.dialects.v20 import common as M

KEY = bytes(range(32))
OTHER_KEY = bytes(range(100, 132))


def counters(emu: Any, vehicle: int = 1) -> dict[str, int]:
    links: dict[str, dict[str, int]] = control(emu, cmd="counters", vehicle=vehicle)["links"]
    return links[str(vehicle)]


def arm(gcs: Any) -> Any:
    return gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, timeout=1.0, retries=2)


def test_signing_rejects_unsigned_and_wrongly_signed_commands_and_accepts_signed(
    emulator_factory: Any, tmp_path: Path
) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    emu = emulator_factory("--signing-key-file", str(key_file), "--control-port", "0")
    gcs = emu.gcs(1)
    gcs.connect()

    assert arm(gcs) is None
    after_unsigned = counters(emu)
    assert after_unsigned["unsigned"] >= 1 and after_unsigned["bad_signature"] == 0

    gcs.conn.setup_signing(OTHER_KEY, sign_outgoing=True)
    assert arm(gcs) is None
    after_wrong = counters(emu)
    assert after_wrong["bad_signature"] >= 1
    assert after_wrong["unsigned"] == after_unsigned["unsigned"]

    gcs.conn.setup_signing(KEY, sign_outgoing=True)
    ack = arm(gcs)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    # What the vehicle sends is signed with the key and verifies here.
    hb = gcs.wait("HEARTBEAT", 5.0)
    assert hb is not None and hb.get_signed()
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    final = counters(emu)
    assert final["stale"] == 0 and final["delivered_messages"] > after_wrong["delivered_messages"]


def _stranger(emu: Any, key: bytes | None = None) -> Any:
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{emu.vehicle_ports[0]}",
                                      source_system=200, source_component=1, dialect="common")
    if key is not None:
        conn.setup_signing(key, sign_outgoing=True)
    return conn


def _hears(conn: Any, seconds: float = 2.5) -> bool:
    return conn.recv_match(type="HEARTBEAT", blocking=True, timeout=seconds) is not None


def test_only_an_authentic_datagram_moves_the_downlink(emulator_factory: Any,
                                                      tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    emu = emulator_factory("--signing-key-file", str(key_file), speed=2.0)
    gcs = emu.gcs(1)
    gcs.conn.setup_signing(KEY, sign_outgoing=True)
    gcs.connect()
    stranger = _stranger(emu)
    stranger.write(b"\xfd\x09garbage that is no MAVLink frame")
    stranger.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # unsigned
    assert not _hears(stranger)
    assert gcs.wait("HEARTBEAT", 5.0) is not None  # the signed ground side keeps its link
    # Signed with the key, the newcomer is a ground station: PX4 answers it now.
    signed = _stranger(emu, KEY)
    signed.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert _hears(signed)
    stranger.close()
    signed.close()


def test_without_signing_garbage_does_not_move_the_downlink(emulator_factory: Any) -> None:
    emu = emulator_factory(speed=2.0)
    gcs = emu.gcs(1)
    gcs.connect()
    stranger = _stranger(emu)
    stranger.write(b"\xfd\x09garbage that is no MAVLink frame")
    assert not _hears(stranger)
    assert gcs.wait("HEARTBEAT", 5.0) is not None
    stranger.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    assert _hears(stranger)  # any real MAVLink talker is answered, as PX4 does
    stranger.close()


def _radio_tx(conn: Any, target: int) -> None:
    from mavsearch.protocol import RADIO_TX, TUNNEL_PAYLOAD_MAX

    payload = b"\x05\x00\x00\x01forged map"  # a chunk head and a body, as fly sends them
    conn.mav.tunnel_send(target, 1, RADIO_TX, len(payload),
                         list(payload) + [0] * (TUNNEL_PAYLOAD_MAX - len(payload)))


def _upload_one(conn: Any, target: int, timeout: float = 3.0) -> Any:
    """MISSION_COUNT 1 and the item; the vehicle's MISSION_ACK, or None."""
    from emulator_harness import waypoint

    conn.mav.mission_count_send(target, 1, 1, 0)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                              blocking=True, timeout=0.5)
        if msg is None:
            conn.mav.mission_count_send(target, 1, 1, 0)
        elif msg.get_type() == "MISSION_ACK":
            return msg
        else:
            conn.mav.send(waypoint(0, 47.0, 8.0, target=target))
    return None


def test_a_ground_station_without_the_key_can_neither_arm_nor_upload_nor_inject_maps(
    emulator_factory: Any, tmp_path: Path,
) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    demo = Path(__file__).resolve().parents[2] / "missions" / "demo.toml"
    emu = emulator_factory("--signing-key-file", str(key_file), "--control-port", "0",
                           vehicles=3, scenario=demo, speed=2.0)
    gcs = emu.gcs(1)
    gcs.conn.setup_signing(KEY, sign_outgoing=True)
    gcs.connect()
    before = control(emu, cmd="counters", vehicle=1)

    for key in (None, OTHER_KEY):  # no key, and the wrong key
        stranger = _stranger(emu, key)
        stranger.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        assert _upload_one(stranger, 1) is None
        _radio_tx(stranger, 1)
        stranger.close()
    time.sleep(1.0)
    after = control(emu, cmd="counters", vehicle=1)
    hb = gcs.wait("HEARTBEAT", 5.0)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert gcs.download() == []  # nothing was uploaded
    assert after["radio"]["tx"] == before["radio"]["tx"]  # no map data went on the air
    link0, link1 = before["links"]["1"], after["links"]["1"]
    assert link1["unsigned"] - link0["unsigned"] >= 3  # arm, count, tunnel at least
    assert link1["bad_signature"] - link0["bad_signature"] >= 3

    # With the key, the same three things work.
    friend = _stranger(emu, KEY)
    ack = _upload_one(friend, 1)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    friend.mav.command_long_send(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    armed = friend.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)
    assert armed is not None and armed.result == M.MAV_RESULT_ACCEPTED
    _radio_tx(friend, 1)
    time.sleep(1.0)
    assert control(emu, cmd="counters", vehicle=1)["radio"]["tx"] > before["radio"]["tx"]
    friend.close()


def test_a_replayed_signed_command_is_stale(emulator_factory: Any, tmp_path: Path) -> None:
    key_file = tmp_path / "key"
    key_file.write_text(KEY.hex())
    emu = emulator_factory("--signing-key-file", str(key_file), "--control-port", "0")
    gcs = emu.gcs(1)
    gcs.conn.setup_signing(KEY, sign_outgoing=True)
    gcs.connect()
    frame = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                           1, 0, 0, 0, 0, 0, 0).pack(gcs.conn.mav)
    gcs.conn.write(frame)
    ack = gcs.wait("COMMAND_ACK", 5.0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    before = counters(emu)["stale"]
    gcs.conn.write(frame)  # the very same bytes again: an attacker's replay
    time.sleep(1.0)
    assert counters(emu)["stale"] == before + 1
