"""Mission upload client (MAVLink mission protocol) and MISSION_SET_CURRENT.

Upload: MISSION_COUNT -> the vehicle asks for each item -> MISSION_ITEM_INT
-> ... -> MISSION_ACK.  :class:`Upload` is the protocol without I/O; the
driver :func:`upload_mission` feeds it from the link's receive path, so each
item request is answered the moment it is read (PX4 gives up after 5 s of
its own time, 50 ms of wall time at 100x).  The rules (MAVLink mission
protocol; what PX4 and ArduPilot do, docs/architecture.md "Real autopilots"):

- every request is answered with MISSION_ITEM_INT, the legacy MISSION_REQUEST
  too (a freshly booted PX4 asks that way and takes frames 5/6 only in int
  mode; ArduPilot warns on a legacy MISSION_ITEM); a repeated request is
  answered again (our item was lost);
- only requests and ACKs addressed to us (target system and component) for
  the mission list count: another ground station's transfer is never answered;
- the vehicle drives the transfer and re-requests by itself, so after a
  silence of ``timeout_s`` we re-send MISSION_COUNT; in vehicle time
  (``vehicle_s``, the search's uploads) shorter silences are nudged first:
  MISSION_COUNT again while nothing was asked yet, else the item asked for last
  and the one after it (a vehicle that got the first ignores the copy and takes
  the next, which it expects; after the last item it repeats its lost
  MISSION_ACK, as PX4 and our emulator do);
- MISSION_ACK: ACCEPTED ends it once every item went out (an earlier one is
  a stale ACK of a previous upload); INVALID_SEQUENCE (an item it did not ask
  for) means keep waiting; OPERATION_CANCELLED restarts the upload, and so does
  MAV_MISSION_ERROR when no request follows it within a round trip: it is what
  PX4 and ArduPilot answer to an item outside a transfer, i.e. after the
  vehicle gave up on its own clock (PX4 says only "Operation timeout", no ACK)
  or while it was busy, but on a slow link also a stale answer to an item of
  ours that arrived after the last transfer ended; any other result is final
  (:class:`MissionRejected`, naming it);
- each first request is answered with its item and the next one (the vehicle
  takes the item it expects next, asked or not: a round trip saved per item);
  the link's round-trip time (:class:`~mavsearch.fly.link.RoundTrip`, measured
  on these requests) bounds the nudges from below, so that half a second of
  latency each way does not turn them into a storm of repeated counts, each
  restarting the transfer.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

from mavsearch.fly.handshake import Expectations, HandshakeTimeout, addressed_to, request
from mavsearch.fly.link import AUTOPILOT_COMPID, REPEAT_FLOOR_S, Message, VehicleLink, mavlink

MISSION_TYPE = mavlink.MAV_MISSION_TYPE_MISSION
FRAME_REL_ALT = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
FRAME_AMSL = mavlink.MAV_FRAME_GLOBAL_INT  # 5
FRAME_MISSION = mavlink.MAV_FRAME_MISSION  # 2, for DO_ items
# A vehicle in a transfer re-requests the item it waits for within this much of its
# time (PX4 0.25 s, our emulator the same; ArduPilot about 1 s, but it ends a timed-out
# transfer with OPERATION_CANCELLED, so it is never waited for).
RE_REQUEST_S = 0.3


class MissionRejected(RuntimeError):
    """The vehicle answered the upload with an error MISSION_ACK."""


@dataclass(frozen=True)
class MissionItem:
    """One mission item, in MISSION_ITEM_INT terms (lat/lon in degrees here)."""

    command: int
    frame: int = FRAME_REL_ALT
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    lat: float = 0.0
    lon: float = 0.0
    alt: float = 0.0
    autocontinue: int = 1

    @property
    def is_nav(self) -> bool:
        """A NAV_ item (it has a place; DO_ items run on the way)."""
        return self.command < mavlink.MAV_CMD_NAV_LAST


def waypoint(lat: float, lon: float, alt_m: float, acceptance_m: float = 0.0, *,
             yaw: float = 0.0) -> MissionItem:
    """NAV_WAYPOINT (16): pass through (hold 0 s), acceptance radius in param2;
    param4 yaw (NaN = unchanged, for autopilots that read it so)."""
    return MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, FRAME_REL_ALT, 0.0, acceptance_m, 0.0,
                       yaw, lat, lon, alt_m)


def home_item(lat: float, lon: float, alt_amsl_m: float) -> MissionItem:
    """Item 0 for an autopilot that keeps home there (ArduPilot): as QGC WPL's line 0."""
    return MissionItem(mavlink.MAV_CMD_NAV_WAYPOINT, FRAME_AMSL, lat=lat, lon=lon,
                       alt=alt_amsl_m)


def loiter_unlimited(lat: float, lon: float, alt_m: float, radius_m: float = 0.0) -> MissionItem:
    """NAV_LOITER_UNLIM (17): the end of every mission of ours, so that none runs out
    into the autopilot's mission-end behaviour (ArduPlane: RTL; ArduCopter: stop)."""
    return MissionItem(mavlink.MAV_CMD_NAV_LOITER_UNLIM, FRAME_REL_ALT, 0.0, 0.0, radius_m,
                       0.0, lat, lon, alt_m)


def takeoff_item(lat: float, lon: float, alt_m: float, pitch_deg: float = 15.0) -> MissionItem:
    """NAV_TAKEOFF (22) as a mission item: param1 minimum pitch (planes), altitude
    above home (ArduPlane takes off this way in AUTO)."""
    return MissionItem(mavlink.MAV_CMD_NAV_TAKEOFF, FRAME_REL_ALT, pitch_deg, 0.0, 0.0, 0.0,
                       lat, lon, alt_m)


def change_speed(speed_mps: float, speed_type: int = 1) -> MissionItem:
    """DO_CHANGE_SPEED (178): speed type (0 air, 1 ground), speed, throttle -1 = unchanged."""
    return MissionItem(mavlink.MAV_CMD_DO_CHANGE_SPEED, FRAME_MISSION, float(speed_type),
                       speed_mps, -1.0, 0.0)


@dataclass
class UploadResult:
    items: int
    attempts: int  # whole-upload attempts (1 = first time right)
    resent: int  # counts sent again after a silence, items sent again on a repeated request


def result_name(code: int) -> str:
    entry = mavlink.enums["MAV_MISSION_RESULT"].get(code)
    return entry.name if entry is not None else str(code)


ACCEPTED, RESTART, REJECTED = "accepted", "restart", "rejected"


@dataclass
class Upload:
    """One upload's protocol state, without I/O: :meth:`handle` takes a message from
    the vehicle and returns what to send back at once (see the module docstring)."""

    items: Sequence[MissionItem]
    target: tuple[int, int]  # the vehicle (system, component)
    me: tuple[int, int]  # us (system, component)
    served: set[int] = field(default_factory=set)
    repeated: int = 0  # requests for an item already sent
    outcome: str | None = None  # ACCEPTED, RESTART or REJECTED
    why: str = ""  # the MAV_MISSION_RESULT name of a rejection
    heard: int = 0  # messages that were part of this transfer (progress)
    last_seq: int | None = None  # the item asked for last
    pushed: set[int] = field(default_factory=set)  # items sent unasked (ahead, nudges)
    error: bool = False  # a MAV_MISSION_ERROR not followed by a request yet
    first_request: int | None = None  # the seq of the message handled last, if asked first

    def nudge(self) -> list[Message]:
        """What to send again after a short silence (see the module docstring): the
        count while nothing was asked, else the item asked for last and the one after
        it (a vehicle whose request for it was lost takes it: PX4 and our emulator
        accept the item they expect next, asked or not)."""
        if self.last_seq is None:
            return [self.count()]
        out = [self.item_message(self.last_seq)]
        nxt = self.last_seq + 1
        if nxt < len(self.items):
            self.pushed.add(nxt)
            out.append(self.item_message(nxt))
        return out

    def count(self) -> Message:
        return mavlink.MAVLink_mission_count_message(*self.target, len(self.items), MISSION_TYPE)

    def _ours(self, msg: Message) -> bool:
        if getattr(msg, "mission_type", MISSION_TYPE) != MISSION_TYPE:
            return False
        return addressed_to(msg, self.me)

    def handle(self, msg: Message) -> list[Message]:
        """What to send at once for ``msg``: a request is answered with its item and,
        the first time, the next item too (it is what the vehicle asks for next: a
        round trip saved per item, which matters when a round trip is a good part of
        a step).  (Sending the whole rest at once was tried under half a second of
        jittered latency: reordered, most copies were ignored and uploads took
        longer, docs/reliability.md.)"""
        kind = msg.get_type()
        self.first_request = None
        if kind not in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return []
        if self.outcome is not None or not self._ours(msg):
            return []
        if kind == "MISSION_ACK":
            return self._ack(int(msg.type))
        seq = int(msg.seq)
        if not 0 <= seq < len(self.items):
            return []  # a request for an item we never announced
        self.heard += 1
        self.error = False  # the vehicle is in our transfer: any error was stale
        first = seq not in self.served
        if first:
            self.first_request = seq
        else:
            self.repeated += 1
        self.served.add(seq)
        self.last_seq = seq
        out = [self.item_message(seq)]
        if first and seq + 1 < len(self.items):  # and the one after it
            self.pushed.add(seq + 1)
            out.append(self.item_message(seq + 1))
        return out

    def _ack(self, result: int) -> list[Message]:
        if result == mavlink.MAV_MISSION_ACCEPTED:
            if len(self.served | self.pushed) == len(self.items):
                self.outcome = ACCEPTED
            # else: the late ACK of a previous upload, not ours
        elif result == mavlink.MAV_MISSION_INVALID_SEQUENCE:
            self.heard += 1  # an item it did not ask for (a duplicate): it asks again
        elif result == mavlink.MAV_MISSION_ERROR:
            # No transfer on the vehicle, or a stale answer to an item of ours that
            # arrived after an earlier transfer ended (a slow link): the driver
            # restarts only if no request follows within a round trip.
            self.error = True
        elif result == mavlink.MAV_MISSION_OPERATION_CANCELLED:
            self.outcome, self.why = RESTART, result_name(result)
        else:
            self.outcome, self.why = REJECTED, result_name(result)
        return []

    def item_message(self, seq: int) -> Message:
        item = self.items[seq]
        return mavlink.MAVLink_mission_item_int_message(
            *self.target, seq, item.frame, item.command, 0, item.autocontinue,
            item.param1, item.param2, item.param3, item.param4,
            round(item.lat * 1e7), round(item.lon * 1e7), item.alt, MISSION_TYPE)


async def _wait(event: asyncio.Event, timeout_s: float) -> None:
    """Wait for ``event`` or ``timeout_s``.  Not asyncio.wait_for: on Python 3.11 a
    cancellation that meets its timeout comes out as TimeoutError, and a cancelled
    upload must end, not retry."""
    waiter = asyncio.ensure_future(event.wait())
    try:
        await asyncio.wait({waiter}, timeout=timeout_s)
    finally:
        waiter.cancel()


async def upload_mission(
    link: VehicleLink,
    items: Sequence[MissionItem],
    *,
    timeout_s: float = 1.5,
    retries: int = 4,
    upload_retries: int = 8,
    vehicle_s: float | None = None,
    nudge_s: float = 0.1,
) -> UploadResult:
    """Upload ``items`` (seq 0 first, as given); returns once ACCEPTED.

    ``timeout_s`` (wall) is the silence after which MISSION_COUNT goes again:
    longer than a vehicle's own re-request interval at 1x (PX4 0.25 s,
    ArduPilot about 1 s), so we never cut into a transfer the vehicle is still
    driving; ``retries`` such silences in a row, or ``upload_retries``
    cancellations (a vehicle starved of CPU at a high speed-up times out on
    its own clock: each restart is cheap), fail it with :class:`HandshakeTimeout`.
    With ``vehicle_s`` the silence is that much of the vehicle's time instead
    (``link.wall_for``: a wall floor against scheduling noise), and every
    ``nudge_s`` of its time in silence the transfer is nudged (:meth:`Upload.nudge`):
    on a lossy link a lost item or final ACK costs a tenth of a second, not a
    whole restart.
    """
    target = (link.sysid or 0, AUTOPILOT_COMPID)
    me = (link.mav.srcSystem, link.mav.srcComponent)
    resent = 0
    wake = asyncio.Event()
    up = Upload(items, target, me)
    # When each thing that prompts a request (-1: MISSION_COUNT, s: item s) went out
    # first, and how often: a request prompted by one sent once is a round-trip sample
    # (Karn's rule: a repeat makes the sample ambiguous).
    sent: dict[int, tuple[float, int]] = {}

    def send(msg: Message) -> None:
        key = -1 if msg.get_type() == "MISSION_COUNT" else int(msg.seq)
        first, times = sent.get(key, (time.monotonic(), 0))
        sent[key] = (first, times + 1)
        link.send(msg)

    def on_message(msg: Message) -> None:
        heard, outcome = up.heard, up.outcome
        for reply in up.handle(msg):
            send(reply)  # at once, from the receive path
        if up.first_request is not None:
            prompt = sent.get(up.first_request - 1)
            if prompt is not None and prompt[1] == 1:
                link.round_trip.sample(time.monotonic() - prompt[0])
        if up.heard != heard or up.outcome != outcome:
            wake.set()

    link.listeners.append(on_message)
    try:
        for attempt in range(1, upload_retries + 2):
            up = Upload(items, target, me)
            sent.clear()
            send(up.count())
            silences, quiet = 0, 0.0
            while up.outcome is None:
                patience = timeout_s if vehicle_s is None else link.wall_for(vehicle_s)
                # A nudge never comes before a reply could: on a slow link (half a
                # second each way) repeated counts would restart the transfer again
                # and again, and repeated items only load it.
                patience = max(patience, 2.0 * link.round_trip.timeout())
                short = patience if vehicle_s is None else \
                    min(max(link.wall_for(nudge_s, REPEAT_FLOOR_S),
                            link.round_trip.timeout()), patience)
                wake.clear()
                heard = up.heard
                began = time.monotonic()
                await _wait(wake, short)
                if up.outcome is not None or up.heard != heard:
                    silences, quiet = 0, 0.0
                    continue
                quiet += time.monotonic() - began
                # A vehicle busy with our previous try (PX4: "Busy") asks on by itself;
                # one that answered MAV_MISSION_ERROR and then asked nothing for a round
                # trip (and its own re-request time) has no transfer: start again.
                error_wait = max(RE_REQUEST_S if vehicle_s is None
                                 else link.wall_for(RE_REQUEST_S, REPEAT_FLOOR_S),
                                 link.round_trip.timeout())
                if up.error and quiet >= error_wait:
                    up.outcome, up.why = RESTART, result_name(mavlink.MAV_MISSION_ERROR)
                    break
                if quiet < patience:
                    for msg in up.nudge():
                        resent += 1
                        send(msg)
                    continue
                quiet = 0.0
                silences += 1
                if silences > retries:
                    raise HandshakeTimeout(
                        f"mission upload: no answer to MISSION_COUNT ({len(items)} items) "
                        f"after {retries + 1} tries")
                resent += 1
                send(up.count())  # the vehicle re-requests items by itself
            resent += up.repeated
            if up.outcome == ACCEPTED:
                return UploadResult(len(items), attempt, resent)
            if up.outcome == REJECTED:
                raise MissionRejected(f"the vehicle refused the mission: MISSION_ACK {up.why}")
        raise HandshakeTimeout(
            f"mission upload: ended by the vehicle {upload_retries + 1} times "
            f"(last: MISSION_ACK {up.why})")
    finally:
        link.listeners.remove(on_message)


async def set_current(
    link: VehicleLink,
    expectations: Expectations,
    seq: int,
    *,
    upto: int | None = None,
    timeout_s: float = 0.4,
    retries: int = 4,
    vehicle_s: float | None = None,
) -> Message:
    """MISSION_SET_CURRENT, confirmed by a MISSION_CURRENT naming ``seq`` (or any item up
    to ``upto``: PX4 runs DO items at once and reports the next one); returns it.
    With ``vehicle_s`` each try waits that much of the vehicle's time (and at least
    the link's wall floor) instead of ``timeout_s`` wall seconds."""
    target = link.sysid or 0
    last = seq if upto is None else max(seq, upto)
    return await request(
        expectations,
        lambda _n: link.send(link.mav.mission_set_current_encode(target, AUTOPILOT_COMPID, seq)),
        "MISSION_CURRENT",
        predicate=lambda m: seq <= m.seq <= last,
        timeout_s=timeout_s if vehicle_s is None else link.wall_for(vehicle_s, REPEAT_FLOOR_S),
        retries=retries,
    )


def first_nav(items: Sequence[MissionItem], start: int) -> int:
    """The index of the first NAV item at or after ``start`` (where a vehicle set to
    ``start`` reports itself once it has run the DO items before it)."""
    for i in range(start, len(items)):
        if items[i].is_nav:
            return i
    return start

