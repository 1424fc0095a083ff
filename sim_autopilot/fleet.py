"""N vehicles on one asyncio event loop, each on its own UDP socket.

Vehicle i (1-based) binds ``vehicle_port_base + i - 1`` (or an ephemeral port)
and sends to its ground side at ``gcs_host:gcs_port_base + port_step*(i-1)``,
the way PX4 SITL sends to a GCS on 14550, and it keeps sending there; it
also sends to every ground station that sent it an authentic message
recently (``Link.destinations``), so a second GCS on the vehicle's port and
the planner listening on the ground port are both served, as a MAVLink
router serves its endpoints.  The data path is
sans-IO around one socket per vehicle::

    datagram -> Link.receive -> Vehicle.handle -> Link.send -> socket (now or later)

A tick loop advances every vehicle to ``clock.now()`` (vehicle time) every
``tick_s`` of wall time, or sooner when an extension (camera frame, scheduled
fault) or a delayed datagram falls due.  No threads: one loop does all I/O.

Extensions (the links engineer's camera, radio, fault schedule) are objects
with ``on_tick(now)`` and optionally ``next_due() -> float | None`` and
``install()``; they talk to the fleet through :meth:`Fleet.emit`,
:meth:`Fleet.kill` and :meth:`Fleet.now`.
"""

from __future__ import annotations

import asyncio
import contextlib
import heapq
import logging
import math
import socket
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

from pymavlink.dialects.v20 import common as M

from sim_autopilot import wire
from sim_autopilot.clock import SimClock
from sim_autopilot.links import Link
from sim_autopilot.vehicle import Vehicle

log = logging.getLogger("sim_autopilot.fleet")

MAX_VEHICLE_STEP_S = 0.5  # the tick loop never lets vehicle time jump more than this
MIN_TICK_WALL_S = 0.002


@dataclass(frozen=True)
class Endpoint:
    sysid: int
    host: str
    port: int  # the vehicle's own UDP port
    gcs_host: str
    gcs_port: int  # where it always sends (and to whoever talks to it)

    def describe(self) -> str:
        return (
            f"vehicle {self.sysid}: sysid {self.sysid} udp {self.host}:{self.port} "
            f"-> gcs udp {self.gcs_host}:{self.gcs_port}"
        )


@dataclass
class FleetStats:
    ticks: int = 0
    datagrams_in: int = 0
    datagrams_out: int = 0
    socket_errors: int = 0  # e.g. ICMP port unreachable while no GCS listens
    silent_drops: int = 0  # datagrams a dead vehicle would have sent
    errors: int = 0  # a message or tick the emulator could not process (logged, never fatal)


class _VehicleSocket(asyncio.DatagramProtocol):
    def __init__(self, fleet: Fleet, index: int, sock: socket.socket) -> None:
        self.fleet = fleet
        self.index = index
        self.sock = sock  # sent on directly while the transport has no backlog
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.fleet._on_datagram(self.index, data, addr)

    def error_received(self, exc: Exception) -> None:
        self.fleet.stats.socket_errors += 1


def _factory(proto: _VehicleSocket) -> Callable[[], _VehicleSocket]:
    return lambda: proto


class Fleet:
    """See the module docstring.  ``vehicles[i]`` and ``links[i]`` belong together."""

    def __init__(
        self,
        vehicles: Sequence[Vehicle],
        links: Sequence[Link],
        *,
        gcs_host: str = "127.0.0.1",
        gcs_port_base: int = 14550,
        port_step: int = 10,
        vehicle_port_base: int | None = None,
        clock: SimClock,
        bind_host: str | None = None,
        tick_s: float = 0.02,
    ) -> None:
        if len(vehicles) != len(links):
            raise ValueError("one link per vehicle")
        self.vehicles = list(vehicles)
        self.links = list(links)
        self.clock = clock
        self.gcs_host = gcs_host
        self.gcs_ports = [gcs_port_base + port_step * i for i in range(len(vehicles))]
        self.vehicle_port_base = vehicle_port_base
        self.bind_host = bind_host or ("127.0.0.1" if gcs_host.startswith("127.") else "0.0.0.0")
        self.tick_s = tick_s
        self.peers: list[tuple[str, int]] = [(gcs_host, p) for p in self.gcs_ports]
        self.extensions: list[Any] = []
        self.stats = FleetStats()
        self._by_sysid = {v.sysid: i for i, v in enumerate(self.vehicles)}
        self._sockets: list[_VehicleSocket] = []
        self._delayed: list[tuple[float, int, int, bytes]] = []  # (due, seq, index, datagram)
        self._delayed_seq = 0
        self._task: asyncio.Task[None] | None = None
        self._running = False

    # ------------------------------------------------------------ API for extensions and tests

    def now(self) -> float:
        return self.clock.now()

    def vehicle(self, sysid: int) -> Vehicle:
        return self.vehicles[self._by_sysid[sysid]]

    def link(self, sysid: int) -> Link:
        return self.links[self._by_sysid[sysid]]

    @property
    def vehicles_by_sysid(self) -> dict[int, Vehicle]:
        return {v.sysid: v for v in self.vehicles}

    @property
    def links_by_sysid(self) -> dict[int, Link]:
        return {v.sysid: link for v, link in zip(self.vehicles, self.links, strict=True)}

    def add_extension(self, ext: Any) -> None:
        self.extensions.append(ext)
        install = getattr(ext, "install", None)
        if install is not None:
            install()

    def emit(self, sysid: int, msg: wire.Outgoing, now: float) -> int:
        """Send ``msg`` from vehicle ``sysid`` to its ground side; datagrams scheduled."""
        return self._send(self._by_sysid[sysid], msg, now)

    def kill(self, sysid: int, now: float | None = None) -> None:
        """Vehicle failure: it falls and its socket goes silent for good."""
        i = self._by_sysid[sysid]
        self.vehicles[i].kill(self.clock.now() if now is None else now)
        # What it had in flight (latency faults) never leaves either.
        self._delayed = [d for d in self._delayed if d[2] != i]
        heapq.heapify(self._delayed)

    def endpoints(self) -> list[Endpoint]:
        out = []
        for i, v in enumerate(self.vehicles):
            sock = self._sockets[i] if i < len(self._sockets) else None
            port = sock.transport.get_extra_info("sockname")[1] if sock and sock.transport else 0
            out.append(
                Endpoint(v.sysid, self.bind_host, int(port), self.gcs_host, self.gcs_ports[i])
            )
        return out

    # ------------------------------------------------------------ life cycle

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        for i in range(len(self.vehicles)):
            port = 0 if self.vehicle_port_base is None else self.vehicle_port_base + i
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                sock.bind((self.bind_host, port))
            except OSError:
                sock.close()
                raise
            sock.setblocking(False)
            proto = _VehicleSocket(self, i, sock)
            await loop.create_datagram_endpoint(_factory(proto), sock=sock)
            self._sockets.append(proto)
        self._running = True
        self._task = asyncio.create_task(self._run(), name="sim_autopilot.fleet")

    async def stop(self) -> None:
        self._running = False
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        for s in self._sockets:
            if s.transport is not None:
                s.transport.close()
        self._sockets = []

    async def _run(self) -> None:
        while self._running:
            now = self.clock.now()
            self.step(now)
            await asyncio.sleep(self._sleep_wall(now))

    def _sleep_wall(self, now: float) -> float:
        speed = self.clock.speed
        wall = min(self.tick_s, MAX_VEHICLE_STEP_S / speed)
        due = self._next_due()
        if due is not None:
            wall = min(wall, (due - now) / speed)
        return max(MIN_TICK_WALL_S, wall)

    def _extensions_due(self) -> float | None:
        times = []
        for ext in self.extensions:
            nd = getattr(ext, "next_due", None)
            t = nd() if nd is not None else None
            if t is not None:
                times.append(t)
        return min(times) if times else None

    def _next_due(self) -> float | None:
        times = [self._delayed[0][0]] if self._delayed else []
        t = self._extensions_due()
        if t is not None:
            times.append(t)
        for link in self.links:
            t = link.next_inbound_due()
            if t is not None:
                times.append(t)
        return min(times) if times else None

    # ------------------------------------------------------------ the data path

    def step(self, now: float) -> None:
        """Advance everything to vehicle time ``now`` (the tick loop calls this)."""
        self.stats.ticks += 1
        # A vehicle with nothing due is left where it is (Vehicle.due), unless an
        # extension acts now: a camera frame is taken where the vehicle is at its time.
        ext_due = self._extensions_due()
        every = ext_due is not None and ext_due <= now
        for i, (v, link) in enumerate(zip(self.vehicles, self.links, strict=True)):
            for msg in link.poll(now):  # ground datagrams latency held back, now due
                self._handle(i, msg, now)
            if not (every or v.due(now)):
                continue
            try:
                out = v.advance(now)
            except Exception:
                self._error("tick of vehicle %d", v.sysid)
                continue
            self._send_all(i, out, now)
        for ext in self.extensions:
            try:
                ext.on_tick(now)
            except Exception:
                self._error("extension %r", ext)
        self._flush(now)

    def _error(self, what: str, *args: object) -> None:
        """A bug must not stop the fleet: log it (the first few in full) and count it."""
        self.stats.errors += 1
        if self.stats.errors <= 5:
            log.exception("sim_autopilot: error in " + what, *args)

    def _handle(self, index: int, msg: M.MAVLink_message, now: float) -> None:
        try:
            replies = self.vehicles[index].handle(msg, now)
        except Exception:
            self._error("handling %s for vehicle %d", msg.get_type(), self.vehicles[index].sysid)
            return
        self._send_all(index, replies, now)

    def _on_datagram(self, index: int, data: bytes, addr: tuple[str, int]) -> None:
        self.stats.datagrams_in += 1
        v = self.vehicles[index]
        if not v.alive:
            return  # a dead vehicle hears nothing
        now = self.clock.now()
        # Every recent ground station is served; the link decides who they are.
        for msg in self.links[index].receive(data, now, source=addr):
            self._handle(index, msg, now)

    def _send_all(self, index: int, msgs: list[wire.Outgoing], now: float) -> None:
        for msg in msgs:
            self._send(index, msg, now)

    def _send(self, index: int, msg: wire.Outgoing, now: float) -> int:
        if not self.vehicles[index].alive:
            self.stats.silent_drops += 1
            return 0
        sent = 0
        try:
            datagrams = self.links[index].send(msg, now)
        except Exception:  # e.g. a field out of its wire range
            name = msg[0].name if type(msg) is tuple else msg.get_type()  # type: ignore[union-attr]
            self._error("packing %s of vehicle %d", name, self.vehicles[index].sysid)
            return 0
        for due, data in datagrams:
            if due <= now:
                self._sendto(index, data, now)
            else:
                heapq.heappush(self._delayed, (due, self._delayed_seq, index, data))
                self._delayed_seq += 1
            sent += 1
        return sent

    def _flush(self, now: float) -> None:
        delayed = self._delayed
        while delayed and delayed[0][0] <= now:
            _, _, index, data = heapq.heappop(delayed)
            if self.vehicles[index].alive:
                self._sendto(index, data, now)

    def _sendto(self, index: int, data: bytes, now: float) -> None:
        if index >= len(self._sockets):
            return
        vs = self._sockets[index]
        transport = vs.transport
        if transport is None or transport.is_closing():
            return
        # The configured ground address is served always, as a router's static
        # endpoint: a ground station listening there (fly's udpin) hears the vehicle
        # whoever else talked to it first.
        heard = self.links[index].destinations(now)
        static = self.peers[index]
        stats = self.stats
        for address in heard if static in heard else [static, *heard]:
            try:
                # The socket itself (asyncio's sendto costs as much again in Python);
                # the transport queues what the kernel would not take, and then
                # everything after it, so the order holds.
                if transport.get_write_buffer_size():
                    transport.sendto(data, address)
                else:
                    try:
                        vs.sock.sendto(data, address)
                    except BlockingIOError:
                        transport.sendto(data, address)
            except OSError:
                stats.socket_errors += 1
                continue
            stats.datagrams_out += 1


async def run_fleet(
    fleet: Fleet,
    *,
    stop: asyncio.Event | None = None,
    announce: Any = print,
    duration_s: float | None = None,
) -> None:
    """Run until SIGINT/SIGTERM, ``stop`` is set or ``duration_s`` of wall time passed."""
    import signal

    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    await fleet.start()
    try:
        for ep in fleet.endpoints():
            announce(ep.describe())
        announce(f"ready: {len(fleet.vehicles)} vehicles at {fleet.clock.speed:g}x")
        if duration_s is not None and math.isfinite(duration_s):
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), duration_s)
        else:
            await stop.wait()
    finally:
        await fleet.stop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
