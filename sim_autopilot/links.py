"""One vehicle's MAVLink link to its ground side: parse, pack, sign, faults, counters.

Sans-IO: the fleet hands every UDP datagram from the ground side to
:meth:`Link.receive` and sends what :meth:`Link.send` returns.  Faults act on
the real datagrams, per direction (``up`` = vehicle -> ground, ``down`` =
ground -> vehicle):

- loss: a datagram is dropped with probability ``loss``;
- latency + jitter: a datagram is delivered ``latency_s + U(-jitter_s,
  jitter_s)`` (never negative) of vehicle time later, so jitter reorders;
- corruption: one byte of the frame's payload/CRC is flipped, so the CRC fails
  on the receiving side (garbage there, never a crash);
- duplication: a datagram is delivered twice with probability ``duplicate``
  (the copy with its own latency draw, so with jitter it may come first);
- cut windows ``[start, end)`` of vehicle time drop everything.

Faults come from a base setting (runtime control) plus time windows
(the scenario's schedule), both evaluated at the datagram's vehicle time, so a
window acts exactly from its start to its end whatever the tick rate.  Each
link draws from its own seeded RNGs (one per direction), so a run is
reproducible and traffic in one direction does not change the other's luck.

Ground stations: every peer that sent an authentic message (signed with the
key, when there is one) within the last :data:`PEER_TIMEOUT_S` of vehicle or
wall time is served (:meth:`Link.destinations`), as a MAVLink router or
ArduPilot's several GCS links do, so a second ground station on the same port
(MAVProxy beside the planner) does not steal the first one's telemetry.  The
one heard last is always served, however long ago.  At most
:data:`MAX_PEERS` are kept (the least recently heard goes first), so
datagrams from many addresses cannot multiply the downlink without bound.

Signing (pymavlink's MAVLink 2 signing; policy in ``docs/protocol.md``): with a
key, messages that change the vehicle must be signed with it and fresh
(pymavlink's per-stream timestamp checks); the others may come unsigned.
Outgoing messages are signed.  What is rejected is dropped and counted by
reason.  Signing timestamps are the only use of the wall clock here: the
MAVLink spec defines them as real time (10 us units since 2015-01-01), and
both sides judge a new stream by comparing it with their own timestamp, so
they must track real time whatever ``--speed`` does to vehicle time (a fast
vehicle clock would make every client that connects later look "stale").
They never affect what the simulation does.
"""

from __future__ import annotations

import heapq
import random
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2
from pymavlink.dialects.v20.common import MAVLink_message

from mavsearch.signing import signature_matches
from sim_autopilot import wire

DIRECTIONS = ("up", "down")

#: Messages that change the vehicle: with a signing key they must be signed.
PROTECTED_MSG_IDS: frozenset[int] = frozenset(
    {
        mavlink2.MAVLINK_MSG_ID_COMMAND_LONG,
        mavlink2.MAVLINK_MSG_ID_COMMAND_INT,
        mavlink2.MAVLINK_MSG_ID_MISSION_COUNT,
        mavlink2.MAVLINK_MSG_ID_MISSION_ITEM,
        mavlink2.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        mavlink2.MAVLINK_MSG_ID_MISSION_WRITE_PARTIAL_LIST,
        mavlink2.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        mavlink2.MAVLINK_MSG_ID_MISSION_SET_CURRENT,
        mavlink2.MAVLINK_MSG_ID_PARAM_SET,
        mavlink2.MAVLINK_MSG_ID_PARAM_EXT_SET,
        mavlink2.MAVLINK_MSG_ID_SET_MODE,
        mavlink2.MAVLINK_MSG_ID_SET_HOME_POSITION,
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT,
        mavlink2.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        mavlink2.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
        mavlink2.MAVLINK_MSG_ID_MANUAL_CONTROL,
        mavlink2.MAVLINK_MSG_ID_RC_CHANNELS_OVERRIDE,
        mavlink2.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL,
        mavlink2.MAVLINK_MSG_ID_SETUP_SIGNING,
        mavlink2.MAVLINK_MSG_ID_TUNNEL,  # radio payloads (the only TUNNEL the ground sends)
    }
)

#: A ground station silent this long (vehicle time, and as long of wall time: a
#: GCS heartbeats at 1 Hz of wall time, the planner at 1 Hz of vehicle time) is no
#: longer sent to, unless it was the last one heard.
PEER_TIMEOUT_S = 5.0
MAX_PEERS = 8

_SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01T00:00:00Z, MAVLink signing epoch
Address = tuple[str, int]  # (host, port) of a UDP peer
_V2_HEADER = 10
_SIGNATURE_LEN = 13


@dataclass
class Window:
    """A scheduled fault on one direction, active for vehicle time in [start_s, end_s)."""

    start_s: float
    end_s: float | None = None
    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    corrupt: float = 0.0
    cut: bool = False
    duplicate: float = 0.0
    tag: str = ""  # who installed it ("schedule", "control"), so it can be removed

    def active(self, now: float) -> bool:
        return self.start_s <= now and (self.end_s is None or now < self.end_s)


@dataclass(frozen=True)
class Effective:
    """The faults acting on one direction at one instant."""

    cut: bool
    loss: float
    latency_s: float
    jitter_s: float
    corrupt: float
    duplicate: float = 0.0


@dataclass
class DirectionFaults:
    """Faults of one direction: a runtime base setting plus scheduled windows."""

    loss: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0
    corrupt: float = 0.0
    duplicate: float = 0.0
    windows: list[Window] = field(default_factory=list)

    def at(self, now: float) -> Effective:
        # Independent drop causes combine as 1 - prod(1 - p); latencies add.
        keep_loss, keep_corrupt = 1.0 - self.loss, 1.0 - self.corrupt
        single = 1.0 - self.duplicate
        latency, jitter, cut = self.latency_s, self.jitter_s, False
        for w in self.windows:
            if w.active(now):
                cut = cut or w.cut
                keep_loss *= 1.0 - w.loss
                keep_corrupt *= 1.0 - w.corrupt
                single *= 1.0 - w.duplicate
                latency += w.latency_s
                jitter += w.jitter_s
        return Effective(cut, 1.0 - keep_loss, latency, jitter, 1.0 - keep_corrupt,
                         1.0 - single)

    def reset(self) -> None:
        self.loss = self.latency_s = self.jitter_s = self.corrupt = self.duplicate = 0.0
        self.windows.clear()


@dataclass
class LinkFaults:
    """Runtime-settable faults of a link, per direction."""

    up: DirectionFaults = field(default_factory=DirectionFaults)
    down: DirectionFaults = field(default_factory=DirectionFaults)

    def directions(self, direction: str) -> list[DirectionFaults]:
        """``"up"``, ``"down"`` or ``"both"`` -> the direction settings it names."""
        if direction == "both":
            return [self.up, self.down]
        if direction in DIRECTIONS:
            return [getattr(self, direction)]
        raise ValueError(f"direction must be up, down or both, got {direction!r}")

    def set(self, direction: str = "both", **values: float) -> None:
        """Set base values (``loss``, ``latency_s``, ``jitter_s``, ``corrupt``, ``duplicate``)."""
        for key, value in values.items():
            if key not in ("loss", "latency_s", "jitter_s", "corrupt", "duplicate"):
                raise ValueError(f"unknown fault setting {key!r}")
            if value < 0 or (key in ("loss", "corrupt", "duplicate") and value > 1):
                raise ValueError(f"{key} out of range: {value!r}")
            for d in self.directions(direction):
                setattr(d, key, float(value))

    def add_window(self, window: Window, direction: str = "both") -> None:
        for d in self.directions(direction):
            d.windows.append(Window(**asdict(window)))

    def cut(self, start_s: float, end_s: float | None, direction: str = "both") -> None:
        self.add_window(Window(start_s, end_s, cut=True), direction)

    def clear(self) -> None:
        self.up.reset()
        self.down.reset()

    def remove_windows(self, tag: str) -> None:
        for d in (self.up, self.down):
            d.windows[:] = [w for w in d.windows if w.tag != tag]


@dataclass
class LinkCounters:
    """What a link did. Datagram counts unless named ``*_messages``."""

    rx_datagrams: int = 0  # from the ground side, before faults
    rx_bytes: int = 0
    delivered_messages: int = 0  # parsed, admitted, handed to the vehicle
    tx_messages: int = 0  # packed by the vehicle
    tx_datagrams: int = 0  # handed to the socket (after faults)
    dropped_loss_up: int = 0
    dropped_loss_down: int = 0
    dropped_cut_up: int = 0
    dropped_cut_down: int = 0
    corrupted_up: int = 0  # sent on with a flipped byte
    corrupted_down: int = 0  # then counted again below as garbage
    delayed_up: int = 0
    delayed_down: int = 0
    duplicated_up: int = 0  # delivered twice
    duplicated_down: int = 0
    garbage: int = 0  # bytes that do not parse: bad CRC, bad prefix, truncated
    unsigned: int = 0  # a protected message without signature
    bad_signature: int = 0  # signed, but not with our key
    stale: int = 0  # right key, timestamp replayed or too old
    unknown: int = 0  # a well-formed message our dialect does not know
    other_target: int = 0  # addressed to another system (the vehicle ignores it)
    dropped_dead: int = 0  # datagrams either way after the vehicle died

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class Link:
    """One vehicle's link to its ground side (see the module docstring)."""

    def __init__(
        self,
        sysid: int,
        compid: int = 1,
        *,
        signing_key: bytes | None = None,
        seed: int = 0,
        signing_clock: Callable[[], float] = time.time,
        wall_clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.faults = LinkFaults()
        self.counters = LinkCounters()
        self.mav = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        # Garbage must become a counted bad-data object, never an exception.
        self.mav.robust_parsing = True
        self._rng = {
            "up": random.Random(f"{seed}/{sysid}/up"),
            "down": random.Random(f"{seed}/{sysid}/down"),
        }
        self._inbound: list[tuple[float, int, bytes, Address | None]] = []  # delayed, from ground
        # Where the ground side is: the sources of datagrams that carried an
        # authentic message (signed with the key, when there is one), so that
        # garbage or an unsigned stranger cannot steer the downlink anywhere; each
        # with the vehicle and wall time it was last heard, least recent first.
        self.peers: dict[Address, tuple[float, float]] = {}
        self._destinations: tuple[float, float, list[Address]] | None = None  # now, wall, them
        self._wall_clock = wall_clock
        self._inbound_seq = 0
        self._reject_reason: str | None = None
        self.closed = False
        self.signing_key = signing_key
        if signing_key is not None:
            if len(signing_key) != 32:
                raise ValueError(f"a MAVLink signing key is 32 bytes, got {len(signing_key)}")
            self._signing_clock = signing_clock
            signing = self.mav.signing
            signing.secret_key = signing_key
            signing.sign_outgoing = True
            signing.link_id = 0
            signing.timestamp = self._signing_ticks()
            signing.allow_unsigned_callback = self._allow_unsigned
            original = self.mav.check_signature

            def check_signature(msgbuf: bytearray, src_system: int, src_component: int) -> bool:
                # pymavlink records a stream's timestamp before it checks the
                # signature, so one forged frame with a huge timestamp would
                # lock out the real sender; verify the HMAC first.
                if not signature_matches(signing_key, msgbuf):
                    self._reject_reason = "bad_signature"
                    return False
                if not original(msgbuf, src_system, src_component):
                    self._reject_reason = "stale"
                    return False
                return True

            self.mav.check_signature = check_signature  # type: ignore[method-assign]

    @property
    def peer(self) -> Address | None:
        """The ground station heard last (None before any)."""
        return next(reversed(self.peers), None)

    def heard_from(self, source: Address, now: float) -> None:
        """``source`` sent an authentic message at vehicle time ``now``."""
        self.peers.pop(source, None)
        self.peers[source] = (now, self._wall_clock())
        while len(self.peers) > MAX_PEERS:
            del self.peers[next(iter(self.peers))]
        self._destinations = None

    def destinations(self, now: float) -> list[Address]:
        """The ground stations to send to at vehicle time ``now`` (module docstring);
        worked out once per vehicle time (a tick sends many datagrams at one ``now``)
        while the wall clock moved less than a second (timeouts are 5 s of either)."""
        wall = self._wall_clock()
        cached = self._destinations
        if cached is not None and cached[0] == now and 0.0 <= wall - cached[1] < 1.0:
            return cached[2]
        last = self.peer
        stale = [a for a, (t, w) in self.peers.items() if a != last
                 and not (0.0 <= now - t < PEER_TIMEOUT_S or wall - w < PEER_TIMEOUT_S)]
        for address in stale:
            del self.peers[address]
        out = list(self.peers)
        self._destinations = (now, wall, out)
        return out

    def close(self) -> None:
        """The vehicle died: nothing passes either way from now on, for good."""
        self.closed = True
        self._inbound.clear()

    # ------------------------------------------------------------------ inbound

    def receive(
        self, data: bytes, now: float, source: Address | None = None
    ) -> list[MAVLink_message]:
        """One datagram from the ground side -> the messages the vehicle should handle.

        ``source`` (the datagram's address) is served from now on (:attr:`peers`)
        once the datagram is parsed and holds an authentic message."""
        self.counters.rx_datagrams += 1
        self.counters.rx_bytes += len(data)
        if self.closed:
            self.counters.dropped_dead += 1
            return []
        passed, delay = self._through_faults("down", data, now)
        if passed is None:
            return []
        data = passed
        copy = self._duplicate("down", now)
        if copy is not None:  # a second delivery, due after its own latency draw
            heapq.heappush(self._inbound, (now + copy, self._inbound_seq, bytes(data), source))
            self._inbound_seq += 1
        if delay > 0:
            heapq.heappush(self._inbound, (now + delay, self._inbound_seq, bytes(data), source))
            self._inbound_seq += 1
            return self.poll(now)
        return self.poll(now) + self._parse(data, now, source)

    def poll(self, now: float) -> list[MAVLink_message]:
        """Messages from datagrams that inbound latency held back and that are now due.

        The fleet calls this on every tick (``receive`` calls it too).
        """
        out: list[MAVLink_message] = []
        while self._inbound and self._inbound[0][0] <= now:
            _, _, data, source = heapq.heappop(self._inbound)
            out.extend(self._parse(data, now, source))
        return out

    def next_inbound_due(self) -> float | None:
        return self._inbound[0][0] if self._inbound else None

    def _signing_ticks(self) -> int:
        return int((self._signing_clock() - _SIGNING_EPOCH_UNIX) * 100_000)

    def _catch_up_signing(self) -> None:
        # Timestamps must keep up with real time (MAVLink signing spec): ours
        # stamp what we send, and a new stream is judged fresh against them.
        signing = self.mav.signing
        signing.timestamp = max(signing.timestamp, self._signing_ticks())

    def _parse(self, data: bytes, now: float,
               source: Address | None = None) -> list[MAVLink_message]:
        mav = self.mav
        if self.signing_key is not None:
            self._catch_up_signing()
        # A UDP datagram holds whole frames: never let a truncated frame of
        # one datagram swallow the start of the next.
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink2.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False
        out: list[MAVLink_message] = []
        try:
            parsed = mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises a few odd errors on odd bytes
            self.counters.garbage += 1
            return out
        for msg in parsed:
            if isinstance(msg, mavlink2.MAVLink_bad_data):
                reason = str(getattr(msg, "reason", ""))
                if reason == "Invalid signature":
                    self._count_reject()
                else:
                    self.counters.garbage += 1
            elif isinstance(msg, mavlink2.MAVLink_unknown):
                self.counters.unknown += 1
            else:
                out.append(msg)
            self._reject_reason = None
        if mav.buf_len() > 0:  # a truncated frame at the end of the datagram
            self.counters.garbage += 1
        self.counters.delivered_messages += len(out)
        self.counters.other_target += sum(
            getattr(m, "target_system", 0) not in (0, self.sysid) for m in out)
        if source is not None and out and (
            self.signing_key is None or any(m.get_signed() for m in out)
        ):
            self.heard_from(source, now)
        return out

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        if msg_id in PROTECTED_MSG_IDS:
            if self._reject_reason is None:
                self._reject_reason = "unsigned"
            return False
        # Not protected: admitted even when its signature failed (pymavlink's
        # semantics), so forget why the signature failed.
        self._reject_reason = None
        return True

    def _count_reject(self) -> None:
        reason = self._reject_reason or "unsigned"
        setattr(self.counters, reason, getattr(self.counters, reason) + 1)

    # ----------------------------------------------------------------- outbound

    def pack(self, msg: MAVLink_message) -> bytes:
        """Pack one message as this vehicle (own sequence number, signed with a key);
        the bytes pymavlink's ``msg.pack`` gives, from precompiled structs (wire.py)."""
        mt = wire.message_type(type(msg))
        return self.frame(mt.pack_message(msg), mt)

    def pack_out(self, out: wire.Outgoing) -> bytes:
        """Pack a message object, or a (type, fields) pair without making the object."""
        if type(out) is tuple:
            mt, fields = out
            return self.frame(mt.pack_fields(*fields), mt)
        return self.pack(out)  # type: ignore[arg-type]

    def frame(self, payload: bytes, mt: wire.MessageType) -> bytes:
        """Frame a payload as this vehicle's next message (sequence number, signature)."""
        mav = self.mav
        seq = mav.seq
        mav.seq = (seq + 1) % 256
        self.counters.tx_messages += 1
        if self.signing_key is None:
            return wire.frame(payload, mt, seq, self.sysid, self.compid)
        self._catch_up_signing()
        signing = mav.signing
        ts = signing.timestamp
        signing.timestamp = ts + 1  # one timestamp per signed frame, as pymavlink counts
        return wire.frame(payload, mt, seq, self.sysid, self.compid, self.signing_key,
                          signing.link_id, ts)

    def send(self, msg: wire.Outgoing, now: float) -> list[tuple[float, bytes]]:
        """Pack ``msg`` and apply the outbound faults -> (send-at vehicle time, datagram) pairs."""
        return self.send_bytes(self.pack_out(msg), now)

    def send_bytes(self, data: bytes, now: float) -> list[tuple[float, bytes]]:
        """Apply the outbound faults to an already packed datagram."""
        if self.closed:
            self.counters.dropped_dead += 1
            return []
        up = self.faults.up
        if not (up.windows or up.loss or up.latency_s or up.jitter_s or up.corrupt
                or up.duplicate):
            # No fault can act (and none draws from the RNG): the common case, short.
            self.counters.tx_datagrams += 1
            return [(now, data)]
        passed, delay = self._through_faults("up", data, now)
        if passed is None:
            return []
        self.counters.tx_datagrams += 1
        out = [(now + delay, passed)]
        copy = self._duplicate("up", now)
        if copy is not None:
            out.append((now + copy, passed))
        return out

    def _duplicate(self, direction: str, now: float) -> float | None:
        """The delay of a second copy of a datagram that passed, or None (no copy)."""
        eff = getattr(self.faults, direction).at(now)
        rng = self._rng[direction]
        if eff.duplicate <= 0 or rng.random() >= eff.duplicate:
            return None
        _bump(self.counters, f"duplicated_{direction}")
        return _delay(eff, rng)

    def _through_faults(self, direction: str, data: bytes,
                        now: float) -> tuple[bytes | None, float]:
        """One datagram through this direction's faults, counted by what happened to it.

        Returns (None, 0) when it is cut or lost, else the datagram (corrupted
        or not) and the latency added to it.
        """
        eff = getattr(self.faults, direction).at(now)
        rng = self._rng[direction]
        c = self.counters
        if eff.cut:
            _bump(c, f"dropped_cut_{direction}")
            return None, 0.0
        if eff.loss > 0 and rng.random() < eff.loss:
            _bump(c, f"dropped_loss_{direction}")
            return None, 0.0
        if eff.corrupt > 0 and rng.random() < eff.corrupt:
            _bump(c, f"corrupted_{direction}")
            data = corrupt_datagram(data, rng)
        delay = _delay(eff, rng)
        if delay > 0:
            _bump(c, f"delayed_{direction}")
        return data, delay


def _bump(counters: LinkCounters, name: str) -> None:
    setattr(counters, name, getattr(counters, name) + 1)


def _delay(eff: Effective, rng: random.Random) -> float:
    if eff.latency_s <= 0 and eff.jitter_s <= 0:
        return 0.0
    jitter = rng.uniform(-eff.jitter_s, eff.jitter_s) if eff.jitter_s > 0 else 0.0
    return max(0.0, eff.latency_s + jitter)


def corrupt_datagram(data: bytes, rng: random.Random) -> bytes:
    """Flip one byte of the first frame's payload or CRC, so the receiver's CRC check fails.

    The header is left alone (a changed length would make a streaming parser
    swallow the next datagram) and so is a signature (its bytes are outside
    the CRC).  A CRC-16 detects every single-byte change, so the frame is
    always rejected.  Bytes that are not a MAVLink 2 frame get any byte flipped.
    """
    buf = bytearray(data)
    if not buf:
        return bytes(buf)
    if buf[0] == mavlink2.PROTOCOL_MARKER_V2 and len(buf) >= _V2_HEADER + 2:
        end = min(len(buf), _V2_HEADER + buf[1] + 2)
        index = rng.randrange(_V2_HEADER, end)
    elif buf[0] == mavlink2.PROTOCOL_MARKER_V1 and len(buf) >= 8:
        index = rng.randrange(6, min(len(buf), 6 + buf[1] + 2))
    else:
        index = rng.randrange(len(buf))
    buf[index] ^= rng.randrange(1, 256)
    return bytes(buf)
