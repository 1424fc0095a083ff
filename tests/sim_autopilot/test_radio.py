"""Radio: RADIO_TX relayed as RADIO_RX within R(t), through the receivers' real Links.

The vehicles are real sans-IO vehicles standing on the ground (the radio reads
their position and liveness); the bytes travel through real Links and are
parsed by pymavlink on the ground side.
"""

from __future__ import annotations

from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.geo import GridGeo
from mavsearch.protocol import RADIO_RX, RADIO_TX, chunk_message, decode_radio_rx
from sim_autopilot.links import Link
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.radio import Radio
from sim_autopilot.tunnel import tunnel
from sim_autopilot.vehicle import Vehicle, VehicleConfig

GEO = GridGeo(47.397742, 8.545594, 100.0)


class Net:
    """Vehicles at given east offsets (m), their Links, and a ground side per vehicle."""

    def __init__(self, east_m: list[float], **radio_kw: Any) -> None:
        self.vehicles = {
            i + 1: Vehicle(VehicleConfig(i + 1, *GEO.metres_to_latlon(e, 0.0), 488.0, geo=GEO), 0.0)
            for i, e in enumerate(east_m)
        }
        self.links = {i: Link(i) for i in self.vehicles}
        self.ground = {i: mavlink2.MAVLink(None, 255, 190) for i in self.vehicles}
        self.inbox: dict[int, list[Any]] = {i: [] for i in self.vehicles}
        self.radio = Radio(self.vehicles, self.emit, **radio_kw)
        self.radio.install()

    def emit(self, sysid: int, msg: Any, now: float) -> int:
        out = self.links[sysid].send(msg, now)
        for _, data in out:
            self.inbox[sysid].extend(self.ground[sysid].parse_buffer(data) or [])
        return len(out)

    def broadcast(self, sysid: int, payload: bytes, now: float = 0.0) -> None:
        # What the vehicle would hand to its tunnel_hook after Link.receive.
        self.vehicles[sysid].tunnel_hook(tunnel(RADIO_TX, payload), now)

    def heard(self, sysid: int) -> list[tuple[int, bytes]]:
        out = []
        for m in self.inbox[sysid]:
            assert m.get_type() == "TUNNEL" and m.payload_type == RADIO_RX
            out.append(decode_radio_rx(bytes(m.payload[: m.payload_length])))
        return out


def test_delivers_within_range_and_not_beyond() -> None:
    net = Net([0.0, 900.0, 1100.0], default_range_m=1000.0)
    net.broadcast(1, b"map-share")
    assert net.heard(2) == [(1, b"map-share")]
    assert net.heard(3) == []
    assert net.heard(1) == []  # never back to the sender
    c = net.radio.counters
    assert (c.tx, c.delivered, c.out_of_range) == (1, 1, 1)


def test_range_is_symmetric_in_the_true_positions() -> None:
    net = Net([0.0, 900.0, 1100.0], default_range_m=1000.0)
    net.broadcast(3, b"x")
    assert net.heard(2) == [(3, b"x")]  # 200 m away
    assert net.heard(1) == []  # 1100 m away


def test_nothing_is_delivered_while_r_is_zero() -> None:
    net = Net([0.0, 1.0, 2.0], default_range_m=0.0)
    net.broadcast(1, b"x")
    assert net.heard(2) == net.heard(3) == []
    assert net.radio.counters.out_of_range == 2


def test_r_follows_the_schedule_on_mission_time() -> None:
    clock = MissionClock()
    schedule = {0.0: 600.0, 300.0: 0.0, 360.0: 600.0}

    def range_at(t: float) -> float:
        return [r for s, r in schedule.items() if s <= t][-1]

    net = Net([0.0, 500.0], range_at=range_at, mission_clock=clock)
    clock.start(100.0)  # the mission starts at vehicle time 100
    for now in (100.0, 399.0, 400.0, 459.0, 460.0):
        net.broadcast(1, str(now).encode(), now)
    assert [p for _, p in net.heard(2)] == [b"100.0", b"399.0", b"460.0"]


def test_dead_receivers_get_nothing() -> None:
    net = Net([0.0, 10.0, 20.0])
    net.vehicles[2].alive = False
    net.broadcast(1, b"x")
    assert net.heard(2) == [] and net.heard(3) == [(1, b"x")]
    assert net.radio.counters.receiver_dead == 1


def test_receiver_link_faults_apply_and_are_counted() -> None:
    net = Net([0.0, 10.0, 20.0])
    net.links[3].faults.set("up", loss=1.0)
    net.broadcast(1, b"x")
    assert net.heard(2) == [(1, b"x")] and net.heard(3) == []
    assert (net.radio.counters.delivered, net.radio.counters.dropped_fault) == (1, 1)
    assert net.links[3].counters.dropped_loss_up == 1


def test_other_tunnel_payloads_are_counted_not_relayed() -> None:
    net = Net([0.0, 10.0])
    net.vehicles[1].tunnel_hook(tunnel(0x1234, b"hello"), 0.0)
    assert net.heard(2) == []
    assert net.radio.counters.bad_payload == 1


def test_chunked_messages_arrive_whole_and_in_order() -> None:
    from mavsearch.protocol import Reassembler

    net = Net([0.0, 10.0])
    data = bytes(range(256)) * 3
    chunks = chunk_message(7, data)
    assert len(chunks) > 1
    for chunk in chunks:
        net.broadcast(1, chunk)
    r = Reassembler()
    whole = [m for s, p in net.heard(2) if (m := r.add(s, p)) is not None]
    assert whole == [data]
