"""Link: parsing, packing and faults, fed with real MAVLink bytes made by pymavlink."""

from __future__ import annotations

import random

from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from sim_autopilot.links import Link, Window, corrupt_datagram


def ground() -> mavlink2.MAVLink:
    mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    return mav


def gcs_heartbeat(mav: mavlink2.MAVLink) -> bytes:
    data = mav.heartbeat_encode(6, 8, 0, 0, 4).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return data


def vehicle_heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(1, 12, 0x81, 4 << 16, 4, 3)


def test_receive_delivers_what_the_ground_packed() -> None:
    gcs = ground()
    link = Link(3)
    msgs = link.receive(gcs.command_long_encode(3, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0).pack(gcs), 0.0)
    assert [m.get_type() for m in msgs] == ["COMMAND_LONG"]
    assert (msgs[0].command, msgs[0].param1, msgs[0].get_srcSystem()) == (400, 1.0, 255)
    assert link.counters.delivered_messages == 1 and link.counters.garbage == 0


def test_send_packs_mavlink2_as_the_vehicle_with_its_own_sequence() -> None:
    gcs = ground()
    link = Link(7, 1)
    seqs = []
    for i in range(300):
        [(at, data)] = link.send(vehicle_heartbeat(), i * 0.1)
        assert at == i * 0.1
        assert data[0] == mavlink2.PROTOCOL_MARKER_V2
        [msg] = gcs.parse_buffer(data)
        assert (msg.get_srcSystem(), msg.get_srcComponent(), msg.autopilot) == (7, 1, 12)
        seqs.append(msg.get_seq())
    assert seqs == [i % 256 for i in range(300)]
    assert link.counters.tx_datagrams == link.counters.tx_messages == 300


def test_garbage_before_a_frame_is_counted_and_the_frame_still_arrives() -> None:
    gcs = ground()
    link = Link(1)
    msgs = link.receive(b"\x00\x01junk" + gcs_heartbeat(gcs), 0.0)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"]
    assert link.counters.garbage == 1


def test_truncated_frame_does_not_swallow_the_next_datagram() -> None:
    gcs = ground()
    link = Link(1)
    whole = gcs_heartbeat(gcs)
    assert link.receive(whole[:7], 0.0) == []
    assert [m.get_type() for m in link.receive(gcs_heartbeat(gcs), 0.1)] == ["HEARTBEAT"]
    assert link.counters.garbage == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data: bytes) -> None:
    link = Link(1)
    for msg in link.receive(data, 0.0):
        assert isinstance(msg, mavlink2.MAVLink_message)
    # Whatever came before, the link still parses the next datagram.
    assert [m.get_type() for m in link.receive(gcs_heartbeat(ground()), 1.0)] == ["HEARTBEAT"]


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_corrupted_frames_always_fail_the_crc(seed: int) -> None:
    gcs = ground()
    link = Link(2)
    position = mavlink2.MAVLink_global_position_int_message(1, 2, 3, 4, 5, 6, 7, 8, 9)
    [(_, data)] = link.send(position, 0.0)
    bad = corrupt_datagram(data, random.Random(seed))
    assert bad != data and len(bad) == len(data)
    [msg] = gcs.parse_buffer(bad)
    assert isinstance(msg, mavlink2.MAVLink_bad_data)
    assert "CRC" in msg.reason


def test_outbound_corruption_reaches_the_ground_as_garbage() -> None:
    gcs = ground()
    link = Link(1)
    link.faults.set("up", corrupt=1.0)
    for i in range(50):
        [(_, data)] = link.send(vehicle_heartbeat(), float(i))
        assert all(isinstance(m, mavlink2.MAVLink_bad_data) for m in gcs.parse_buffer(data))
    assert link.counters.corrupted_up == 50


def test_inbound_corruption_is_counted_as_corrupt_and_garbage_and_never_delivered() -> None:
    gcs = ground()
    link = Link(1)
    link.faults.set("down", corrupt=1.0)
    for i in range(50):
        assert link.receive(gcs_heartbeat(gcs), float(i)) == []
    assert link.counters.corrupted_down == 50
    assert link.counters.garbage == 50
    assert link.counters.delivered_messages == 0


def test_loss_rate_drops_about_that_fraction_reproducibly() -> None:
    def pattern(seed: int) -> list[bool]:
        link = Link(4, seed=seed)
        link.faults.set("up", loss=0.2)
        return [bool(link.send(vehicle_heartbeat(), i * 0.01)) for i in range(4000)]

    sent = pattern(1)
    lost = sent.count(False)
    # Binomial(4000, 0.2): mean 800, sd ~25; 6 sd either way.
    assert 650 < lost < 950
    assert pattern(1) == sent
    assert pattern(2) != sent


def test_loss_in_one_direction_leaves_the_other_alone() -> None:
    gcs = ground()
    link = Link(1)
    link.faults.set("down", loss=1.0)
    assert link.receive(gcs_heartbeat(gcs), 0.0) == []
    assert link.send(vehicle_heartbeat(), 0.0)
    assert (link.counters.dropped_loss_down, link.counters.dropped_loss_up) == (1, 0)


def test_cut_window_drops_exactly_the_window() -> None:
    link = Link(1)
    link.faults.cut(10.0, 20.0, "up")
    times = [i * 0.25 for i in range(120)]
    kept = [t for t in times if link.send(vehicle_heartbeat(), t)]
    assert kept == [t for t in times if not 10.0 <= t < 20.0]
    assert link.counters.dropped_cut_up == sum(1 for t in times if 10.0 <= t < 20.0)


def test_scheduled_loss_window_acts_only_inside_it() -> None:
    link = Link(1)
    link.faults.add_window(Window(5.0, 6.0, loss=1.0), "down")
    gcs = ground()
    delivered = [bool(link.receive(gcs_heartbeat(gcs), t / 10)) for t in range(100)]
    assert delivered == [not 50 <= t < 60 for t in range(100)]


def test_latency_and_jitter_delay_outbound_datagrams_within_bounds() -> None:
    link = Link(1)
    link.faults.set("up", latency_s=0.5, jitter_s=0.1)
    delays = []
    for i in range(500):
        [(at, _)] = link.send(vehicle_heartbeat(), float(i))
        delays.append(at - i)
    assert all(0.4 - 1e-9 <= d <= 0.6 + 1e-9 for d in delays)
    assert max(delays) - min(delays) > 0.1  # jitter really varies


def test_inbound_latency_holds_messages_until_due() -> None:
    gcs = ground()
    link = Link(1)
    link.faults.set("down", latency_s=2.0)
    assert link.receive(gcs_heartbeat(gcs), 10.0) == []
    assert link.next_inbound_due() == 12.0
    assert link.poll(11.9) == []
    assert [m.get_type() for m in link.poll(12.0)] == ["HEARTBEAT"]
    assert link.poll(13.0) == []


def test_every_ground_station_heard_recently_is_served_the_last_one_always() -> None:
    gcs = ground()
    wall = [0.0]
    link = Link(1, wall_clock=lambda: wall[0])
    first, second, third = ("127.0.0.1", 14550), ("127.0.0.1", 40000), ("127.0.0.1", 40001)
    link.receive(gcs_heartbeat(gcs), 0.0, source=first)
    link.receive(gcs_heartbeat(gcs), 1.0, source=second)
    assert link.destinations(1.0) == [first, second] and link.peer == second
    link.receive(gcs_heartbeat(gcs), 2.0, source=first)  # heard again: the last one now
    assert link.destinations(2.0) == [second, first] and link.peer == first
    # Garbage from a third address serves nobody new.
    link.receive(b"\xfd\x09garbage", 2.0, source=third)
    assert third not in link.destinations(2.0)
    # Silent for PEER_TIMEOUT_S of vehicle time but not of wall time: still served
    # (a ground station heartbeats at 1 Hz of wall time, whatever the speed-up).
    assert link.destinations(100.0) == [second, first]
    wall[0] = 10.0  # and of wall time too: only the last one heard is left
    assert link.destinations(100.0) == [first]
    assert link.destinations(10_000.0) == [first]  # the last one is never dropped


def test_at_most_max_peers_addresses_are_served() -> None:
    from sim_autopilot.links import MAX_PEERS

    gcs = ground()
    link = Link(1)
    for port in range(30000, 30000 + 3 * MAX_PEERS):
        link.receive(gcs_heartbeat(gcs), 0.0, source=("127.0.0.1", port))
    served = link.destinations(0.0)
    assert len(served) == MAX_PEERS and served[-1] == ("127.0.0.1", 30000 + 3 * MAX_PEERS - 1)
