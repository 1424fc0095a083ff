"""One MAVLink connection to one vehicle, read from the asyncio loop.

Connection strings are pymavlink's, checked before anything is opened so that
a typo is one clear :class:`UsageError` (exit 2), never a traceback:

- ``udp:PORT`` / ``udp:HOST:PORT`` / ``udpin:HOST:PORT``: listen like a GCS
  (``udp:14550`` binds 0.0.0.0:14550; the vehicle sends there and we answer
  the address it sends from);
- ``udpout:HOST:PORT``: send to a vehicle that listens;
- ``tcp:HOST:PORT``: connect (ArduPilot SITL: ``tcp:127.0.0.1:5760``);
- ``serial:DEVICE[:BAUD]`` or a device path ``/dev/ttyUSB0[:BAUD]``.

Reading never blocks: UDP and TCP sockets are watched with
``loop.add_reader``; serial ports are polled every 10 ms (pyserial gives no
dependable file descriptor everywhere).  Bytes that do not parse (bad CRC,
bad prefix, bad signature) come out of pymavlink as ``BAD_DATA`` messages:
they are counted and dropped, never fatal.  The vehicle's system id is learned
from the first autopilot HEARTBEAT; everything from other systems on the same
port is counted and ignored.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import io
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mavsearch.errors import UsageError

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
# Telemetry the planner never reads.  On UDP a datagram that is exactly one of
# these (PX4 and the emulator send most messages alone) is dropped before
# pymavlink decodes it: at 100x they are two thirds of all traffic.
UNUSED_MSG_IDS = frozenset({
    mavlink.MAVLINK_MSG_ID_ATTITUDE,
    mavlink.MAVLINK_MSG_ID_VFR_HUD,
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
    mavlink.MAVLINK_MSG_ID_BATTERY_STATUS,
    mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
})
_V2_MAGIC, _V2_FRAME, _V2_SIGNATURE = 0xFD, 12, 13  # header + CRC bytes; signature block


def unused_telemetry(datagram: bytes) -> bool:
    """True for a datagram holding exactly one MAVLink 2 frame of UNUSED_MSG_IDS."""
    if len(datagram) < _V2_FRAME or datagram[0] != _V2_MAGIC:
        return False
    size = _V2_FRAME + datagram[1] + (_V2_SIGNATURE if datagram[2] & 0x01 else 0)
    if len(datagram) != size:
        return False
    msg_id = datagram[7] | datagram[8] << 8 | datagram[9] << 16
    return msg_id in UNUSED_MSG_IDS

Message = Any  # a pymavlink MAVLink_message


@dataclass(frozen=True)
class Endpoint:
    """A validated connection string and what pymavlink should be given."""

    url: str  # as the user wrote it
    kind: str  # "udpin", "udpout", "tcp", "serial"
    device: str  # pymavlink's device string
    baud: int = 57600

    @property
    def pollable(self) -> bool:
        return self.kind != "serial"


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


def parse_url(url: str) -> Endpoint:
    """Validate one connection string; raises :class:`UsageError` naming it and why."""
    text = url.strip()
    if not text:
        raise UsageError("connection string is empty (expected e.g. udp:14550)")
    scheme, sep, rest = text.partition(":")
    rest = rest.removeprefix("//")  # MAVSDK style udpin://host:port
    if sep and scheme in ("udp", "udpin"):
        host, port = _host_port(url, rest, "0.0.0.0")
        return Endpoint(url, "udpin", f"udpin:{host}:{port}")
    if sep and scheme == "udpout":
        host, port = _host_port(url, rest, None)
        return Endpoint(url, "udpout", f"udpout:{host}:{port}")
    if sep and scheme == "tcp":
        host, port = _host_port(url, rest, None)
        return Endpoint(url, "tcp", f"tcp:{host}:{port}")
    if sep and scheme == "serial":
        text = rest
    elif not text.startswith("/") and not text.upper().startswith("COM"):
        raise UsageError(
            f"connection string {url!r}: unknown scheme {scheme!r} "
            "(use udp:PORT, udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT "
            "or serial:DEVICE[:BAUD])"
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
    return Endpoint(url, "serial", device, baud)


def parse_vehicles(text: str) -> list[Endpoint]:
    """``--vehicles URL[,URL...]``: every string checked, duplicates refused."""
    urls = [u for u in (p.strip() for p in text.split(",")) if u]
    if not urls:
        raise UsageError(
            "--vehicles: no connection string given (expected e.g. udp:14550,udp:14560)"
        )
    endpoints = [parse_url(u) for u in urls]
    seen: dict[str, str] = {}
    for ep in endpoints:
        if ep.device in seen:
            raise UsageError(
                f"--vehicles: {ep.url!r} and {seen[ep.device]!r} are the same connection"
            )
        seen[ep.device] = ep.url
    return endpoints


def load_signing_key(path: str | Path) -> bytes:
    """A MAVLink 2 signing key: 32 raw bytes, 64 hex digits, or a passphrase.

    A passphrase becomes SHA-256(passphrase), as MAVProxy's ``signing setup``
    does, so one key file works for both tools.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise UsageError(f"--signing-key-file {p}: cannot be read ({exc.strerror})") from None
    if len(raw) == 32:
        return raw
    text = raw.decode("utf-8", errors="replace").strip()
    if not text:
        raise UsageError(f"--signing-key-file {p}: the file is empty")
    try:
        key = bytes.fromhex(text)
        if len(key) == 32:
            return key
    except ValueError:
        pass
    return hashlib.sha256(text.encode("utf-8")).digest()


@dataclass
class LinkCounters:
    received: int = 0  # good messages from our vehicle
    garbage: int = 0  # BAD_DATA: bad CRC, bad prefix, bad signature
    foreign: int = 0  # good messages from some other system on the port
    errors: int = 0  # socket errors while reading (counted, the link stays up)
    sent: int = 0
    skipped: int = 0  # telemetry we do not use, left undecoded (UNUSED_MSG_IDS)

    @property
    def dropped(self) -> int:
        return self.garbage + self.errors


@dataclass
class VehicleLink:
    """One vehicle's connection: non-blocking reads, listeners, last-heard.

    ``listeners`` get every good message from the vehicle's system, in order
    of arrival.  ``last_heard`` is the wall-clock (monotonic) time of the
    last HEARTBEAT: link loss is a wall-clock matter (a vehicle that stops
    talking stops its clock too), everything mission-related uses
    :attr:`vehicle_time_s`, the vehicle's own ``time_boot_ms``.
    """

    endpoint: Endpoint
    signing_key: bytes | None = None
    sysid: int | None = None
    counters: LinkCounters = field(default_factory=LinkCounters)
    listeners: list[Callable[[Message], None]] = field(default_factory=list)
    heartbeat: Message | None = None
    last_heard: float | None = None
    vehicle_time_s: float = 0.0
    _vehicle_time_wall: float = 0.0
    _conn: Any = None
    _loop: asyncio.AbstractEventLoop | None = None
    _poller: asyncio.Task[None] | None = None
    _first_heartbeat: asyncio.Event = field(default_factory=asyncio.Event)

    @property
    def url(self) -> str:
        return self.endpoint.url

    def open(self) -> None:
        """Open the connection and start reading it from the running loop."""
        ep = self.endpoint
        try:
            # pymavlink prints its TCP retries; the user gets our one line instead.
            with contextlib.redirect_stdout(io.StringIO()):
                self._conn = mavutil.mavlink_connection(
                    ep.device,
                    baud=ep.baud,
                    source_system=GCS_SYSID,
                    source_component=GCS_COMPID,
                    dialect="common",
                    autoreconnect=ep.kind == "tcp",
                    retries=1,
                )
        except OSError as exc:
            raise UsageError(f"cannot open {ep.url!r}: {exc.strerror or exc}") from None
        except Exception as exc:  # pymavlink raises plain exceptions for bad devices
            raise UsageError(f"cannot open {ep.url!r}: {exc}") from None
        if self.signing_key is not None:
            # Unsigned messages from the vehicle are accepted: telemetry may
            # legitimately come unsigned; what we send is always signed.
            self._conn.setup_signing(
                self.signing_key, sign_outgoing=True, allow_unsigned_callback=lambda *_: True
            )
        if isinstance(self._conn, mavutil.mavudp):
            self._skip_unused_telemetry(self._conn)
        self._loop = asyncio.get_running_loop()
        if ep.pollable:
            self._loop.add_reader(self._conn.fd, self._drain)
        else:
            self._poller = self._loop.create_task(self._poll())

    def _skip_unused_telemetry(self, conn: Any) -> None:
        """Wrap the UDP socket's read so that unused telemetry never reaches the parser."""
        read = conn.recv

        def recv(n: int | None = None) -> Any:
            # Bounded like _drain: a flood of skipped datagrams yields to the other links.
            for _ in range(MAX_MESSAGES_PER_WAKEUP):
                data = read(n)
                if not data or not unused_telemetry(data):
                    return data
                self.counters.skipped += 1
            return b""

        conn.recv = recv

    async def _poll(self) -> None:
        while True:
            self._drain()
            await asyncio.sleep(SERIAL_POLL_S)

    def _drain(self) -> None:
        for _ in range(MAX_MESSAGES_PER_WAKEUP):
            try:
                msg = self._conn.recv_msg()
            except Exception:  # a broken datagram or a reset socket: count, keep going
                self.counters.errors += 1
                return
            if msg is None:
                return
            self._dispatch(msg)

    def _dispatch(self, msg: Message) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            self.counters.garbage += 1
            return
        src = msg.get_srcSystem()
        if self.sysid is None:
            if (
                mtype == "HEARTBEAT"
                and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                and src != GCS_SYSID
            ):
                self.sysid = src
            else:
                self.counters.foreign += 1
                return
        if src != self.sysid:
            self.counters.foreign += 1
            return
        self.counters.received += 1
        now = time.monotonic()
        if mtype == "HEARTBEAT" and msg.get_srcComponent() == AUTOPILOT_COMPID:
            self.heartbeat = msg
            self.last_heard = now
            self._first_heartbeat.set()
        boot_ms = getattr(msg, "time_boot_ms", None)
        if isinstance(boot_ms, int) and mtype != "TUNNEL":
            t = boot_ms / 1000.0
            if t >= self.vehicle_time_s or t < self.vehicle_time_s - 60.0:  # a reboot resets it
                self.vehicle_time_s = t
                self._vehicle_time_wall = now
        for listener in list(self.listeners):
            listener(msg)

    async def wait_heartbeat(self, timeout_s: float) -> bool:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._first_heartbeat.wait(), timeout_s)
        return self._first_heartbeat.is_set()

    def silent_for(self) -> float:
        """Wall seconds since the last heartbeat (inf before the first)."""
        return float("inf") if self.last_heard is None else time.monotonic() - self.last_heard

    def send(self, msg: Message) -> None:
        """Pack (our sysid/compid, sequence, signature) and write; never raises."""
        try:
            self._conn.mav.send(msg)
            self.counters.sent += 1
        except Exception:
            self.counters.errors += 1

    @property
    def mav(self) -> Any:
        """pymavlink's MAVLink object, for its ``*_encode`` helpers."""
        return self._conn.mav

    def close(self) -> None:
        if self._conn is None:
            return
        if self._poller is not None:
            self._poller.cancel()
        elif self._loop is not None:
            with contextlib.suppress(Exception):
                self._loop.remove_reader(self._conn.fd)
        with contextlib.suppress(Exception):
            self._conn.close()
        self._conn = None
