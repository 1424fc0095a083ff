"""The mission protocol state machine, sans-IO, on real pymavlink messages (vehicle time)."""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as M

from sim_autopilot.mission_server import MissionServer

_GCS = M.MAVLink(None, srcSystem=255, srcComponent=230)
_OTHER = M.MAVLink(None, srcSystem=250, srcComponent=1)


def gcs(msg: Any, mav: Any = _GCS) -> Any:
    msg.pack(mav)
    return msg


def item(
    seq: int,
    lat: float = 47.4,
    lon: float = 8.5,
    command: int = M.MAV_CMD_NAV_WAYPOINT,
    frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
) -> Any:
    return gcs(
        M.MAVLink_mission_item_int_message(
            1, 1, seq, frame, command, 0, 1, 0, 5, 0, 0, round(lat * 1e7), round(lon * 1e7), 50.0, 0
        )
    )


def legacy(seq: int, lat: float = 47.4, lon: float = 8.5) -> Any:
    return gcs(
        M.MAVLink_mission_item_message(
            1,
            1,
            seq,
            M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            M.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0,
            5,
            0,
            0,
            lat,
            lon,
            50.0,
            0,
        )
    )


def count(n: int, mission_type: int = 0) -> Any:
    return gcs(M.MAVLink_mission_count_message(1, 1, n, mission_type))


def kinds(out: list[Any]) -> list[tuple[str, int]]:
    return [(m.get_type(), getattr(m, "seq", getattr(m, "type", -1))) for m in out]


def upload(s: MissionServer, items: list[Any], now: float = 0.0) -> list[Any]:
    out = s.handle(count(len(items)), now)
    for it in items:
        out = s.handle(it, now)
    return out


def test_upload_requests_each_item_then_acks() -> None:
    s = MissionServer(1)
    assert kinds(s.handle(count(3), 0.0)) == [("MISSION_REQUEST_INT", 0)]
    assert kinds(s.handle(item(0), 0.0)) == [("MISSION_REQUEST_INT", 1)]
    assert kinds(s.handle(item(1), 0.0)) == [("MISSION_REQUEST_INT", 2)]
    (ack,) = s.handle(item(2, lat=47.5), 0.0)
    assert (ack.get_type(), ack.type, ack.target_system, ack.target_component) == (
        "MISSION_ACK",
        M.MAV_MISSION_ACCEPTED,
        255,
        230,
    )
    assert [it.seq for it in s.items] == [0, 1, 2]
    assert s.items[2].lat == 47.5


def test_out_of_order_and_duplicates_are_ignored_and_timeouts_re_request() -> None:
    s = MissionServer(1, retry_s=0.25, timeout_s=5.0)
    s.handle(count(3), 0.0)
    s.handle(item(0), 0.0)
    assert s.handle(item(2), 0.05) == []  # out of order
    assert s.handle(item(0), 0.06) == []  # duplicate
    assert s.tick(0.1) == []  # not yet
    assert kinds(s.tick(0.3)) == [("MISSION_REQUEST_INT", 1)]  # re-request the missing one
    assert kinds(s.tick(0.4)) == []
    assert kinds(s.tick(0.56)) == [("MISSION_REQUEST_INT", 1)]
    s.handle(item(1), 0.6)
    (ack,) = s.handle(item(2), 0.7)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert s.retries_sent == 2


def test_silence_cancels_and_keeps_the_old_mission() -> None:
    s = MissionServer(1, retry_s=0.25, timeout_s=5.0)
    upload(s, [item(0, lat=1.0)])
    s.handle(count(2), 10.0)
    s.handle(item(0, lat=2.0), 10.0)
    out: list[Any] = []
    t = 10.0
    while t < 16.0:
        t += 0.05
        out.extend(s.tick(t))
    assert kinds(out)[-1] == ("MISSION_ACK", M.MAV_MISSION_OPERATION_CANCELLED)
    assert [it.lat for it in s.items] == [1.0]


def test_invalid_items_are_refused_and_keep_the_old_mission() -> None:
    s = MissionServer(1)
    upload(s, [item(0, lat=1.0)])
    (ack,) = upload(s, [item(0), item(1, command=31337)])
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    (ack,) = upload(s, [item(0, lat=95.0)])
    assert ack.type == M.MAV_MISSION_INVALID_PARAM5_X
    (ack,) = upload(s, [item(0, frame=M.MAV_FRAME_LOCAL_NED)])
    assert ack.type == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert [it.lat for it in s.items] == [1.0]


def test_legacy_item_switches_to_legacy_requests() -> None:
    s = MissionServer(1)
    s.handle(count(2), 0.0)
    assert kinds(s.handle(legacy(0, lat=47.25), 0.0)) == [("MISSION_REQUEST", 1)]
    (ack,) = s.handle(legacy(1), 0.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert s.items[0].x == round(47.25 * 1e7)


def test_download_answers_int_and_legacy_requests() -> None:
    s = MissionServer(1)
    upload(s, [item(0, lat=47.1), item(1, lat=47.2)])
    (c,) = s.handle(gcs(M.MAVLink_mission_request_list_message(1, 1, 0)), 1.0)
    assert (c.get_type(), c.count) == ("MISSION_COUNT", 2)
    (it,) = s.handle(gcs(M.MAVLink_mission_request_int_message(1, 1, 1, 0)), 1.0)
    assert (it.get_type(), it.x) == ("MISSION_ITEM_INT", round(47.2 * 1e7))
    (it,) = s.handle(gcs(M.MAVLink_mission_request_message(1, 1, 0, 0)), 1.0)
    assert it.get_type() == "MISSION_ITEM"
    assert abs(it.x - 47.1) < 1e-6
    (bad,) = s.handle(gcs(M.MAVLink_mission_request_int_message(1, 1, 5, 0)), 1.0)
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE


def test_fence_and_rally_are_refused_but_list_empty() -> None:
    s = MissionServer(1)
    for mtype in (M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY):
        (ack,) = s.handle(count(3, mtype), 0.0)
        assert (ack.type, ack.mission_type) == (M.MAV_MISSION_UNSUPPORTED, mtype)
        (c,) = s.handle(gcs(M.MAVLink_mission_request_list_message(1, 1, mtype)), 0.0)
        assert (c.count, c.mission_type) == (0, mtype)


def test_lost_final_ack_is_repeated_and_clear_all_clears() -> None:
    s = MissionServer(1)
    upload(s, [item(0), item(1)])
    (ack,) = s.handle(item(1), 0.5)  # the client did not hear the ACK and repeats the item
    assert ack.type == M.MAV_MISSION_ACCEPTED
    (ack,) = s.handle(gcs(M.MAVLink_mission_clear_all_message(1, 1, 0)), 1.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert s.items == []


def test_items_from_another_client_do_not_join_a_transfer() -> None:
    s = MissionServer(1)
    s.handle(count(1), 0.0)
    assert (
        s.handle(
            gcs(
                M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0),
                _OTHER,
            ),
            0.0,
        )
        == []
    )
    assert s.busy


def test_set_current() -> None:
    changed: list[int] = []
    s = MissionServer(1, on_set_current=lambda seq: changed.append(seq) or [])
    upload(s, [item(0), item(1), item(2)])
    s.handle(gcs(M.MAVLink_mission_set_current_message(1, 1, 2)), 0.0)
    assert s.current == 2 and changed == [2]
    (ack,) = s.handle(gcs(M.MAVLink_mission_set_current_message(1, 1, 9)), 0.0)
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    assert s.current == 2
