"""Map sharing between the agents while flying: through the vehicles' radios, or local.

``mesh`` (the emulator's radio, or any radio that carries TUNNEL): each agent's
:class:`~mavsearch.core.agent.SharedState` (compressed by the core) goes to
its own vehicle as chunked TUNNEL ``RADIO_TX`` (:func:`mavsearch.protocol.
chunk_message`, message id = decision step); neighbours' snapshots come back
through each vehicle as ``RADIO_RX`` and are put together per sender by a
:class:`~mavsearch.protocol.Reassembler`.  So R(t), link loss and a dead
vehicle act on the real messages.  Each snapshot carries the step it was
taken at; one that arrives after its step was decided is fused the next step
and counted as late.  Garbage (chunks that do not fit, states that do not
decode) is dropped and counted.

On a lossy link one broadcast reaches a neighbour only if both its own
downlink and the neighbour's uplink carry it.  fly is the ground side of
every vehicle, so it sees which snapshots each receiver got: within the
step's budget (:meth:`MeshExchange.settle`) a snapshot that an expected
receiver (in range by the planned cells and R) has not got is broadcast
again, ``REBROADCASTS`` times a budget at most (``rebroadcasts``); copies that
arrive twice are counted (``duplicates``) and kept once.

``local`` (autopilots without an emulated radio): who hears whom is decided
inside the planner from the vehicles' reported cells and the scenario's
R(k·step_s), exactly as ``simulate`` does (Eq. 26-27,
:class:`mavsearch.swarm.exchange.LocalExchange`).

Both are exchange strategies of the swarm engine (:mod:`mavsearch.swarm.exchange`),
registered by name; ``--radio`` offers every registered one.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mavsearch.core.agent import SharedState, SharedStateError
from mavsearch.core.comm import comm_matrix
from mavsearch.fly.link import Message, VehicleLink, tunnel_message
from mavsearch.protocol import (
    RADIO_RX,
    RADIO_TX,
    PayloadError,
    Reassembler,
    chunk_message,
    decode_radio_rx,
)
from mavsearch.swarm.exchange import EXCHANGES, Delivery, register_exchange

REBROADCASTS = 6  # rounds of rebroadcasting within one step's budget, at most


@dataclass
class RadioCounters:
    messages_sent: int = 0  # snapshots broadcast
    bytes_sent: int = 0  # TUNNEL payload bytes, chunk headers included
    messages_received: int = 0  # whole snapshots put back together
    bytes_received: int = 0
    late: int = 0  # arrived after their step was decided: fused one step late
    garbage: int = 0  # chunks or snapshots that did not decode
    rebroadcasts: int = 0  # snapshots sent again for a receiver that had not got them
    duplicates: int = 0  # a snapshot a receiver already had (a rebroadcast's copy)
    missing: int = 0  # expected (receiver, sender) pairs still missing at the budget's end

    @property
    def bytes_per_message(self) -> float:
        return self.bytes_sent / self.messages_sent if self.messages_sent else 0.0


@dataclass
class MeshRadio:
    """Snapshots through the vehicles' radios; one inbox per receiving vehicle (0-based).

    ``shape`` is the scenario's grid: a snapshot of another grid (another
    scenario's swarm on the same radio channel) or from a cell outside it is
    refused and counted as garbage, never handed to the agents.
    """

    n: int
    shape: tuple[int, int]
    counters: RadioCounters = field(default_factory=RadioCounters)
    _reassemblers: dict[int, Reassembler] = field(default_factory=dict)
    _inbox: dict[int, list[SharedState]] = field(default_factory=dict)

    mode = "mesh"

    def broadcast(self, link: VehicleLink, state: SharedState, again: bool = False) -> int:
        """Send ``state`` out through its own vehicle's radio; returns bytes sent."""
        data = state.to_bytes()
        sent = 0
        for chunk in chunk_message(state.step, data):
            link.send(tunnel_message(link, RADIO_TX, chunk))
            sent += len(chunk)
        if again:
            self.counters.rebroadcasts += 1
        else:
            self.counters.messages_sent += 1
        self.counters.bytes_sent += sent
        return sent

    def on_tunnel(self, receiver: int, msg: Message) -> None:
        """Link listener for TUNNEL RADIO_RX arriving at vehicle ``receiver``'s ground side."""
        if msg.payload_type != RADIO_RX:
            return
        raw = bytes(msg.payload[: msg.payload_length])
        reasm = self._reassemblers.setdefault(receiver, Reassembler())
        try:
            sender, chunk = decode_radio_rx(raw)
            whole = reasm.add(sender, chunk)
            if whole is None:
                return
            state = SharedState.from_bytes(whole)
        except (PayloadError, SharedStateError):
            self.counters.garbage += 1
            return
        if (state.index == receiver or not 0 <= state.index < self.n
                or state.counts.shape != self.shape
                or not (0 <= state.cell[0] < self.shape[0] and 0 <= state.cell[1] < self.shape[1])):
            self.counters.garbage += 1
            return
        box = self._inbox.setdefault(receiver, [])
        if any(s.index == state.index and s.step == state.step for s in box):
            self.counters.duplicates += 1
            return
        self.counters.messages_received += 1
        self.counters.bytes_received += len(whole)
        box.append(state)

    def senders_of(self, receiver: int, step: int) -> set[int]:
        return {s.index for s in self._inbox.get(receiver, []) if s.step == step}

    def take(self, receiver: int, step: int) -> tuple[list[SharedState], list[SharedState]]:
        """Snapshots for ``receiver``: (taken at ``step``, late ones from earlier steps).

        The newest snapshot per sender wins within each group; later ones stay
        in the inbox for their own step.
        """
        box = self._inbox.get(receiver, [])
        now: dict[int, SharedState] = {}
        late: dict[int, SharedState] = {}
        keep = []
        for s in box:
            if s.step == step:
                now[s.index] = s
            elif s.step < step:
                if s.index not in late or late[s.index].step < s.step:
                    late[s.index] = s
            else:
                keep.append(s)
        self._inbox[receiver] = keep
        self.counters.late += len(late)
        return list(now.values()), list(late.values())

    @property
    def dropped(self) -> int:
        return self.counters.garbage + sum(r.dropped for r in self._reassemblers.values())


@register_exchange("mesh")
class MeshExchange:
    """The swarm engine's exchange through the vehicles' radios (module docstring).

    ``post`` broadcasts each live agent's snapshot through its own vehicle;
    ``settle`` waits until every live receiver holds the step-k snapshots of
    the UAVs expected in range (from the reported cells and R), a quarter of a
    step of vehicle time at most (within 20 ms .. 1 s of wall time); ``collect``
    takes what came: late snapshots are fused, not counted.
    """

    name = "mesh"
    vehicle_radios = True
    note: str | None = None  # the vehicles' own radios: nothing to explain

    def __init__(self, cell_m: float, n: int, shape: tuple[int, int], step_s: float,
                 speed: Callable[[], float], **_context: Any) -> None:
        self.radio = MeshRadio(n, shape)
        self.cell_m, self.step_s, self.speed = cell_m, step_s, speed
        self.links: dict[int, VehicleLink] = {}
        self._expect = np.zeros((n, n), dtype=bool)
        self._alive = np.zeros(n, dtype=bool)
        self._snaps: dict[int, SharedState] = {}
        self.sent_now = 0  # bytes sent this step

    def join(self, index: int, link: VehicleLink) -> Callable[[int, Message], None]:
        """Vehicle ``index`` carries its agent's snapshots; returns its TUNNEL listener."""
        self.links[index] = link
        return self.radio.on_tunnel

    def post(self, k: int, snaps: dict[int, SharedState], cells: np.ndarray,
             alive: np.ndarray, range_m: float) -> None:
        self._snaps = dict(snaps)
        self.sent_now = sum(self.radio.broadcast(self.links[i], s) for i, s in snaps.items())
        # Who we expect to hear, from the cells and R: a bounded wait, never more.
        self._expect = comm_matrix(cells, range_m, self.cell_m, alive)
        self._alive = np.asarray(alive, dtype=bool)

    def _lacking(self, k: int) -> set[int]:
        """Senders whose step-k snapshot some live expected receiver has not got."""
        return {int(j) for i in np.flatnonzero(self._alive)
                for j in np.flatnonzero(self._expect[i]).tolist()
                if j in self._snaps and j not in self.radio.senders_of(int(i), k)}

    async def settle(self, k: int) -> None:
        """Wait (a quarter of a step of vehicle time, 20 ms .. 1 s of wall) until every
        live receiver has the step-k snapshot of each sender expected in range; every
        ``budget / REBROADCASTS`` what some expected receiver still lacks goes out again."""
        budget = min(max(0.25 * self.step_s / self.speed(), 0.02), 1.0)
        deadline = time.monotonic() + budget
        gap = budget / REBROADCASTS
        next_round = time.monotonic() + gap
        while True:
            lacking = self._lacking(k)
            now = time.monotonic()
            if not lacking or now >= deadline:
                self.radio.counters.missing += sum(
                    1 for i in np.flatnonzero(self._alive)
                    for j in np.flatnonzero(self._expect[i]).tolist()
                    if j in self._snaps and j not in self.radio.senders_of(int(i), k))
                return
            if now >= next_round:
                for j in sorted(lacking):
                    self.sent_now += self.radio.broadcast(self.links[j], self._snaps[j],
                                                          again=True)
                next_round = now + gap
            await asyncio.sleep(min(0.002, gap / 4))

    def collect(self, k: int, alive: np.ndarray) -> Delivery:
        n = len(alive)
        now: list[list[SharedState]] = [[] for _ in range(n)]
        late: list[list[SharedState]] = [[] for _ in range(n)]
        for i in range(n):
            got, old = self.radio.take(i, k)  # a dead receiver's inbox is emptied too
            if alive[i]:
                now[i], late[i] = got, old
        return Delivery(now, late)

    def step_log(self, snaps: dict[int, SharedState], fused: int) -> dict[str, Any]:
        """The exchange's line in flight.jsonl for one step."""
        return {"bytes_sent": self.sent_now,
                "bytes_per_message": round(self.radio.counters.bytes_per_message, 1)}

    def totals(self) -> dict[str, Any]:
        """The exchange's counters for the report."""
        c = self.radio.counters
        return {"radio_bytes_per_message": round(c.bytes_per_message, 1),
                "radio_late": c.late, "radio_garbage": self.radio.dropped,
                # What a lossy link cost the map exchange (module docstring).
                "radio_rebroadcasts": c.rebroadcasts, "radio_duplicates": c.duplicates,
                "radio_missing": c.missing}


MODES = tuple(EXCHANGES)  # every registered exchange, local and mesh
