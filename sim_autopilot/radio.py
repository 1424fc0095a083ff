"""The inter-vehicle radio: RADIO_TX from one ground side -> RADIO_RX at the others within R(t).

A ground side hands its vehicle a TUNNEL with payload type ``RADIO_TX``
(``mavsearch/protocol.py``) to broadcast.  The radio delivers it, at that
moment, to the ground side of every other live vehicle whose true horizontal
distance from the sender (WGS-84 geodesic between the vehicles' positions) is
at most R(t), ``scenario.range_at(mission time)`` (paper §5.3, Eq. 26-27's
C_i(k) on the real positions); R = 0 delivers nothing.  Each delivery is a
TUNNEL ``RADIO_RX`` (the sender's system id, then its payload unchanged) sent
through the receiver's own link, so that link's faults apply.  Chunking and
sequence numbers are the ground sides' business (``chunk_message``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from mavsearch.geo import WGS84
from mavsearch.protocol import RADIO_RX, RADIO_TX, RADIO_TX_MAX, encode_radio_rx
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.tunnel import Emit, tunnel

DEFAULT_RANGE_M = float("inf")


class RadioVehicle(Protocol):
    alive: bool
    lat: float
    lon: float
    tunnel_hook: Callable[[Any, float], None] | None


@dataclass
class RadioCounters:
    tx: int = 0  # RADIO_TX payloads the ground sides gave their vehicles
    delivered: int = 0  # RADIO_RX handed to a receiver's link and sent on
    out_of_range: int = 0  # (sender, receiver) pairs farther apart than R(t)
    dropped_fault: int = 0  # in range, but the receiver's link dropped it
    receiver_dead: int = 0
    sender_dead: int = 0
    bad_payload: int = 0  # a TUNNEL that is not RADIO_TX, or too long

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Radio:
    """Relays radio broadcasts between the vehicles of a fleet (see the module docstring)."""

    def __init__(
        self,
        vehicles: Mapping[int, RadioVehicle],
        emit: Emit,
        *,
        range_at: Callable[[float], float] | None = None,
        default_range_m: float = DEFAULT_RANGE_M,
        mission_clock: MissionClock | None = None,
    ) -> None:
        self.vehicles = dict(vehicles)
        self.emit = emit
        self.range_at = range_at if range_at is not None else (lambda _t: default_range_m)
        self.clock = mission_clock if mission_clock is not None else MissionClock()
        self.counters = RadioCounters()
        self.delivered_to: dict[int, int] = dict.fromkeys(self.vehicles, 0)

    def add_vehicle(self, sysid: int, vehicle: RadioVehicle) -> None:
        """One more vehicle on the radio (``--attach`` learns system ids as they come)."""
        self.vehicles[sysid] = vehicle
        self.delivered_to.setdefault(sysid, 0)

    def install(self) -> None:
        for sysid, vehicle in self.vehicles.items():
            vehicle.tunnel_hook = self._hook(sysid)

    def _hook(self, sysid: int) -> Callable[[Any, float], None]:
        def on_tunnel(msg: Any, now: float) -> None:
            self.on_tunnel(sysid, msg, now)

        return on_tunnel

    def range_now(self, now: float) -> float:
        return float(self.range_at(self.clock.mission_time(now)))

    def on_tunnel(self, sender: int, msg: Any, now: float) -> None:
        """A TUNNEL that vehicle ``sender`` got from its ground side."""
        length = int(msg.payload_length)
        if msg.payload_type != RADIO_TX or length > RADIO_TX_MAX:
            self.counters.bad_payload += 1
            return
        self.counters.tx += 1
        src = self.vehicles.get(sender)
        if src is None or not src.alive:
            self.counters.sender_dead += 1
            return
        payload = encode_radio_rx(sender, bytes(msg.payload[:length]))
        for receiver in self.receivers(sender, now):
            if self.emit(receiver, tunnel(RADIO_RX, payload), now):
                self.counters.delivered += 1
                self.delivered_to[receiver] += 1
            else:
                self.counters.dropped_fault += 1

    def receivers(self, sender: int, now: float) -> list[int]:
        """The live vehicles within R(t) of ``sender``; counts those out of range or dead."""
        src = self.vehicles[sender]
        others = [s for s in self.vehicles if s != sender]
        live = [s for s in others if self.vehicles[s].alive]
        self.counters.receiver_dead += len(others) - len(live)
        if not live:
            return []
        r = self.range_now(now)
        if r <= 0:
            self.counters.out_of_range += len(live)
            return []
        if np.isinf(r):
            return live
        lat = np.array([self.vehicles[s].lat for s in live])
        lon = np.array([self.vehicles[s].lon for s in live])
        _, _, dist = WGS84.inv(np.full_like(lon, src.lon), np.full_like(lat, src.lat), lon, lat)
        near = np.asarray(dist) <= r
        self.counters.out_of_range += int((~near).sum())
        return [s for s, ok in zip(live, near.tolist(), strict=True) if ok]
