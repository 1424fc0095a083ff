"""MAVLink connections to the vehicles: sockets owned here, pymavlink as the codec.

Connection strings (``--vehicles``, comma-separated, one entry per scenario
vehicle, in order) are checked before anything is opened, so that a typo is
one clear :class:`UsageError` (exit 2), never a traceback:

- ``udp:PORT`` / ``udp:HOST:PORT`` / ``udpin:HOST:PORT``: listen like a GCS
  (``udp:14550`` binds 0.0.0.0:14550; the vehicle sends there and we answer
  the address it sends from);
- ``udpout:HOST:PORT``: send to a vehicle that listens (we say hello with a
  GCS heartbeat once a second until it answers);
- ``tcp:HOST:PORT``: connect (ArduPilot SITL: ``tcp:127.0.0.1:5760``);
- ``serial:DEVICE[:BAUD]`` or a device path ``/dev/ttyUSB0[:BAUD]``.

Several vehicles on one connection (multi-vehicle PX4 SITL sending to its
ground port 14550, a telemetry radio, a MAVLink router) are told apart by
system id: ``URL#ID`` is the vehicle with system id ID on that connection, and
``URL#A-B`` stands for one entry per id from A to B, in order.  So
``udp:14550#1-3`` is ``udp:14550#1,udp:14550#2,udp:14550#3``, and
``udp:14550#3,udp:14550#1`` flies system 3 as scenario vehicle 1.  Entries on
the same connection share one socket; each vehicle is answered at the
address it sends from.  A connection named with ``#ID`` must name every
vehicle on it that way.  Without ``#ID`` a connection serves one vehicle, the
first autopilot whose HEARTBEAT arrives; other systems on it are counted
(``foreign``) and ignored.  Two entries that reach one system id, or one
system id sending from two addresses in turn (two vehicles left at the same
MAV_SYSID), are named by :func:`check_distinct_systems` before take-off.

I/O: each connection owns its socket (as sim_autopilot's links do), read
from the asyncio loop with ``loop.add_reader`` and written without blocking;
pymavlink is only the codec, one ``MAVLink`` object per connection (its
sequence numbers and signing state are the connection's, as MAVLink defines
them per channel).  Nothing in the loop blocks: TCP connects with
``loop.sock_connect`` (names resolved with ``loop.getaddrinfo``) and, when
the peer resets or closes, reconnects in the background with backoff while
the other vehicles fly on; serial ports are polled every 10 ms (pyserial has
no dependable file descriptor everywhere).  Bytes that do not parse (bad CRC,
bad prefix, a truncated frame) are counted (``garbage``) and dropped, never
fatal.  On UDP a datagram that is exactly one frame of telemetry the planner
never reads is dropped before pymavlink decodes it (``skipped``).
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavsearch.errors import UsageError
from mavsearch.protocol import TUNNEL_PAYLOAD_MAX
from mavsearch.signing import ENV_VAR, is_signed, signature_matches

# MAVLink 2 must be chosen before pymavlink loads its dialect module.
os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

GCS_SYSID = 255  # the ground station's system id, as QGroundControl and MAVProxy use
GCS_COMPID = mavlink.MAV_COMP_ID_MISSIONPLANNER  # 190
AUTOPILOT_COMPID = 1
SERIAL_POLL_S = 0.01
MAX_MESSAGES_PER_WAKEUP = 200  # keep one busy link from starving the others
TCP_CONNECT_TIMEOUT_S = 5.0  # one attempt; a peer that never accepts is tried again
RECONNECT_BACKOFF_S = (0.1, 2.0)  # first and longest wait between TCP attempts
HELLO_PERIOD_S = 1.0  # udpout: GCS heartbeat until the vehicle answers
MAX_PENDING_BYTES = 1 << 20  # TCP write backlog beyond which messages are dropped
UDP_RCVBUF_BYTES = 1 << 20
RATE_SPAN_S = 1.0  # wall seconds between two samples of a link's clock rate
# ... and for the first estimate: a fast clock (200x) has connected, taken off and flown
# its run-in within the first second, all with protocol waits in its time (wall_for),
# which at the unmeasured rate of 1 were 200 times too long.
RATE_FIRST_SPAN_S = 0.05
WALL_FLOOR_S = 0.05  # a wait in vehicle time is never shorter (scheduling noise) ...
REPEAT_FLOOR_S = 0.005  # ... unless what it repeats is harmless twice (a nudge, a query)
_SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01, the MAVLink signing epoch
# PX4's onboard-mode streams (mavlink_main.cpp, MAVLINK_MODE_ONBOARD): on its onboard
# link (UDP 14540+N) at x5 about 2000 messages a second per vehicle, three quarters of
# them these, estimator and controller state fly never reads. fly asks PX4 to stop them
# on its link (Px4.unread_streams) and skips what still comes (UNUSED_MSG_IDS).
PX4_ONBOARD_UNREAD = (
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    mavlink.MAVLINK_MSG_ID_HIGHRES_IMU,
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    mavlink.MAVLINK_MSG_ID_ODOMETRY,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT,
    mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    mavlink.MAVLINK_MSG_ID_ATTITUDE_TARGET,
    mavlink.MAVLINK_MSG_ID_ALTITUDE,
    mavlink.MAVLINK_MSG_ID_DISTANCE_SENSOR,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_RC_CHANNELS,
    mavlink.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
    mavlink.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    mavlink.MAVLINK_MSG_ID_WIND_COV,
)
# Telemetry the planner never reads.  On UDP a datagram that is exactly one of
# these (PX4 and the emulator send most messages alone) is dropped before
# pymavlink decodes it: at 100x they are two thirds of all traffic.  GPS_RAW_INT is
# among them: readiness reads its fix type only where it reaches us (TCP).
UNUSED_MSG_IDS = frozenset(PX4_ONBOARD_UNREAD) | {
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
    mavlink.MAVLINK_MSG_ID_TIMESYNC,
    mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS,
    mavlink.MAVLINK_MSG_ID_VIBRATION,
}
# Commands of ours that change the vehicle's flight mode: a mode change that follows
# one of them is ours, any other is someone else's (VehicleLink.mode_command_wall).
MODE_COMMANDS = frozenset({
    mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_MISSION_START,
    mavlink.MAV_CMD_DO_REPOSITION, mavlink.MAV_CMD_NAV_TAKEOFF, mavlink.MAV_CMD_NAV_LAND,
    mavlink.MAV_CMD_NAV_LOITER_UNLIM, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM,
})
_V2_MAGIC, _V2_FRAME, _V2_SIGNATURE = 0xFD, 12, 13  # header + CRC bytes; signature block
_V1_MAGIC = 0xFE

Address = tuple[str, int]
Message = Any  # a pymavlink MAVLink_message


def unused_telemetry(datagram: bytes) -> bool:
    """True for a datagram holding exactly one MAVLink 2 frame of UNUSED_MSG_IDS."""
    if len(datagram) < _V2_FRAME or datagram[0] != _V2_MAGIC:
        return False
    size = _V2_FRAME + datagram[1] + (_V2_SIGNATURE if datagram[2] & 0x01 else 0)
    if len(datagram) != size:
        return False
    msg_id = datagram[7] | datagram[8] << 8 | datagram[9] << 16
    return msg_id in UNUSED_MSG_IDS


def _frame_sysid(datagram: bytes) -> int | None:
    """The sender's system id in the header of the datagram's first frame."""
    if len(datagram) > 5 and datagram[0] == _V2_MAGIC:
        return datagram[5]
    if len(datagram) > 3 and datagram[0] == _V1_MAGIC:
        return datagram[3]
    return None


@dataclass(frozen=True)
class Endpoint:
    """A validated connection string: one vehicle on one connection."""

    url: str  # as the user wrote it (one entry, ``#ID`` included)
    kind: str  # "udpin", "udpout", "tcp", "serial"
    device: str  # the connection, normalised: entries with equal devices share it
    baud: int = 57600
    sysid: int | None = None  # ``#ID``: this vehicle's system id on a shared connection
    host: str = ""
    port: int = 0


def _port(url: str, text: str) -> int:
    if not text.isdigit():
        raise UsageError(f"connection string {url!r}: port {text!r} is not a number")
    port = int(text)
    if not 1 <= port <= 65535:
        raise UsageError(f"connection string {url!r}: port {port} is outside 1..65535")
    return port


def _host_port(url: str, rest: str, default_host: str | None) -> tuple[str, int]:
    parts = rest.split(":")
    if len(parts) == 1 and default_host is not None:
        return default_host, _port(url, parts[0])
    if len(parts) != 2:
        want = "[HOST:]PORT" if default_host is not None else "HOST:PORT"
        raise UsageError(f"connection string {url!r}: expected {want} after the scheme")
    host, port = parts
    if not host:
        if default_host is None:
            raise UsageError(f"connection string {url!r}: the host is empty")
        host = default_host
    return host, _port(url, port)


def _sysid(url: str, text: str) -> int:
    if not text.isdigit():
        raise UsageError(f"connection string {url!r}: system id {text!r} is not a number "
                         "(expected URL#ID or URL#FIRST-LAST, e.g. udp:14550#1-3)")
    sysid = int(text)
    if not 1 <= sysid <= 254:
        raise UsageError(f"connection string {url!r}: system id {sysid} is outside 1..254 "
                         f"({GCS_SYSID} is the ground station's own)")
    return sysid


def _split_sysids(url: str) -> tuple[str, list[int | None]]:
    """``URL``, ``URL#ID`` or ``URL#A-B`` -> (URL, the system ids it names)."""
    base, sep, ids = url.strip().rpartition("#")
    if not sep:
        return url.strip(), [None]
    if not base.strip():
        raise UsageError(f"connection string {url!r}: nothing before '#'")
    first, dash, last = ids.partition("-")
    if not dash:
        return base, [_sysid(url, first.strip())]
    a, b = _sysid(url, first.strip()), _sysid(url, last.strip())
    if b < a:
        raise UsageError(f"connection string {url!r}: system id range {a}-{b} is empty")
    return base, list(range(a, b + 1))


def parse_url(url: str) -> Endpoint:
    """Validate one entry (``URL`` or ``URL#ID``); raises :class:`UsageError` naming it and why."""
    text, ids = _split_sysids(url)
    if len(ids) != 1:
        raise UsageError(f"connection string {url!r}: a range of system ids names several "
                         "vehicles (give it to --vehicles)")
    sysid = ids[0]
    if not text:
        raise UsageError("connection string is empty (expected e.g. udp:14550)")
    scheme, sep, rest = text.partition(":")
    rest = rest.removeprefix("//")  # MAVSDK style udpin://host:port
    if sep and scheme in ("udp", "udpin"):
        host, port = _host_port(url, rest, "0.0.0.0")
        return Endpoint(url, "udpin", f"udpin:{host}:{port}", sysid=sysid, host=host, port=port)
    if sep and scheme == "udpout":
        host, port = _host_port(url, rest, None)
        return Endpoint(url, "udpout", f"udpout:{host}:{port}", sysid=sysid, host=host,
                        port=port)
    if sep and scheme == "tcp":
        host, port = _host_port(url, rest, None)
        return Endpoint(url, "tcp", f"tcp:{host}:{port}", sysid=sysid, host=host, port=port)
    if sep and scheme == "serial":
        text = rest
    elif not text.startswith("/") and not text.upper().startswith("COM"):
        raise UsageError(
            f"connection string {url!r}: unknown scheme {scheme!r} "
            "(use udp:PORT, udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
            "or serial:DEVICE[:BAUD], each optionally #SYSID)"
        )
    device, _, baud_text = text.partition(":")
    baud = 57600
    if baud_text:
        if not baud_text.isdigit() or int(baud_text) <= 0:
            raise UsageError(
                f"connection string {url!r}: baud rate {baud_text!r} is not a positive number"
            )
        baud = int(baud_text)
    if not device:
        raise UsageError(f"connection string {url!r}: the serial device is empty")
    if not Path(device).exists():
        raise UsageError(f"connection string {url!r}: serial device {device} does not exist")
    return Endpoint(url, "serial", device, baud, sysid=sysid)


def parse_vehicles(text: str) -> list[Endpoint]:
    """``--vehicles URL[#ID|#A-B][,...]``: every entry checked, duplicates refused."""
    entries = [u for u in (p.strip() for p in text.split(",")) if u]
    if not entries:
        raise UsageError(
            "--vehicles: no connection string given (expected e.g. udp:14550,udp:14560)"
        )
    endpoints: list[Endpoint] = []
    for entry in entries:
        base, ids = _split_sysids(entry)
        if len(ids) == 1:
            endpoints.append(parse_url(entry))
        else:
            parse_url(base)  # the connection itself, checked once
            endpoints += [parse_url(f"{base}#{i}") for i in ids]
    seen: dict[tuple[str, int | None], str] = {}
    shared: dict[str, Endpoint] = {}
    for ep in endpoints:
        key = (ep.device, ep.sysid)
        if key in seen:
            hint = ("" if ep.sysid is not None else
                    f"; several vehicles on one port are told apart by system id, "
                    f"e.g. {ep.url}#1,{ep.url}#2")
            raise UsageError(
                f"--vehicles: {ep.url!r} and {seen[key]!r} are the same connection{hint}"
            )
        seen[key] = ep.url
        other = shared.setdefault(ep.device, ep)
        if (other.sysid is None) != (ep.sysid is None):
            bare = other if other.sysid is None else ep
            raise UsageError(
                f"--vehicles: {bare.url!r} shares its connection with "
                f"{(ep if bare is other else other).url!r}: name the system id of every "
                f"vehicle on it ({bare.url}#ID)"
            )
    return endpoints


SYSID_ADVICE = ("give every vehicle its own MAV_SYSID (ArduPilot SITL: --sysid N; "
                "PX4: parameter MAV_SYS_ID)")


def check_distinct_systems(links: list[VehicleLink]) -> None:
    """Two connections that reach the same system id, or two vehicles sending as one
    system id on one UDP port: one line naming them, exit 2."""
    seen: dict[int, VehicleLink] = {}
    for link in links:
        if link.sysid is None:
            continue
        if link.twins is not None:
            a, b = (f"{h}:{p}" for h, p in link.twins)
            raise UsageError(f"--vehicles: {link.url}: two vehicles send as system id "
                             f"{link.sysid} (from {a} and {b}); {SYSID_ADVICE}")
        other = seen.setdefault(link.sysid, link)
        if other is not link:
            raise UsageError(
                f"--vehicles: {other.url} and {link.url} both reach system id {link.sysid}; "
                f"{SYSID_ADVICE}, or drop the entry that reaches it twice"
            )


def new_codec(signing_key: bytes | None = None) -> Any:
    """pymavlink's MAVLink object as our codec: robust parsing, optional signing.

    With a key what we send is signed; what the vehicle sends may come unsigned
    (telemetry legitimately does), so unsigned messages are accepted."""
    mav = mavlink.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
    mav.robust_parsing = True  # garbage becomes a BAD_DATA message, never an exception
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = 0
        mav.signing.timestamp = _signing_ticks()
        mav.signing.allow_unsigned_callback = lambda *_: True
    return mav


def _signing_ticks() -> int:
    # MAVLink signing timestamps are real time (10 us since 2015-01-01).
    return int((max(time.time(), _SIGNING_EPOCH_UNIX) - _SIGNING_EPOCH_UNIX) * 100_000)


@dataclass
class RoundTrip:
    """A link's round-trip time (wall seconds), estimated as TCP does (RFC 6298): a
    smoothed mean and mean deviation of samples; :meth:`timeout` is how long a reply
    may take before a repeat is due.  Unmeasured it is 0 (callers floor it)."""

    srtt: float | None = None
    rttvar: float = 0.0
    samples: int = 0

    def sample(self, rtt_s: float) -> None:
        if not (rtt_s >= 0.0 and math.isfinite(rtt_s)):
            return
        self.samples += 1
        if self.srtt is None:
            self.srtt, self.rttvar = rtt_s, rtt_s / 2.0
            return
        self.rttvar = 0.75 * self.rttvar + 0.25 * abs(self.srtt - rtt_s)
        self.srtt = 0.875 * self.srtt + 0.125 * rtt_s

    def timeout(self) -> float:
        return 0.0 if self.srtt is None else self.srtt + 4.0 * self.rttvar


@dataclass
class LinkCounters:
    received: int = 0  # good messages from our vehicle
    garbage: int = 0  # BAD_DATA: bad CRC, bad prefix, truncated frames
    foreign: int = 0  # good messages from some other system on the connection
    errors: int = 0  # socket errors, and messages that could not be sent (link down)
    sent: int = 0
    skipped: int = 0  # telemetry we do not use, left undecoded (UNUSED_MSG_IDS)
    unsent: int = 0  # UDP: nowhere to send yet (the vehicle not heard, the host not resolved)
    reconnects: int = 0  # TCP: connections made again after a reset or close
    # How the vehicle signs (docs/protocol.md, "Signing"); with a key of ours:
    signed: int = 0  # signed with our key
    bad_signature: int = 0  # signed with another key
    unsigned: int = 0  # not signed (dropped with require_signed)
    signed_unchecked: int = 0  # signed, and we have no key to check it

    @property
    def dropped(self) -> int:
        return self.garbage + self.errors


@dataclass
class VehicleLink:
    """One vehicle's side of a connection: listeners, counters, last-heard.

    ``listeners`` get every good message from the vehicle's system, in order
    of arrival.  ``last_heard`` is the wall-clock (monotonic) time of the
    last HEARTBEAT: link loss is a wall-clock matter (a vehicle that stops
    talking stops its clock too), everything mission-related uses
    :attr:`vehicle_time_s`, the vehicle's own ``time_boot_ms``.

    Links opened with the same :class:`LinkHub` share the connection of equal
    endpoints (``udp:14550#1``, ``udp:14550#2``); without a hub each link has
    a connection of its own.
    """

    endpoint: Endpoint
    signing_key: bytes | None = None
    require_signed: bool = False  # drop what the vehicle sends unsigned or wrongly signed
    sysid: int | None = None
    counters: LinkCounters = field(default_factory=LinkCounters)
    listeners: list[Callable[[Message], None]] = field(default_factory=list)
    heartbeat: Message | None = None
    last_heard: float | None = None
    vehicle_time_s: float = 0.0
    peer: Address | None = None  # where this vehicle sends from (UDP): we answer there
    twins: tuple[Address, Address] | None = None  # two senders of this system id (UDP)
    # Vehicle seconds per wall second, measured on this link's own time_boot_ms
    # (1 until measured): protocol patience is vehicle time (wall_for).
    rate: float = 1.0
    _rate_ref: tuple[float, float] | None = None
    _rate_known: bool = False  # measured at least once (RATE_FIRST_SPAN_S)
    # Monotonic time we last sent a command that changes its mode (MODE_COMMANDS, SET_MODE).
    mode_command_wall: float = -math.inf
    # Measured on mission transfers (a request after the item that prompted it).
    round_trip: RoundTrip = field(default_factory=RoundTrip)
    _last_peer: Address | None = None
    _last_message: float = 0.0  # monotonic time of its last message of any kind
    _vehicle_time_wall: float = 0.0
    _conn: Connection | None = None
    _first_heartbeat: asyncio.Event = field(default_factory=asyncio.Event)

    def __post_init__(self) -> None:
        if self.sysid is None:
            self.sysid = self.endpoint.sysid

    @property
    def url(self) -> str:
        return self.endpoint.url

    @property
    def connected(self) -> bool:
        """The connection is up (TCP: connected now; UDP and serial: open)."""
        return self._conn is not None and self._conn.up

    @property
    def problem(self) -> str | None:
        """Why the connection is not up, if it is not (e.g. the last TCP connect error)."""
        return None if self._conn is None else self._conn.problem

    def open(self, hub: LinkHub | None = None) -> None:
        """Open (or join, in ``hub``) the connection and start reading it from the running loop.

        A connection string that cannot be opened at all (a port in use, no such
        serial device) is a :class:`UsageError`; a TCP peer that is not there yet
        is tried again in the background (see :attr:`problem`)."""
        self._conn = (hub or LinkHub(self.signing_key)).attach(self)

    @property
    def key(self) -> bytes | None:
        """The key this link signs and checks with (its own or its connection's)."""
        if self._conn is None:
            return self.signing_key
        key: bytes | None = self._conn.codec.signing.secret_key
        return key

    @property
    def signing_problem(self) -> str | None:
        """A signing mismatch, named, once the vehicle's messages have shown one."""
        c = self.counters
        who = f"vehicle {self.sysid} ({self.url})"
        if self.key is None and c.signed_unchecked:
            return (f"{who} signs its messages and fly has no key "
                    f"(--signing-key-file, or ${ENV_VAR})")
        if self.key is not None and c.bad_signature and not c.signed:
            return f"{who} signs with another key, so it rejects our signature"
        return None

    def _signature_ok(self, msg: Message) -> bool:
        """Count how the vehicle signs ``msg``; False drops it (``require_signed``)."""
        key, c = self.key, self.counters
        frame = msg.get_msgbuf()
        if not is_signed(frame):
            if key is not None:
                c.unsigned += 1
            return not self.require_signed
        if key is None:
            c.signed_unchecked += 1
            return True
        # pymavlink admits a wrongly signed frame through our allow-unsigned callback
        # (and marks both unsigned), so check the HMAC here to tell the two apart.
        if signature_matches(key, frame):
            c.signed += 1
            return True
        c.bad_signature += 1
        return not self.require_signed

    def _dispatch(self, msg: Message) -> None:
        """A good message from this vehicle's system (the connection routed it here)."""
        if not self._signature_ok(msg):
            return
        self.counters.received += 1
        mtype = msg.get_type()
        now = time.monotonic()
        self._last_message = now
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPID:
            self.heartbeat = msg
            self.last_heard = now
            self._first_heartbeat.set()
        boot_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(boot_ms, int) and mtype != "TUNNEL":
            t = boot_ms / 1000.0
            if t >= self.vehicle_time_s or t < self.vehicle_time_s - 10.0:  # a reboot resets it
                self._measure_rate(now, t)
                self.vehicle_time_s = t
                self._vehicle_time_wall = now
        for listener in list(self.listeners):
            listener(msg)

    def _measure_rate(self, wall: float, t: float) -> None:
        ref = self._rate_ref
        if ref is None or t < ref[1]:  # the first sample, or a reboot
            self._rate_ref = (wall, t)
        elif wall - ref[0] >= RATE_SPAN_S:
            if t > ref[1]:
                self.rate = (t - ref[1]) / (wall - ref[0])
                self._rate_known = True
            self._rate_ref = (wall, t)
        elif not self._rate_known and t > ref[1] and wall - ref[0] >= RATE_FIRST_SPAN_S:
            # A first estimate; the reference stays, so the next one spans the full second.
            self.rate = (t - ref[1]) / (wall - ref[0])
            self._rate_known = True

    def vehicle_now(self) -> float:
        """The vehicle's clock now: its last time_boot_ms run on at the measured rate."""
        return self.vehicle_time_s + (time.monotonic() - self._vehicle_time_wall) * self.rate

    def wall_for(self, vehicle_s: float, floor_s: float = WALL_FLOOR_S) -> float:
        """Wall seconds standing for ``vehicle_s`` of this vehicle's time, at least ``floor_s``."""
        return max(vehicle_s / max(self.rate, 1e-6), floor_s)

    async def wait_heartbeat(self, timeout_s: float) -> bool:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._first_heartbeat.wait(), timeout_s)
        return self._first_heartbeat.is_set()

    def silent_for(self) -> float:
        """Wall seconds since the vehicle last said anything (inf before its first
        heartbeat).  Any message counts, not only heartbeats: on a lossy link two lost
        heartbeats in a row are common, and its frames and positions still say it is
        there."""
        if self.last_heard is None:
            return float("inf")
        return time.monotonic() - max(self.last_heard, self._last_message)

    def send(self, msg: Message) -> None:
        """Pack (our sysid/compid, sequence, signature) and write; never raises or blocks."""
        conn = self._conn
        if conn is None:
            self.counters.errors += 1
            return
        try:
            data = conn.pack(msg)
        except Exception:  # a message pymavlink cannot pack (bad field): ours to count
            self.counters.errors += 1
            return
        kind = msg.get_type()
        if kind == "SET_MODE" or (kind in ("COMMAND_LONG", "COMMAND_INT")
                                  and msg.command in MODE_COMMANDS):
            self.mode_command_wall = time.monotonic()
        done = conn.write(data, self)
        if done:
            self.counters.sent += 1
        elif done is None:
            self.counters.unsent += 1
        else:
            self.counters.errors += 1

    @property
    def mav(self) -> Any:
        """The connection's pymavlink MAVLink object, for its ``*_encode`` helpers."""
        if self._conn is None:
            raise RuntimeError(f"{self.url}: the link is not open")
        return self._conn.codec

    def close(self) -> None:
        if self._conn is None:
            return
        conn, self._conn = self._conn, None
        conn.detach(self)


def tunnel_message(link: VehicleLink, payload_type: int, payload: bytes) -> Message:
    """A TUNNEL of ours (``mavsearch/protocol.py`` payloads) to ``link``'s vehicle."""
    data = list(payload[:TUNNEL_PAYLOAD_MAX]) + [0] * (TUNNEL_PAYLOAD_MAX - len(payload))
    return link.mav.tunnel_encode(link.sysid or 0, AUTOPILOT_COMPID, payload_type,
                                  min(len(payload), TUNNEL_PAYLOAD_MAX), data)


class LinkHub:
    """The open connections, so that links on the same one share its socket."""

    def __init__(self, signing_key: bytes | None = None) -> None:
        self.signing_key = signing_key
        self._conns: dict[str, Connection] = {}

    def attach(self, link: VehicleLink) -> Connection:
        ep = link.endpoint
        conn = self._conns.get(ep.device)
        if conn is None:
            kinds = {"udpin": UdpConnection, "udpout": UdpConnection, "tcp": TcpConnection,
                     "serial": SerialConnection}
            key = link.signing_key if link.signing_key is not None else self.signing_key
            conn = kinds[ep.kind](ep, new_codec(key), self)
            conn.add(link)
            conn.start()  # raises UsageError when it cannot be opened at all
            self._conns[ep.device] = conn
        else:
            conn.add(link)
        return conn

    def forget(self, conn: Connection) -> None:
        if self._conns.get(conn.endpoint.device) is conn:
            del self._conns[conn.endpoint.device]


class Connection:
    """One socket (or serial port) and the vehicles on it; routes messages by system id."""

    def __init__(self, endpoint: Endpoint, codec: Any, hub: LinkHub) -> None:
        self.endpoint = endpoint
        self.codec = codec
        self.hub = hub
        self.links: list[VehicleLink] = []
        self.up = False
        self.problem: str | None = None
        self._by_sysid: dict[int, VehicleLink] = {}
        self._by_addr: dict[Address, VehicleLink] = {}
        self._loop = asyncio.get_running_loop()

    def add(self, link: VehicleLink) -> None:
        if link.sysid is not None:
            if link.sysid in self._by_sysid:
                raise UsageError(f"--vehicles: {link.url!r} and "
                                 f"{self._by_sysid[link.sysid].url!r} are the same connection")
            self._by_sysid[link.sysid] = link
        self.links.append(link)

    def detach(self, link: VehicleLink) -> None:
        self.links = [lk for lk in self.links if lk is not link]
        self._by_sysid = {s: lk for s, lk in self._by_sysid.items() if lk is not link}
        self._by_addr = {a: lk for a, lk in self._by_addr.items() if lk is not link}
        if not self.links:
            self.hub.forget(self)
            self.stop()

    # -------------------------------------------------------------- subclasses
    def start(self) -> None:
        raise NotImplementedError

    def stop(self) -> None:
        raise NotImplementedError

    def write(self, data: bytes, link: VehicleLink) -> bool | None:
        """Hand ``data`` for ``link``'s vehicle to the socket without blocking: True when
        written (or queued), False when it failed, None when there is nowhere to send yet."""
        raise NotImplementedError

    # -------------------------------------------------------------- the codec
    def pack(self, msg: Message) -> bytes:
        mav = self.codec
        if mav.signing.sign_outgoing:
            mav.signing.timestamp = max(mav.signing.timestamp, _signing_ticks())
        data = bytes(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256
        return data

    def parse_datagram(self, data: bytes) -> list[Message]:
        """One UDP datagram -> its messages; it holds whole frames, so the parser
        starts afresh and a truncated frame at its end is garbage."""
        self.reset_parser()
        out = self.parse_stream(data)
        if self.codec.buf_len() > 0:
            out.append(mavlink.MAVLink_bad_data(bytearray(), "truncated frame"))
        return out

    def reset_parser(self) -> None:
        """Forget any half-parsed frame (a new datagram, a new TCP stream)."""
        mav = self.codec
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2
        mav.have_prefix_error = False

    def parse_stream(self, data: bytes) -> list[Message]:
        try:
            return list(self.codec.parse_buffer(data) or [])
        except Exception:  # pymavlink raises a few odd errors on odd bytes
            return [mavlink.MAVLink_bad_data(bytearray(data[:16]), "unparsable")]

    # -------------------------------------------------------------- routing
    def owner(self, sysid: int | None, addr: Address | None) -> VehicleLink | None:
        """The link that bytes from ``sysid`` / ``addr`` are counted on."""
        link = self._by_sysid.get(sysid) if sysid is not None else None
        if link is None and addr is not None:
            link = self._by_addr.get(addr)
        if link is None and self.links:
            link = self.links[0]  # nobody's in particular: the connection's first vehicle
        return link

    def deliver(self, msgs: list[Message], addr: Address | None = None) -> None:
        for msg in msgs:
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                blame = self.owner(None, addr)
                if blame is not None:
                    blame.counters.garbage += 1
                continue
            src = msg.get_srcSystem()
            link = self._by_sysid.get(src) or self._claim(msg, src)
            if link is None:
                blame = self.owner(None, addr)
                if blame is not None:
                    blame.counters.foreign += 1
                continue
            if addr is not None and link.peer != addr:
                self._moved(link, addr)
            link._dispatch(msg)

    def _moved(self, link: VehicleLink, addr: Address) -> None:
        """Its system id now sends from ``addr``.  A vehicle that moves once (a reboot,
        a new port) is followed; one that flips back to where it was is two vehicles
        with the same system id (:func:`check_distinct_systems` names them)."""
        if addr == link._last_peer and link.peer is not None and link.twins is None:
            link.twins = (link.peer, addr)
        link._last_peer = link.peer
        link.peer = addr
        self._by_addr[addr] = link

    def _claim(self, msg: Message, src: int) -> VehicleLink | None:
        """An unbound link takes the system id of the first autopilot heartbeat."""
        if (msg.get_type() != "HEARTBEAT" or msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID
                or src == GCS_SYSID):
            return None
        for link in self.links:
            if link.sysid is None:
                link.sysid = src
                self._by_sysid[src] = link
                return link
        return None

    def count_error(self, addr: Address | None = None) -> None:
        blame = self.owner(None, addr)
        if blame is not None:
            blame.counters.errors += 1


def _why(exc: OSError) -> str:
    """An OSError as the user should read it (asyncio words its own around the errno)."""
    return os.strerror(exc.errno) if exc.errno else str(exc)


def _numeric(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


class UdpConnection(Connection):
    """``udpin`` (bind, answer each vehicle where it sends from) or ``udpout`` (send to one
    address, hello heartbeats until heard)."""

    sock: socket.socket | None = None
    _remote: Address | None = None
    _task: asyncio.Task[None] | None = None

    def start(self) -> None:
        ep = self.endpoint
        listen = ep.kind == "udpin"
        # Binding never waits for a name server: an address, or localhost.
        bind_host = "127.0.0.1" if ep.host == "localhost" else ep.host
        if listen and not _numeric(bind_host):
            raise UsageError(f"cannot open {ep.url!r}: listen on an IP address "
                             "(e.g. udpin:0.0.0.0:PORT), not a host name")
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        # Room for a burst while the loop plans (several vehicles may share this socket);
        # the kernel caps it at net.core.rmem_max.
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UDP_RCVBUF_BYTES)
        try:
            if listen:
                sock.bind((bind_host, ep.port))
            else:
                sock.bind(("", 0))
        except OSError as exc:
            sock.close()
            raise UsageError(f"cannot open {ep.url!r}: {exc.strerror or exc}") from None
        self.sock = sock
        self._loop.add_reader(sock.fileno(), self._on_readable)
        self.up = True
        if not listen:
            self._task = self._loop.create_task(self._hello())

    async def _hello(self) -> None:
        ep = self.endpoint
        try:
            infos = await self._loop.getaddrinfo(ep.host, ep.port, type=socket.SOCK_DGRAM,
                                                 family=socket.AF_INET)
        except OSError as exc:
            self.problem = f"cannot resolve {ep.host}: {_why(exc)}"
            self.up = False
            return
        self._remote = infos[0][4][:2]
        hello = self.codec.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                            0, 0, mavlink.MAV_STATE_ACTIVE)
        while not any(link.heartbeat is not None for link in self.links):
            if self.links:
                self.write(self.pack(hello), self.links[0])
            await asyncio.sleep(HELLO_PERIOD_S)

    def _on_readable(self) -> None:
        sock = self.sock
        if sock is None:
            return
        # Bounded: a flood (skipped datagrams included) yields to the other links.
        for _ in range(MAX_MESSAGES_PER_WAKEUP):
            try:
                data, addr = sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable from an earlier send
                self.count_error()
                continue
            addr = addr[:2]
            if unused_telemetry(data):
                owner = self.owner(_frame_sysid(data), addr)
                if owner is not None:
                    owner.counters.skipped += 1
                continue
            self.deliver(self.parse_datagram(data), addr)

    def write(self, data: bytes, link: VehicleLink) -> bool | None:
        sock = self.sock
        to = self._remote if self.endpoint.kind == "udpout" else link.peer
        if sock is None:
            return False
        if to is None:  # not heard yet: nowhere to answer
            return None
        try:
            sock.sendto(data, to)
        except OSError:  # a full buffer or an unreachable peer: dropped, counted
            return False
        return True

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        if self.sock is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self.sock.fileno())
            self.sock.close()
            self.sock = None
        self.up = False


class TcpConnection(Connection):
    """A TCP client that connects, and after a reset reconnects, in the background."""

    sock: socket.socket | None = None
    _task: asyncio.Task[None] | None = None
    _lost: asyncio.Future[None] | None = None
    _pending: bytearray
    connects: int = 0

    def start(self) -> None:
        self._pending = bytearray()
        self.problem = "connecting"
        self._task = self._loop.create_task(self._run())

    async def _run(self) -> None:
        ep = self.endpoint
        first, longest = RECONNECT_BACKOFF_S
        wait = first
        while True:
            sock = await self._connect(ep)
            if sock is None:
                await asyncio.sleep(wait)
                wait = min(2 * wait, longest)
                continue
            wait = first
            self._attach_socket(sock)
            assert self._lost is not None
            await self._lost
            self._detach_socket()
            await asyncio.sleep(first)

    async def _connect(self, ep: Endpoint) -> socket.socket | None:
        try:
            infos = await self._loop.getaddrinfo(ep.host, ep.port, type=socket.SOCK_STREAM)
        except OSError as exc:
            self.problem = f"cannot resolve {ep.host}: {_why(exc)}"
            return None
        family, kind, proto, _, addr = infos[0]
        sock = socket.socket(family, kind, proto)
        sock.setblocking(False)
        try:
            await asyncio.wait_for(self._loop.sock_connect(sock, addr), TCP_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            sock.close()
            self.problem = (f"connect timed out after {TCP_CONNECT_TIMEOUT_S:g} s"
                            if isinstance(exc, TimeoutError) else (_why(exc)))
            return None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return sock

    def _attach_socket(self, sock: socket.socket) -> None:
        self.sock = sock
        self.connects += 1
        if self.connects > 1:
            for link in self.links:
                link.counters.reconnects += 1
        self.reset_parser()  # a fresh byte stream: the old one's half-frame is gone
        self._pending.clear()
        self._lost = self._loop.create_future()
        self._loop.add_reader(sock.fileno(), self._on_readable)
        self.up = True
        self.problem = None

    def _detach_socket(self) -> None:
        sock, self.sock = self.sock, None
        self.up = False
        if sock is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(sock.fileno())
            with contextlib.suppress(Exception):
                self._loop.remove_writer(sock.fileno())
            sock.close()

    def _lose(self, why: str) -> None:
        self.problem = why
        self.up = False
        if self._lost is not None and not self._lost.done():
            self._lost.set_result(None)

    def _on_readable(self) -> None:
        sock = self.sock
        if sock is None:
            return
        for _ in range(MAX_MESSAGES_PER_WAKEUP):
            try:
                data = sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                self.count_error()
                self._lose(_why(exc))
                return
            if not data:
                self._lose("closed by the peer")
                return
            self.deliver(self.parse_stream(data))

    def write(self, data: bytes, link: VehicleLink) -> bool:
        sock = self.sock
        if sock is None or not self.up:
            return False
        if self._pending:
            if len(self._pending) + len(data) > MAX_PENDING_BYTES:
                return False
            self._pending += data
            return True
        try:
            n = sock.send(data)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            self._lose(_why(exc))
            return False
        if n < len(data):
            self._pending += data[n:]
            self._loop.add_writer(sock.fileno(), self._on_writable)
        return True

    def _on_writable(self) -> None:
        sock = self.sock
        if sock is None:
            return
        try:
            n = sock.send(self._pending)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as exc:
            self._lose(_why(exc))
            return
        del self._pending[:n]
        if not self._pending:
            self._loop.remove_writer(sock.fileno())

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            self._task = None
        self._detach_socket()


class SerialConnection(Connection):
    """A serial port (pyserial), polled every SERIAL_POLL_S without blocking."""

    port: Any = None
    _task: asyncio.Task[None] | None = None

    def start(self) -> None:
        ep = self.endpoint
        try:
            import serial  # pyserial: only serial links need it
        except ImportError:
            raise UsageError(f"cannot open {ep.url!r}: serial links need pyserial "
                             "(pip install pyserial)") from None
        try:
            self.port = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=0)
        except (OSError, serial.SerialException, ValueError) as exc:
            raise UsageError(f"cannot open {ep.url!r}: {getattr(exc, 'strerror', None) or exc}"
                             ) from None
        self.up = True
        self._task = self._loop.create_task(self._poll())

    async def _poll(self) -> None:
        while True:
            try:
                data = self.port.read(max(1, self.port.in_waiting))
            except Exception:  # a serial port that went away: counted, tried again
                self.count_error()
                data = b""
            if data:
                self.deliver(self.parse_stream(data))
            await asyncio.sleep(SERIAL_POLL_S)

    def write(self, data: bytes, link: VehicleLink) -> bool:
        try:
            self.port.write(data)
        except Exception:  # write_timeout=0: a full buffer raises instead of blocking
            return False
        return True

    def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
        with contextlib.suppress(Exception):
            self.port.close()
        self.up = False
