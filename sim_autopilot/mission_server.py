"""The MAVLink mission protocol, vehicle side (sans-IO, vehicle time).

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) per item -> MISSION_ITEM_INT
-> ... -> MISSION_ACK.  Like PX4 the vehicle drives the transfer.  It asks
with MISSION_REQUEST_INT in int mode, the legacy MISSION_REQUEST otherwise;
like PX4's ``_int_mode`` the mode follows the client (MISSION_ITEM_INT or
MISSION_REQUEST_INT switch it on, the legacy messages off) and lasts across
transfers; a client's MISSION_ACK UNSUPPORTED to a legacy request (MAVSDK's
way of asking for int) switches it on too.  ``int_mode`` is the mode at boot
(PX4: off), ``legacy_only``
pins it off (ArduPilot).  With ``int_frames_need_int_mode`` (PX4) a legacy
MISSION_ITEM in an integer frame (5, 6, 11) fails the upload with
UNSUPPORTED_FRAME and "IGN MISSION_ITEM: Invalid item".  It re-requests after
``retry_s`` without the item and gives up after ``timeout_s`` without progress
(vehicle time): ArduPilot says so with MISSION_ACK OPERATION_CANCELLED, PX4 only
with a STATUSTEXT "Operation timeout" (``cancel_ack`` false).  An item that
arrives outside a transfer is answered MAV_MISSION_ERROR (both autopilots; PX4
adds "IGN MISSION_ITEM: No transfer"), except a repeat of the last item of the
transfer just accepted (see below).  MISSION_WRITE_PARTIAL_LIST (start..end, -1 = to the end)
replaces those items of the stored mission, without restarting it.  Items out
of order and duplicates are ignored; an invalid item ends the transfer with an
error ACK and the old mission stays.  If the final ACK is lost and the client
repeats the last item, the ACK is repeated.

Download: MISSION_REQUEST_LIST -> MISSION_COUNT; MISSION_REQUEST_INT ->
MISSION_ITEM_INT, legacy MISSION_REQUEST -> MISSION_ITEM (answered whenever
asked: the download is stateless here).  Seq 0 is the first item (PX4: home
is not item 0); with ``home_item`` (ArduPilot) item 0 is home and downloads as
the vehicle's current home.  Fence and rally: lists download as empty, uploads other than
"clear" are refused with MAV_MISSION_UNSUPPORTED for that mission_type.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

MISSION = M.MAV_MISSION_TYPE_MISSION
MAX_ITEMS = 2000
MAX_ITEM_ALT_M = 100_000.0

INT_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
        M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
    }
)
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})
NAV_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_WAYPOINT,
        M.MAV_CMD_NAV_LOITER_UNLIM,
        M.MAV_CMD_NAV_LOITER_TURNS,
        M.MAV_CMD_NAV_LOITER_TIME,
        M.MAV_CMD_NAV_LOITER_TO_ALT,
        M.MAV_CMD_NAV_TAKEOFF,
        M.MAV_CMD_NAV_LAND,
    }
)
# Items that need no position.
FREE_COMMANDS = frozenset(
    {
        M.MAV_CMD_NAV_RETURN_TO_LAUNCH,
        M.MAV_CMD_DO_CHANGE_SPEED,
        M.MAV_CMD_IMAGE_START_CAPTURE,
        M.MAV_CMD_IMAGE_STOP_CAPTURE,
    }
)
SUPPORTED_COMMANDS = NAV_COMMANDS | FREE_COMMANDS


@dataclass(frozen=True)
class MissionItem:
    """One stored item; x/y are degrees * 1e7 for global frames (as MISSION_ITEM_INT)."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @property
    def lat(self) -> float:
        return self.x / 1e7

    @property
    def lon(self) -> float:
        return self.y / 1e7

    @property
    def has_position(self) -> bool:
        return self.command in NAV_COMMANDS and not (self.x == 0 and self.y == 0)

    @classmethod
    def from_message(cls, msg: M.MAVLink_message) -> MissionItem:
        if msg.get_type() == "MISSION_ITEM":  # legacy: float degrees
            x = _deg_to_int(msg.x) if msg.frame in GLOBAL_FRAMES else int(msg.x)
            y = _deg_to_int(msg.y) if msg.frame in GLOBAL_FRAMES else int(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        return cls(
            int(msg.seq),
            int(msg.frame),
            int(msg.command),
            int(msg.autocontinue),
            float(msg.param1),
            float(msg.param2),
            float(msg.param3),
            float(msg.param4),
            x,
            y,
            float(msg.z),
        )

    def to_message(self, target: tuple[int, int], current: bool,
                   legacy: bool = False) -> M.MAVLink_message:
        """MISSION_ITEM_INT, or the legacy MISSION_ITEM (float degrees) when asked for it."""
        if legacy:
            glob = self.frame in GLOBAL_FRAMES
            build: type[M.MAVLink_message] = M.MAVLink_mission_item_message
            x: float = self.x / 1e7 if glob else float(self.x)
            y: float = self.y / 1e7 if glob else float(self.y)
        else:
            build, x, y = M.MAVLink_mission_item_int_message, self.x, self.y
        return build(target[0], target[1], self.seq, self.frame, self.command, int(current),
                     self.autocontinue, self.param1, self.param2, self.param3, self.param4,
                     x, y, self.z, MISSION)


def _statustext(severity: int, text: str) -> M.MAVLink_message:
    return M.MAVLink_statustext_message(severity, text.encode()[:50])


def _deg_to_int(v: float) -> int:
    return round(v * 1e7) if math.isfinite(v) else 0


def validate(item: MissionItem) -> int:
    """MAV_MISSION_ACCEPTED or the MAV_MISSION_RESULT naming what is wrong (PX4's checks)."""
    if item.command not in SUPPORTED_COMMANDS:
        return M.MAV_MISSION_UNSUPPORTED
    if item.command in NAV_COMMANDS:
        if item.frame not in GLOBAL_FRAMES:
            return M.MAV_MISSION_UNSUPPORTED_FRAME
        if not -90.0 <= item.lat <= 90.0:
            return M.MAV_MISSION_INVALID_PARAM5_X
        if not -180.0 <= item.lon <= 180.0:
            return M.MAV_MISSION_INVALID_PARAM6_Y
        if not (math.isfinite(item.z) and abs(item.z) <= MAX_ITEM_ALT_M):
            return M.MAV_MISSION_INVALID_PARAM7
    return M.MAV_MISSION_ACCEPTED


@dataclass
class _Upload:
    partner: tuple[int, int]
    count: int
    mission_type: int
    next_seq: int
    last_progress: float
    last_request: float
    retries: int = 0
    partial: bool = False


class MissionServer:
    """Upload/download/clear/set-current; the vehicle executes what it stores.

    ``on_new_mission(items, partial)`` is called when an upload (or clear) is accepted,
    ``on_set_current(seq)`` for MISSION_SET_CURRENT; both are the vehicle's.
    """

    def __init__(
        self,
        sysid: int,
        compid: int = 1,
        *,
        retry_s: float = 0.25,
        timeout_s: float = 5.0,
        on_new_mission: Callable[[list[MissionItem], bool], None] | None = None,
        on_set_current: Callable[[int], list[M.MAVLink_message]] | None = None,
        int_mode: bool = True,
        legacy_only: bool = False,
        int_frames_need_int_mode: bool = False,
        legacy_warning: str | None = None,
        home_item: Callable[[], MissionItem] | None = None,
        cancel_ack: bool = True,
    ) -> None:
        self.sysid = sysid
        self.compid = compid
        self.retry_s = retry_s
        self.timeout_s = timeout_s
        self.items: list[MissionItem] = []
        self.current = 0
        self.on_new_mission = on_new_mission
        self.on_set_current = on_set_current
        self.int_mode = int_mode and not legacy_only
        self.legacy_only = legacy_only
        self.int_frames_need_int_mode = int_frames_need_int_mode
        self.legacy_warning = legacy_warning
        self.home_item = home_item
        self.cancel_ack = cancel_ack
        self._warned = False
        self._upload: _Upload | None = None
        self._done: tuple[tuple[int, int], int, int] | None = None  # partner, count, type
        self.retries_sent = 0  # counters for tests and logs
        self.uploads_accepted = 0
        self.uploads_failed = 0

    @property
    def busy(self) -> bool:
        return self._upload is not None

    # ------------------------------------------------------------ inbound

    def handle(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "MISSION_COUNT":
            return self._count(msg, partner, now)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            return self._item(msg, partner, now)
        if kind == "MISSION_WRITE_PARTIAL_LIST":
            return self._partial(msg, partner, now)
        if kind == "MISSION_REQUEST_LIST":
            mtype = getattr(msg, "mission_type", MISSION)
            n = self._stored_count() if mtype == MISSION else 0
            return [M.MAVLink_mission_count_message(partner[0], partner[1], n, mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            mtype = getattr(msg, "mission_type", MISSION)
            if not self.legacy_only:
                self.int_mode = kind == "MISSION_REQUEST_INT"
            if mtype != MISSION or not 0 <= msg.seq < self._stored_count():
                return [self._ack(partner, M.MAV_MISSION_INVALID_SEQUENCE, mtype)]
            if msg.seq == 0 and self.home_item is not None:
                item = self.home_item()
            else:
                item = self.items[msg.seq]
            return [item.to_message(partner, msg.seq == self.current,
                                    legacy=kind == "MISSION_REQUEST")]
        if kind == "MISSION_CLEAR_ALL":
            mtype = getattr(msg, "mission_type", MISSION)
            if mtype in (MISSION, M.MAV_MISSION_TYPE_ALL):
                self._commit([])
            return [self._ack(partner, M.MAV_MISSION_ACCEPTED, mtype)]
        if kind == "MISSION_SET_CURRENT":
            if not 0 <= msg.seq < len(self.items):
                return [self._ack(partner, M.MAV_MISSION_INVALID_SEQUENCE, MISSION)]
            return self.set_current(msg.seq)
        if kind == "MISSION_ACK":
            return self._client_ack(msg, partner, now)
        return []

    def _client_ack(
        self, msg: M.MAVLink_message, partner: tuple[int, int], now: float
    ) -> list[M.MAVLink_message]:
        """A client's MISSION_ACK during our upload.  MAVSDK answers a legacy
        MISSION_REQUEST with UNSUPPORTED to ask for the int protocol: switch to
        int mode and ask again.  After a download it is just the client's end."""
        up = self._upload
        if (
            up is None
            or up.partner != partner
            or self.legacy_only
            or self.int_mode
            or msg.type != M.MAV_MISSION_UNSUPPORTED
        ):
            return []
        self.int_mode = True
        up.last_request = up.last_progress = now
        return [self._request(up)]

    def _stored_count(self) -> int:
        """Items a download lists (ArduPilot always has home as item 0)."""
        return max(len(self.items), 1) if self.home_item is not None else len(self.items)

    def _partial(
        self, msg: M.MAVLink_message, partner: tuple[int, int], now: float
    ) -> list[M.MAVLink_message]:
        mtype = getattr(msg, "mission_type", MISSION)
        start, end = int(msg.start_index), int(msg.end_index)
        n = len(self.items)
        if end == -1:
            end = n - 1
        if mtype != MISSION or not 0 <= start <= end < n:
            return [self._ack(partner, M.MAV_MISSION_ERROR, mtype)]
        self._upload = _Upload(partner, end + 1, mtype, start, now, now, partial=True)
        self._done = None
        self._buffer = list(self.items)
        return [self._request(self._upload)]

    def set_current(self, seq: int) -> list[M.MAVLink_message]:
        self.current = seq
        return self.on_set_current(seq) if self.on_set_current else []

    def _count(
        self, msg: M.MAVLink_message, partner: tuple[int, int], now: float
    ) -> list[M.MAVLink_message]:
        mtype = getattr(msg, "mission_type", MISSION)
        count = int(msg.count)
        self._upload = None
        if mtype != MISSION and count > 0:
            return [self._ack(partner, M.MAV_MISSION_UNSUPPORTED, mtype)]
        if count > MAX_ITEMS:
            return [self._ack(partner, M.MAV_MISSION_NO_SPACE, mtype)]
        if count == 0:
            if mtype == MISSION:
                self._commit([])
            return [self._ack(partner, M.MAV_MISSION_ACCEPTED, mtype)]
        self._done = None
        self._upload = _Upload(partner, count, mtype, 0, now, now)
        self._buffer: list[MissionItem] = []
        return [self._request(self._upload)]

    def _item(
        self, msg: M.MAVLink_message, partner: tuple[int, int], now: float
    ) -> list[M.MAVLink_message]:
        up = self._upload
        if up is None or up.partner != partner:
            done = self._done
            if done is not None and done[0] == partner and msg.seq == done[1] - 1:
                return [self._ack(partner, M.MAV_MISSION_ACCEPTED, done[2])]  # our ACK was lost
            if up is not None:
                return []  # another client's transfer is running: not ours to answer
            mtype = getattr(msg, "mission_type", MISSION)
            out = [] if self.cancel_ack else [
                _statustext(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: No transfer")]
            return [*out, self._ack(partner, M.MAV_MISSION_ERROR, mtype)]
        if msg.seq != up.next_seq:
            return []  # duplicate or out of order: the retry timer asks again
        legacy = msg.get_type() == "MISSION_ITEM"
        out: list[M.MAVLink_message] = []
        if not self.legacy_only:
            self.int_mode = not legacy  # PX4 answers a client in kind from here on
        elif legacy and self.legacy_warning and not self._warned:
            self._warned = True
            out.append(_statustext(M.MAV_SEVERITY_WARNING, self.legacy_warning))
        item = MissionItem.from_message(msg)
        if legacy and self.int_frames_need_int_mode and item.frame in INT_FRAMES:
            result = M.MAV_MISSION_UNSUPPORTED_FRAME
            out.append(_statustext(M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item"))
        elif self.home_item is not None and item.seq == 0:
            result = M.MAV_MISSION_ACCEPTED  # home: whatever it says
        else:
            result = validate(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self._upload = None
            self.uploads_failed += 1
            return [*out, self._ack(partner, result, up.mission_type)]
        if up.partial:
            self._buffer[item.seq] = item
        else:
            self._buffer.append(item)
        up.next_seq += 1
        up.last_progress = now
        up.retries = 0
        if up.next_seq < up.count:
            up.last_request = now
            return [*out, self._request(up)]
        self._upload = None
        self._done = (partner, up.count, up.mission_type)
        self.uploads_accepted += 1
        self._commit(self._buffer, partial=up.partial)
        return [*out, self._ack(partner, M.MAV_MISSION_ACCEPTED, up.mission_type)]

    def _commit(self, items: list[MissionItem], partial: bool = False) -> None:
        self.items = list(items)
        if not partial:
            self.current = 0
        self._warned = False
        if self.on_new_mission:
            self.on_new_mission(self.items, partial)

    # ------------------------------------------------------------ timers

    def next_due(self) -> float | None:
        """When :meth:`tick` next has something to do (a retry or the timeout), if ever."""
        up = self._upload
        if up is None:
            return None
        return min(up.last_progress + self.timeout_s, up.last_request + self.retry_s)

    def tick(self, now: float) -> list[M.MAVLink_message]:
        up = self._upload
        if up is None:
            return []
        if now - up.last_progress >= self.timeout_s:
            self._upload = None
            self.uploads_failed += 1
            if not self.cancel_ack:
                return [_statustext(M.MAV_SEVERITY_CRITICAL, "Operation timeout")]
            return [self._ack(up.partner, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)]
        if now - up.last_request >= self.retry_s:
            up.last_request = now
            up.retries += 1
            self.retries_sent += 1
            return [self._request(up)]
        return []

    # ------------------------------------------------------------ outbound

    def _request(self, up: _Upload) -> M.MAVLink_message:
        cls = (
            M.MAVLink_mission_request_int_message
            if self.int_mode
            else M.MAVLink_mission_request_message
        )
        return cls(up.partner[0], up.partner[1], up.next_seq, up.mission_type)

    def _ack(self, partner: tuple[int, int], result: int, mtype: int) -> M.MAVLink_message:
        return M.MAVLink_mission_ack_message(partner[0], partner[1], result, mtype)
