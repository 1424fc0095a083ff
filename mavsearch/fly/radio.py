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
from mavsearch.fly.link import AUTOPILOT_COMPID, Message, VehicleLink
from mavsearch.protocol import (
    RADIO_RX,
    RADIO_TX,
    TUNNEL_PAYLOAD_MAX,
    PayloadError,
    Reassembler,
    chunk_message,
    decode_radio_rx,
)
from mavsearch.swarm.exchange import EXCHANGES, Delivery, register_exchange


def tunnel_message(link: VehicleLink, payload_type: int, payload: bytes) -> Message:
    data = list(payload[:TUNNEL_PAYLOAD_MAX]) + [0] * (TUNNEL_PAYLOAD_MAX - len(payload))
    return link.mav.tunnel_encode(link.sysid or 0, AUTOPILOT_COMPID, payload_type,
                                  min(len(payload), TUNNEL_PAYLOAD_MAX), data)


@dataclass
class RadioCounters:
    messages_sent: int = 0  # snapshots broadcast
    bytes_sent: int = 0  # TUNNEL payload bytes, chunk headers included
    messages_received: int = 0  # whole snapshots put back together
    bytes_received: int = 0
    late: int = 0  # arrived after their step was decided: fused one step late
    garbage: int = 0  # chunks or snapshots that did not decode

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

    def broadcast(self, link: VehicleLink, state: SharedState) -> int:
        """Send ``state`` out through its own vehicle's radio; returns bytes sent."""
        data = state.to_bytes()
        sent = 0
        for chunk in chunk_message(state.step, data):
            link.send(tunnel_message(link, RADIO_TX, chunk))
            sent += len(chunk)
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
        self.counters.messages_received += 1
        self.counters.bytes_received += len(whole)
        self._inbox.setdefault(receiver, []).append(state)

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

    def __init__(self, cell_m: float, n: int, shape: tuple[int, int], step_s: float,
                 speed: Callable[[], float], **_context: Any) -> None:
        self.radio = MeshRadio(n, shape)
        self.cell_m, self.step_s, self.speed = cell_m, step_s, speed
        self.links: dict[int, VehicleLink] = {}
        self._expect = np.zeros((n, n), dtype=bool)
        self._alive = np.zeros(n, dtype=bool)
        self.sent_now = 0  # bytes sent this step

    def join(self, index: int, link: VehicleLink) -> Callable[[int, Message], None]:
        """Vehicle ``index`` carries its agent's snapshots; returns its TUNNEL listener."""
        self.links[index] = link
        return self.radio.on_tunnel

    def post(self, k: int, snaps: dict[int, SharedState], cells: np.ndarray,
             alive: np.ndarray, range_m: float) -> None:
        self.sent_now = sum(self.radio.broadcast(self.links[i], s) for i, s in snaps.items())
        # Who we expect to hear, from the cells and R: a bounded wait, never more.
        self._expect = comm_matrix(cells, range_m, self.cell_m, alive)
        self._alive = np.asarray(alive, dtype=bool)

    async def settle(self, k: int) -> None:
        budget = min(max(0.25 * self.step_s / self.speed(), 0.02), 1.0)
        deadline = time.monotonic() + budget
        live = np.flatnonzero(self._alive)
        while time.monotonic() < deadline:
            if all(set(np.flatnonzero(self._expect[i]).tolist())
                   <= self.radio.senders_of(int(i), k) for i in live):
                break
            await asyncio.sleep(0.002)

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
        return {"radio_bytes_per_message": round(self.radio.counters.bytes_per_message, 1),
                "radio_late": self.radio.counters.late, "radio_garbage": self.radio.dropped}


MODES = tuple(EXCHANGES)  # every registered exchange, local and mesh
