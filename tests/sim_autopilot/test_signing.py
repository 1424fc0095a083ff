"""MAVLink 2 signing policy of a Link, with frames signed by pymavlink itself."""

from __future__ import annotations

import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from sim_autopilot.links import Link

KEY = bytes(range(32))
OTHER_KEY = bytes(reversed(range(32)))


def now_ticks() -> int:
    return int((time.time() - 1420070400) * 100_000)


def ground(key: bytes | None = None) -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    if key is not None:
        mav.signing.secret_key = key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = now_ticks()
    return mav


def arm(mav: mavlink2.MAVLink) -> bytes:
    data = mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def heartbeat(mav: mavlink2.MAVLink) -> bytes:
    data = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def test_unsigned_command_is_rejected_and_counted() -> None:
    link = Link(1, signing_key=KEY)
    assert link.receive(arm(ground()), 0.0) == []
    assert link.counters.unsigned == 1
    assert link.counters.delivered_messages == 0


def test_wrongly_signed_command_is_rejected_and_counted() -> None:
    link = Link(1, signing_key=KEY)
    assert link.receive(arm(ground(OTHER_KEY)), 0.0) == []
    assert link.counters.bad_signature == 1
    assert link.counters.unsigned == 0


def test_signed_command_is_accepted() -> None:
    link = Link(1, signing_key=KEY)
    [msg] = link.receive(arm(ground(KEY)), 0.0)
    assert msg.command == 400 and msg.get_signed()
    assert link.counters.as_dict()["delivered_messages"] == 1


def test_replayed_command_is_rejected_as_stale() -> None:
    link = Link(1, signing_key=KEY)
    frame = arm(ground(KEY))
    assert len(link.receive(frame, 0.0)) == 1
    assert link.receive(frame, 0.1) == []
    assert link.counters.stale == 1


def test_old_stream_is_rejected_as_stale() -> None:
    link = Link(1, signing_key=KEY)
    old = ground(KEY)
    old.signing.timestamp = now_ticks() - 3600 * 100_000  # an hour ago
    assert link.receive(arm(old), 0.0) == []
    assert link.counters.stale == 1


def test_forged_frame_does_not_lock_out_the_real_sender() -> None:
    link = Link(1, signing_key=KEY)
    forger = ground(OTHER_KEY)
    forger.signing.timestamp = now_ticks() + 10**12  # far in the future
    assert link.receive(arm(forger), 0.0) == []
    assert len(link.receive(arm(ground(KEY)), 0.1)) == 1


@pytest.mark.parametrize("key", [None, OTHER_KEY])
def test_heartbeat_may_come_unsigned_or_wrongly_signed(key: bytes | None) -> None:
    link = Link(1, signing_key=KEY)
    assert [m.get_type() for m in link.receive(heartbeat(ground(key)), 0.0)] == ["HEARTBEAT"]


def test_protected_messages_need_a_signature() -> None:
    gcs = ground()
    link = Link(1, signing_key=KEY)
    frames = [
        gcs.mission_count_encode(1, 1, 3, 0).pack(gcs),
        gcs.mission_clear_all_encode(1, 1, 0).pack(gcs),
        gcs.param_set_encode(1, 1, b"FW_AIRSPD_TRIM", 15.0, 9).pack(gcs),
        gcs.set_mode_encode(1, 1, 0).pack(gcs),
        gcs.tunnel_encode(1, 1, 0x8D02, 3, [1, 2, 3] + [0] * 125).pack(gcs),
    ]
    for frame in frames:
        assert link.receive(frame, 0.0) == []
    assert link.counters.unsigned == len(frames)
    # Reading is allowed unsigned.
    assert len(link.receive(gcs.mission_request_list_encode(1, 1, 0).pack(gcs), 0.0)) == 1
    assert len(link.receive(gcs.param_request_list_encode(1, 1).pack(gcs), 0.0)) == 1


def test_outgoing_messages_are_signed_and_verify_with_the_key() -> None:
    link = Link(1, signing_key=KEY)
    gcs = ground(KEY)
    gcs.signing.sign_outgoing = False
    for i in range(5):
        [(_, data)] = link.send(mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3), float(i))
        [msg] = gcs.parse_buffer(data)
        assert msg.get_type() == "HEARTBEAT" and msg.get_signed()
    assert gcs.signing.goodsig_count == 5


def test_unsigned_link_admits_everything() -> None:
    link = Link(1)
    assert len(link.receive(arm(ground()), 0.0)) == 1
    assert len(link.receive(arm(ground(OTHER_KEY)), 0.0)) == 1


def test_signing_key_must_be_32_bytes() -> None:
    with pytest.raises(ValueError, match="32 bytes"):
        Link(1, signing_key=b"short")


def test_a_fast_clock_does_not_lock_out_a_client_that_connects_late() -> None:
    # At --speed 100, ten wall minutes are a thousand vehicle minutes; the
    # signing timestamps must still track real time, or a client whose
    # timestamps come from its wall clock would be "a minute behind" forever.
    link = Link(1, signing_key=KEY)
    link.send(mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3), 60_000.0)
    [msg] = link.receive(arm(ground(KEY)), 60_000.1)
    assert msg.command == 400


def test_signing_timestamps_follow_the_signing_clock() -> None:
    wall = [1_800_000_000.0]
    link = Link(1, signing_key=KEY, signing_clock=lambda: wall[0])
    gcs = ground(KEY)
    stamps = []
    for i in range(3):
        wall[0] += 10.0
        [(_, data)] = link.send(mavlink2.MAVLink_heartbeat_message(1, 12, 0, 0, 4, 3), i * 0.1)
        [msg] = gcs.parse_buffer(data)
        assert msg.get_signed()
        stamps.append(int.from_bytes(data[-12:-6], "little"))
    expect = int((1_800_000_010.0 - 1420070400) * 100_000)
    assert stamps[0] == expect and stamps[1] - stamps[0] == stamps[2] - stamps[1] == 1_000_000
