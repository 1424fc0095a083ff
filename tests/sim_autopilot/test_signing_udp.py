"""Signing on the real emulator: --signing-key-file, pymavlink's signing on the ground side."""

from __future__ import annotations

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
