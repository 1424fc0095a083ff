"""``sim-autopilot MISSION --attach URL[,URL...]``: our camera and radio as the payload of
real vehicles, the way a companion computer rides on an autopilot's MAVLink link.

Each URL reaches one real (or SITL) autopilot: ``tcp:HOST:PORT`` (ArduPilot SITL:
``tcp:127.0.0.1:5760``), ``udpin:HOST:PORT`` (listen where the autopilot sends, PX4
SITL: ``udpin:127.0.0.1:14540``) or ``udpout:HOST:PORT``.  Vehicle i (1-based, in
the order given) is routed to a ground side on UDP ``gcs_host:gcs_port_base +
(i-1)*port_step``, exactly where the emulator's own vehicle i would send (fly
listens there as for the emulator).  Everything passes through unchanged (raw
frames, signatures intact) except what belongs to our payload:

- **Camera** (docs/protocol.md, CAMERA_FRAME): a MAVLink camera component
  (component id 100, HEARTBEAT type CAMERA) on the vehicle's own system id.
  MAV_CMD_IMAGE_START/STOP_CAPTURE from the ground are answered by it (ACK from
  component 100) and never reach the autopilot.  Frame n is due at the
  vehicle's time ``start + n * interval`` (its own ``time_boot_ms``, followed
  between samples at the measured rate); its cell is where the vehicle last
  *reported* itself (GLOBAL_POSITION_INT) and its detections are the world
  model's ``World.observe(i, n, footprint)`` with i the vehicle's place in the
  list, as in the emulator and ``mavsearch simulate``.
- **Radio** (RADIO_TX -> RADIO_RX): a RADIO_TX TUNNEL from vehicle i's ground
  side is delivered to the ground side of every other attached vehicle within
  R(t) of i's reported position (sim_autopilot.radio.Radio); R(t) runs on the
  clock of the vehicle whose camera started first.

Garbage on either side is dropped and counted; a vehicle silent for
``SILENT_S`` wall seconds takes no frames until it is heard again.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import signal
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.errors import UsageError
from mavsearch.geo import GridGeo
from mavsearch.protocol import RADIO_TX
from mavsearch.scenario import Scenario
from mavsearch.world import World
from sim_autopilot.camera import MAV_CMD_IMAGE_START_CAPTURE, MAV_CMD_IMAGE_STOP_CAPTURE, Camera
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.radio import Radio

CAMERA_COMPID = mavlink2.MAV_COMP_ID_CAMERA  # 100
AUTOPILOT_COMPID = 1
SILENT_S = 3.0  # wall seconds without the autopilot's heartbeat: no frames meanwhile
TICK_S = 0.01  # wall: frames are stamped with their due time, so this only bounds latency
CAMERA_COMMANDS = (MAV_CMD_IMAGE_START_CAPTURE, MAV_CMD_IMAGE_STOP_CAPTURE)
TIMED = ("GLOBAL_POSITION_INT", "ATTITUDE", "SYSTEM_TIME", "LOCAL_POSITION_NED")
# What the payload reads from the autopilot; on UDP a datagram that is one MAVLink 2
# frame of anything else is forwarded as it came, undecoded: PX4's onboard link sends
# about 2000 messages a second per vehicle at x5, and decoding them all kept this
# process so busy that its socket overflowed and COMMAND_ACKs to the ground were lost.
READ_IDS = frozenset({mavlink2.MAVLINK_MSG_ID_HEARTBEAT, mavlink2.MAVLINK_MSG_ID_SYSTEM_TIME,
                      mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT})
RCVBUF_BYTES = 4 << 20  # a second or more of that traffic while the process is starved
DRAIN_MAX = 256  # datagrams read per wake-up


@dataclass(frozen=True)
class Target:
    url: str
    kind: str  # "tcp", "udpin", "udpout"
    host: str
    port: int


def parse_targets(text: str) -> list[Target]:
    """``--attach`` value -> targets; UsageError naming the bad one."""
    out = []
    for url in (u.strip() for u in text.split(",")):
        scheme, _, rest = url.partition(":")
        host, _, port_s = rest.rpartition(":")
        kind = {"tcp": "tcp", "udp": "udpin", "udpin": "udpin", "udpout": "udpout"}.get(scheme)
        if kind is None or not host or not port_s.isdigit() or not 0 < int(port_s) < 65536:
            raise UsageError(f"--attach {url!r}: expected tcp:HOST:PORT, udpin:HOST:PORT or "
                             "udpout:HOST:PORT (e.g. tcp:127.0.0.1:5760)")
        out.append(Target(url, kind, host, int(port_s)))
    return out


class VehicleClock:
    """A vehicle's ``time_boot_ms`` followed between samples at its measured rate (speed-up)."""

    def __init__(self) -> None:
        self.first: tuple[float, float] | None = None  # (wall, vehicle)
        self.last: tuple[float, float] | None = None
        self.rate = 1.0

    def sample(self, vehicle_s: float, wall: float) -> None:
        if self.last is not None and vehicle_s < self.last[1] - 60.0:
            self.first = self.last = None  # a reboot: start over
        if self.last is not None and vehicle_s < self.last[1]:
            return  # older than what we have (another stream's late sample)
        if self.first is None:
            self.first = (wall, vehicle_s)
        elif wall - self.first[0] > 1.0 and vehicle_s > self.first[1]:
            self.rate = (vehicle_s - self.first[1]) / (wall - self.first[0])
        self.last = (wall, vehicle_s)

    def now(self, wall: float | None = None) -> float | None:
        if self.last is None:
            return None
        wall = time.monotonic() if wall is None else wall
        return self.last[1] + (wall - self.last[0]) * self.rate


@dataclass
class Counters:
    up_messages: int = 0  # autopilot -> ground, forwarded
    down_messages: int = 0  # ground -> autopilot, forwarded
    camera_commands: int = 0
    radio_tx: int = 0
    garbage_up: int = 0
    garbage_down: int = 0


@dataclass
class AttachedVehicle:
    """One real vehicle as our payload sees it: what its camera and radio need."""

    number: int  # 1-based place in --attach
    target: Target
    sysid: int | None = None
    lat: float = math.nan
    lon: float = math.nan
    last_heard: float | None = None
    clock: VehicleClock = field(default_factory=VehicleClock)
    command_hooks: dict[int, Callable[[Any, float], int]] = field(default_factory=dict)
    tunnel_hook: Callable[[Any, float], None] | None = None
    counters: Counters = field(default_factory=Counters)

    @property
    def alive(self) -> bool:
        return (self.last_heard is not None and math.isfinite(self.lat)
                and time.monotonic() - self.last_heard < SILENT_S)


class Route:
    """Vehicle i's two sockets: to its autopilot and to its ground side."""

    def __init__(self, payload: Payload, vehicle: AttachedVehicle, ground: tuple[str, int],
                 own_port: int) -> None:
        self.payload = payload
        self.vehicle = vehicle
        self.ground = ground
        self.ground_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.ground_sock.setblocking(False)
        _big_buffer(self.ground_sock)
        self.ground_sock.bind(("0.0.0.0", own_port))
        self.up_sock: socket.socket | None = None
        self.up_peer: tuple[str, int] | None = None  # where the autopilot is (UDP)
        self.up_parser = _parser()
        self.down_parser = _parser()
        self.camera_mav = mavlink2.MAVLink(None, srcSystem=0, srcComponent=CAMERA_COMPID)

    @property
    def own_port(self) -> int:
        return int(self.ground_sock.getsockname()[1])

    async def open(self, loop: asyncio.AbstractEventLoop, timeout_s: float) -> None:
        t = self.vehicle.target
        if t.kind == "tcp":
            deadline = time.monotonic() + timeout_s
            while True:  # a SITL may still be starting: retry until it listens
                sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
                sock.setblocking(False)
                try:
                    await asyncio.wait_for(loop.sock_connect(sock, (t.host, t.port)), 2.0)
                    break
                except (OSError, TimeoutError):
                    sock.close()
                    if time.monotonic() > deadline:
                        raise UsageError(f"--attach {t.url}: nothing accepts a TCP connection "
                                         f"there within {timeout_s:g} s") from None
                    await asyncio.sleep(0.5)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        else:
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            _big_buffer(sock)
            if t.kind == "udpin":
                try:
                    sock.bind((t.host, t.port))
                except OSError as exc:
                    raise UsageError(f"--attach {t.url}: cannot listen there "
                                     f"({exc.strerror})") from None
            else:
                self.up_peer = (t.host, t.port)
        self.up_sock = sock
        loop.add_reader(sock.fileno(), self._read_up)
        loop.add_reader(self.ground_sock.fileno(), self._read_down)

    def close(self, loop: asyncio.AbstractEventLoop) -> None:
        for sock in (self.up_sock, self.ground_sock):
            if sock is None:
                continue
            with contextlib.suppress(Exception):
                loop.remove_reader(sock.fileno())
            sock.close()

    # ------------------------------------------------------------ autopilot -> ground

    def _read_up(self) -> None:
        assert self.up_sock is not None
        if self.vehicle.target.kind == "tcp":
            try:
                data = self.up_sock.recv(65536)
            except OSError:  # incl. BlockingIOError, InterruptedError
                return
            if not data:  # the autopilot closed: stop reading, stay up for the rest
                asyncio.get_running_loop().remove_reader(self.up_sock.fileno())
                return
            self._up_bytes(data)
            return
        for _ in range(DRAIN_MAX):  # a UDP burst: read it all now, not one per wake-up
            try:
                data, peer = self.up_sock.recvfrom(65536)
            except OSError:
                return
            if self.vehicle.target.kind == "udpin":
                self.up_peer = peer
            msgid = _lone_v2_frame_id(data)
            if msgid is not None and msgid not in READ_IDS:
                self._send_ground(data)  # nothing of ours in it: on as it came
                self.vehicle.counters.up_messages += 1
            else:
                self._up_bytes(data)

    def _up_bytes(self, data: bytes) -> None:
        for msg in self._parse(self.up_parser, data, up=True):
            self._from_autopilot(msg)
            self._send_ground(msg.get_msgbuf())
            self.vehicle.counters.up_messages += 1

    def _from_autopilot(self, msg: Any) -> None:
        v = self.vehicle
        src, comp, mtype = msg.get_srcSystem(), msg.get_srcComponent(), msg.get_type()
        if mtype == "HEARTBEAT" and comp == AUTOPILOT_COMPID and \
                msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID:
            if v.sysid is None:
                v.sysid = src
                self.camera_mav.srcSystem = src
                self.payload.identified(v)
            if src == v.sysid:
                v.last_heard = time.monotonic()
        if src != v.sysid or comp != AUTOPILOT_COMPID:
            return
        if mtype in TIMED:
            v.clock.sample(msg.time_boot_ms / 1000.0, time.monotonic())
        if mtype == "GLOBAL_POSITION_INT" and not (msg.lat == 0 and msg.lon == 0):
            v.lat, v.lon = msg.lat / 1e7, msg.lon / 1e7

    def _send_ground(self, data: bytes) -> None:
        with contextlib.suppress(OSError):
            self.ground_sock.sendto(data, self.ground)

    def send_ours(self, msg: Any) -> int:
        """Pack one of our payload's messages (camera component) to the ground side."""
        if self.vehicle.sysid is None:
            return 0
        mav = self.camera_mav
        self._send_ground(msg.pack(mav))
        mav.seq = (mav.seq + 1) % 256  # pack() leaves the sequence to its caller
        return 1

    # ------------------------------------------------------------ ground -> autopilot

    def _read_down(self) -> None:
        try:
            data, _peer = self.ground_sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError, OSError):
            return
        for msg in self._parse(self.down_parser, data, up=False):
            if not self._for_payload(msg):
                self._send_up(msg.get_msgbuf())
                self.vehicle.counters.down_messages += 1

    def _for_payload(self, msg: Any) -> bool:
        """Handle what is ours (camera commands, radio); True if it must not go on."""
        v = self.vehicle
        mtype = msg.get_type()
        if mtype in ("COMMAND_LONG", "COMMAND_INT") and msg.command in CAMERA_COMMANDS \
                and msg.target_system in (0, v.sysid):
            v.counters.camera_commands += 1
            hook = v.command_hooks.get(msg.command)
            now = v.clock.now()
            result = mavlink2.MAV_RESULT_UNSUPPORTED if hook is None or now is None \
                else hook(msg, now)
            self.send_ours(mavlink2.MAVLink_command_ack_message(
                msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))
            return True
        if mtype == "TUNNEL" and msg.payload_type == RADIO_TX:
            v.counters.radio_tx += 1
            self.payload.radio_tx(v, msg)
            return True
        return False

    def _send_up(self, data: bytes) -> None:
        if self.up_sock is None:
            return
        with contextlib.suppress(OSError):
            if self.vehicle.target.kind == "tcp":
                self.up_sock.send(data)
            elif self.up_peer is not None:
                self.up_sock.sendto(data, self.up_peer)

    def _parse(self, parser: Any, data: bytes, *, up: bool) -> list[Any]:
        out = []
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # a frame pymavlink cannot even frame: count, keep going
            msgs = []
            self._garbage(up)
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self._garbage(up)
            else:
                out.append(m)
        return out

    def _garbage(self, up: bool) -> None:
        if up:
            self.vehicle.counters.garbage_up += 1
        else:
            self.vehicle.counters.garbage_down += 1


def _big_buffer(sock: socket.socket) -> None:
    """Ask for RCVBUF_BYTES of receive buffer (the kernel caps it at net.core.rmem_max)."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)


def _lone_v2_frame_id(data: bytes) -> int | None:
    """The message id of a datagram that is exactly one MAVLink 2 frame, else None."""
    if len(data) < 12 or data[0] != 0xFD:
        return None
    size = 12 + data[1] + (13 if data[2] & 0x01 else 0)  # header + CRC, signature
    if len(data) != size:
        return None
    return data[7] | data[8] << 8 | data[9] << 16


def _parser() -> Any:
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True  # bad bytes become BAD_DATA, never an exception
    return mav


class Payload:
    """The camera on each attached vehicle and the radio between them."""

    def __init__(self, scenario: Scenario, targets: list[Target], *, gcs_host: str,
                 gcs_port_base: int, port_step: int, vehicle_port_base: int | None = None,
                 seed: int = 0, radio_range_m: float | None = None, camera: bool = True,
                 announce: Callable[[str], None] = print) -> None:
        self.scenario = scenario
        self.announce = announce
        self.camera_on = camera
        self.world = World(scenario, seed)
        self.geo = GridGeo.from_area(scenario.area)
        self.clock = MissionClock()
        self.first_camera: AttachedVehicle | None = None
        self.vehicles = [AttachedVehicle(i + 1, t) for i, t in enumerate(targets)]
        self.routes = [
            Route(self, v, (gcs_host, gcs_port_base + i * port_step),
                  0 if vehicle_port_base is None else vehicle_port_base + i)
            for i, v in enumerate(self.vehicles)]
        self.cameras: dict[int, Camera] = {}
        if radio_range_m is not None:
            fixed = float(radio_range_m)
            range_at: Callable[[float], float] = lambda _t: fixed  # noqa: E731
        else:
            range_at = scenario.range_at
        self.radio = Radio({}, self._radio_emit, range_at=range_at, mission_clock=self.clock)

    # camera emits by vehicle number (the world's vehicle), the radio by system id
    def _camera_emit(self, number: int, msg: Any, _now: float) -> int:
        return self.routes[number - 1].send_ours(msg)

    def _radio_emit(self, sysid: int, msg: Any, _now: float) -> int:
        for r in self.routes:
            if r.vehicle.sysid == sysid:
                return r.send_ours(msg)
        return 0

    def identified(self, v: AttachedVehicle) -> None:
        """First autopilot heartbeat of vehicle v: its camera and radio come up."""
        assert v.sysid is not None
        others = [o.sysid for o in self.vehicles if o is not v and o.sysid is not None]
        if v.sysid in others:
            self.announce(f"warning: vehicle {v.number} ({v.target.url}) has system id "
                          f"{v.sysid}, as another attached vehicle: give each its own MAV_SYS_ID")
        if self.camera_on:
            area = self.scenario.area
            cam = Camera(v.number, v, self._camera_emit, geo=self.geo,
                         grid_size=(area.width, area.height),
                         footprint_radius=self.scenario.sensor.footprint_radius,
                         world=self.world, default_interval_s=self.scenario.step_s,
                         mission_clock=self.clock)
            cam.install()
            start = v.command_hooks[MAV_CMD_IMAGE_START_CAPTURE]

            def start_first(msg: Any, now: float, start: Any = start) -> int:
                result = start(msg, now)
                if result == mavlink2.MAV_RESULT_ACCEPTED and self.first_camera is None:
                    self.first_camera = v  # R(t) follows this vehicle's clock
                return int(result)

            v.command_hooks[MAV_CMD_IMAGE_START_CAPTURE] = start_first
            self.cameras[v.number] = cam
        self.radio.add_vehicle(v.sysid, v)
        self.announce(f"vehicle {v.number}: sysid {v.sysid} on {v.target.url}")

    def radio_tx(self, v: AttachedVehicle, msg: Any) -> None:
        ref = self.first_camera or v
        now = ref.clock.now()
        if v.sysid is not None and now is not None:
            self.radio.on_tunnel(v.sysid, msg, now)

    def tick(self) -> None:
        wall = time.monotonic()
        for v in self.vehicles:
            cam = self.cameras.get(v.number)
            now = v.clock.now(wall)
            if cam is not None and now is not None:
                cam.on_tick(now)

    def heartbeat(self) -> None:
        hb = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_CAMERA, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE, 3)
        for r in self.routes:
            if self.camera_on and r.vehicle.alive:
                r.send_ours(hb)

    def counters(self) -> dict[str, Any]:
        return {
            "vehicles": [{"number": v.number, "sysid": v.sysid, **vars(v.counters),
                          "frames": self.cameras[v.number].counters.frames
                          if v.number in self.cameras else 0} for v in self.vehicles],
            "radio": self.radio.counters.as_dict(),
        }


async def run_attach(payload: Payload, *, connect_timeout_s: float = 60.0,
                     duration_s: float | None = None, stop: asyncio.Event | None = None) -> None:
    """Route and serve until SIGINT/SIGTERM, ``stop`` or ``duration_s`` (wall)."""
    loop = asyncio.get_running_loop()
    stop = stop or asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, stop.set)
    try:
        await asyncio.gather(*(r.open(loop, connect_timeout_s) for r in payload.routes))
        for r in payload.routes:
            payload.announce(f"vehicle {r.vehicle.number}: {r.vehicle.target.url} <-> gcs udp "
                             f"{r.ground[0]}:{r.ground[1]} (from udp port {r.own_port})")
        payload.announce(f"ready: {len(payload.routes)} vehicles attached")
        t0 = last_hb = time.monotonic()
        while not stop.is_set():
            payload.tick()
            now = time.monotonic()
            if now - last_hb >= 1.0:
                payload.heartbeat()
                last_hb = now
            if duration_s is not None and now - t0 >= duration_s:
                break
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), TICK_S)
    finally:
        for r in payload.routes:
            r.close(loop)
        for sig in (signal.SIGINT, signal.SIGTERM):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.remove_signal_handler(sig)
