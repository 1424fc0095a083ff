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
R(k·step_s), exactly as ``simulate`` does (Eq. 26-27, :mod:`mavsearch.core.comm`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mavsearch.core.agent import SharedState, SharedStateError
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

MODES = ("mesh", "local")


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
