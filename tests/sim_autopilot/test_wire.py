"""The fast packer (sim_autopilot/wire.py) gives pymavlink's bytes, signed and unsigned.

Every message a vehicle builds (each stream, each autopilot personality, on the
ground and flying) is packed twice: by the vehicle's Link (precompiled structs,
from the fields without an object) and by pymavlink's ``msg.pack`` on a twin
MAVLink object with the same sequence number and signing state.  The frames
must be equal byte for byte; a receiving pymavlink must accept ours.
"""

from __future__ import annotations

import random
from typing import Any

import pytest
from pymavlink.dialects.v20 import ardupilotmega as APM
from pymavlink.dialects.v20 import common as M

from sim_autopilot import wire
from sim_autopilot.links import Link
from sim_autopilot.telemetry import DEFAULT_RATES_HZ
from sim_autopilot.vehicle import Vehicle, VehicleConfig

HOME = (47.397742, 8.545594, 488.0)
KEY = bytes(range(32))
_GCS = M.MAVLink(None, srcSystem=245, srcComponent=190)


def twin(link: Link) -> M.MAVLink:
    """A pymavlink MAVLink in the state the link's next frame is packed with."""
    mav = M.MAVLink(None, srcSystem=link.sysid, srcComponent=link.compid)
    mav.seq = link.mav.seq
    if link.signing_key is not None:
        mav.signing.secret_key = link.signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link.mav.signing.link_id
        mav.signing.timestamp = link.mav.signing.timestamp
    return mav


def make_link(signed: bool, sysid: int = 7) -> Link:
    # A fixed signing clock: both packers stamp the same timestamps.
    return Link(sysid, signing_key=KEY if signed else None, signing_clock=lambda: 1.7e9)


def flying(autopilot: str, vehicle_type: str) -> tuple[Vehicle, list[tuple[float, Any]]]:
    """A vehicle armed and sent off, and what it built on the way (time, out)."""
    v = Vehicle(VehicleConfig(7, *HOME, vehicle_type=vehicle_type, autopilot=autopilot,
                              cruise_speed_mps=20.0, altitude_m=100.0), 0.0)
    built: list[tuple[float, Any]] = []
    # No NaN parameters: ArduPilot traps them (and stops talking).
    for command, p in ((M.MAV_CMD_COMPONENT_ARM_DISARM, (1, 0, 0, 0, 0, 0, 0)),
                       (M.MAV_CMD_NAV_TAKEOFF, (0, 0, 0, 0, 0, 0, 100))):
        msg = M.MAVLink_command_long_message(7, 1, command, 0, *p)
        msg.pack(_GCS)
        built.extend((0.0, m) for m in v.handle(msg, 0.0))
    if autopilot == "ardupilot":  # its streams are off until asked for (MAV1_*)
        req = M.MAVLink_request_data_stream_message(7, 1, M.MAV_DATA_STREAM_ALL, 10, 1)
        req.pack(_GCS)
        v.handle(req, 0.0)
    for i in range(1, 400):  # 20 s: on the ground, climbing, cruising
        now = i * 0.05
        built.extend((now, out) for out in v.advance(now))
    return v, built


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
@pytest.mark.parametrize(("autopilot", "vehicle_type"), [
    ("px4", "fixed-wing"), ("px4", "multicopter"), ("ardupilot", "fixed-wing")])
def test_every_streamed_message_packs_to_pymavlinks_bytes(
        signed: bool, autopilot: str, vehicle_type: str) -> None:
    v, built = flying(autopilot, vehicle_type)
    link = make_link(signed)
    receiver = APM.MAVLink(None)  # knows ArduPilot's EKF_STATUS_REPORT too
    if signed:
        receiver.signing.secret_key = KEY
    seen = set()
    for _now, out in built:
        msg = wire.message(out)
        expected = msg.pack(twin(link))
        assert link.pack_out(out) == expected, msg.get_type()
        [parsed] = receiver.parse_buffer(expected)
        assert parsed.get_signed() == signed
        seen.add(msg.get_type())
    on = {mid for mid in v._builders if (v._streams.interval_s(mid) or 0.0) > 0}
    streams = {APM.mavlink_map[mid].msgname for mid in on}
    if autopilot == "px4":
        assert on == set(DEFAULT_RATES_HZ)
    else:
        assert "EKF_STATUS_REPORT" in streams and len(streams) >= len(DEFAULT_RATES_HZ)
    assert streams <= seen, streams - seen
    # Requested on demand rather than streamed.
    for mid in (M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_HOME_POSITION):
        msg = v.build(mid, 20.0)
        expected = msg.pack(twin(link))
        assert link.pack(msg) == expected


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
def test_every_message_of_the_dialect_packs_like_pymavlink(signed: bool) -> None:
    """Every ardupilotmega (and so common) message, decoded from random payload bytes,
    also with all-zero payloads (truncated to one byte) and short ones."""
    rng = random.Random(0)
    link = make_link(signed, sysid=1)
    decoder = APM.MAVLink(None)
    for _mid, cls in sorted(APM.mavlink_map.items()):
        size = cls.unpacker.size
        zeros = bytes(size - 1)
        for payload in (rng.randbytes(size), bytes(size), rng.randbytes(1) + zeros):
            frame = wire.frame(payload, wire.message_type(cls), 0, 1, 1)
            msg = decoder.decode(bytearray(frame))
            assert type(msg) is cls
            expected = msg.pack(twin(link))
            assert link.pack(msg) == expected, cls.msgname


def test_fields_and_message_objects_pack_alike_with_constructor_defaults() -> None:
    for cls, args in ((M.MAVLink_statustext_message, (6, b"hello")),
                      (M.MAVLink_battery_status_message,
                       (0, 0, 3, 2500, [4000] * 4 + [65535] * 6, 100, -1, -1, 80))):
        a, b = make_link(False), make_link(False)
        assert a.pack_out((wire.message_type(cls), args)) == b.pack(cls(*args))


def test_sequence_and_signing_timestamp_advance_per_frame_only_when_packed() -> None:
    link = make_link(True)
    mav = twin(link)
    msg = M.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3)
    for _ in range(300):
        expected = msg.pack(mav)
        assert link.pack(msg) == expected
        mav.seq = (mav.seq + 1) % 256
    assert (link.mav.seq, link.mav.signing.timestamp) == (mav.seq, mav.signing.timestamp)
    bad = M.MAVLink_heartbeat_message(1, 12, 0, 1 << 40, 4, 3)  # custom_mode out of uint32
    with pytest.raises(Exception):  # noqa: B017 - struct.error, as pymavlink raises
        link.pack(bad)
    assert (link.mav.seq, link.mav.signing.timestamp) == (mav.seq, mav.signing.timestamp)
