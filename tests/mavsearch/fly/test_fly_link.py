"""fly's link on real loopback sockets: several vehicles on one UDP port, TCP reset and
reconnect, a slow TCP peer that must not hold up the others, garbage, duplicate system ids.

The vehicles are the emulator's sans-IO ones (sim_autopilot Vehicle/Fleet) run in the
test's own event loop, so the test sees both sides; the TCP peer is a small asyncio
server that speaks MAVLink with pymavlink as codec, as an ArduPilot SITL port would.
Two flights end to end: the demo with all vehicles on one ground port, and one with
vehicle 1 behind a TCP relay that resets mid-search.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import os
import socket
import struct
import subprocess
import sys
import time
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import free_port_base

from mavsearch.errors import UsageError
from mavsearch.fly import link as link_module
from mavsearch.fly.link import (
    LinkHub,
    VehicleLink,
    check_distinct_systems,
    mavlink,
    parse_url,
    parse_vehicles,
)
from sim_autopilot import cli as emu_cli
from sim_autopilot.clock import SimClock
from sim_autopilot.fleet import Fleet
from sim_autopilot.links import Link
from sim_autopilot.vehicle import Vehicle

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"
WAIT_S = 60.0  # generous: what is awaited is a count of messages, never a duration


async def until(cond: Callable[[], bool], what: str, timeout: float = WAIT_S) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


@contextlib.asynccontextmanager
async def fleet(n: int, gcs_port: int, *, port_step: int = 0, sysids: list[int] | None = None,
                speed: float = 20.0, vehicle_port: int | None = None) -> AsyncIterator[Fleet]:
    """n emulated PX4 vehicles in this loop, all sending to ``gcs_port`` (port_step 0)."""
    clock = SimClock(speed)
    configs = emu_cli.vehicle_configs(None, n)
    if sysids is not None:
        configs = [dataclasses.replace(c, sysid=s) for c, s in zip(configs, sysids, strict=True)]
    vehicles = [Vehicle(c, clock.now()) for c in configs]
    f = Fleet(vehicles, [Link(c.sysid) for c in configs], gcs_port_base=gcs_port,
              port_step=port_step, clock=clock, vehicle_port_base=vehicle_port)
    await f.start()
    try:
        yield f
    finally:
        await f.stop()


def open_links(urls: str, hub: LinkHub | None = None) -> list[VehicleLink]:
    hub = hub or LinkHub()
    links = [VehicleLink(ep) for ep in parse_vehicles(urls)]
    for link in links:
        link.open(hub)
    return links


# ------------------------------------------------------------------ the --vehicles form

def test_one_port_form_names_each_vehicle_by_system_id() -> None:
    eps = parse_vehicles("udp:14550#1-3,udpin:127.0.0.1:14560#7,tcp:127.0.0.1:5760")
    assert [e.sysid for e in eps] == [1, 2, 3, 7, None]
    assert [e.url for e in eps[:3]] == ["udp:14550#1", "udp:14550#2", "udp:14550#3"]
    assert len({e.device for e in eps[:3]}) == 1  # one connection for the three
    # Order is the user's: system 3 flies as scenario vehicle 1.
    assert [e.sysid for e in parse_vehicles("udp:14550#3,udp:14550#1")] == [3, 1]
    assert parse_url("udp:14550").sysid is None  # the one-vehicle forms are unchanged


@pytest.mark.parametrize(
    ("vehicles", "why"),
    [
        ("udp:14550#0", "outside 1..254"),
        ("udp:14550#255", "outside 1..254"),
        ("udp:14550#x", "not a number"),
        ("udp:14550#3-1", "range 3-1 is empty"),
        ("udp:14550#", "not a number"),
        ("#2", "nothing before '#'"),
        ("udp:14550#1,udp:14550#1", "same connection"),
        ("udp:14550#1-2,udp:14550#2", "same connection"),
        ("udp:14550,udp:14550#2", "name the system id of every vehicle"),
        ("udp:14550,udp:14550", "told apart by system id"),
    ],
)
def test_bad_one_port_forms_are_one_line_usage_errors(vehicles: str, why: str) -> None:
    with pytest.raises(UsageError) as err:
        parse_vehicles(vehicles)
    assert why in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_one_port_form_exits_2_with_one_line() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mavsearch", "fly", "--vehicles", "udp:14550#1-2,udp:14550#0",
         "--mission", str(DEMO)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "mavsearch fly: error: connection string 'udp:14550#0': system id 0 is outside 1..254 "
        "(255 is the ground station's own)"]


# ------------------------------------------------------------------ one UDP port, many vehicles

async def _three_on_one_port() -> dict[str, Any]:
    port = free_port_base(1)
    links = open_links(f"udpin:127.0.0.1:{port}#1-3")
    senders: list[set[int]] = [set() for _ in links]
    replies: dict[int, Any] = {}
    for i, link in enumerate(links):
        link.listeners.append(lambda m, i=i: senders[i].add(m.get_srcSystem()))
        link.listeners.append(lambda m, s=link.sysid: replies.setdefault(s, m)
                              if m.get_type() == "PARAM_VALUE" else None)
    try:
        async with fleet(3, port) as f:
            assert all(await asyncio.gather(*(lk.wait_heartbeat(WAIT_S) for lk in links)))
            for link in links:  # each vehicle is asked, and must answer, on its own address
                link.send(link.mav.param_request_read_encode(link.sysid, 1, b"NAV_ACC_RAD", -1))
            await until(lambda: len(replies) == 3, "three PARAM_VALUEs")
            await until(lambda: all(lk.counters.skipped > 0 for lk in links), "skipped telemetry")
            return {
                "links": links, "senders": senders, "replies": replies,
                "vehicle_ports": [e.port for e in f.endpoints()],
                "vehicle_peers": [lk.peer for lk in f.links],
                "gcs_port": port,
            }
    finally:
        for link in links:
            link.close()


def test_three_vehicles_on_one_udp_port_are_told_apart_by_system_id() -> None:
    r = asyncio.run(_three_on_one_port())
    links = r["links"]
    assert r["senders"] == [{1}, {2}, {3}]  # each link heard its own vehicle only
    assert links[0]._conn is None  # closed ...
    # ... and while open they shared one socket: each vehicle was answered at the
    # address it sends from, and each vehicle heard us from the one ground port.
    assert [lk.peer[1] for lk in links] == r["vehicle_ports"]
    assert [p[1] for p in r["vehicle_peers"]] == [r["gcs_port"]] * 3
    assert {s: m.get_srcSystem() for s, m in r["replies"].items()} == {1: 1, 2: 2, 3: 3}
    assert all(lk.counters.foreign == 0 and lk.counters.garbage == 0 for lk in links)
    assert all(lk.counters.sent == 1 for lk in links)
    assert all(lk.twins is None for lk in links)  # three addresses, none claimed twice


async def _one_link_two_vehicles() -> tuple[VehicleLink, set[int]]:
    port = free_port_base(1)
    (link,) = open_links(f"udpin:127.0.0.1:{port}")
    senders: set[int] = set()
    link.listeners.append(lambda m: senders.add(m.get_srcSystem()))
    try:
        async with fleet(2, port):
            assert await link.wait_heartbeat(WAIT_S)
            await until(lambda: link.counters.foreign > 10, "the other vehicle's messages")
    finally:
        link.close()
    return link, senders


def test_a_one_vehicle_url_keeps_the_first_autopilot_and_counts_the_rest() -> None:
    link, senders = asyncio.run(_one_link_two_vehicles())
    assert link.sysid in (1, 2)
    assert senders == {link.sysid}


# ------------------------------------------------------------------ TCP: reset, reconnect

class TcpPeer:
    """A vehicle on a TCP port (as ArduPilot SITL's 5760): heartbeats and GLOBAL_POSITION_INT
    from system ``sysid``, a garbage burst after its first heartbeats, and on demand a
    connection reset (RST) and a port closed for a while."""

    def __init__(self, sysid: int = 7) -> None:
        self.sysid = sysid
        self.server: asyncio.AbstractServer | None = None
        self.port = 0
        self.connections = 0
        self.heard: list[list[str]] = []  # message types from the client, per connection
        self._writers: list[asyncio.StreamWriter] = []
        self._tasks: set[asyncio.Task[None]] = set()

    async def start(self) -> None:
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", self.port)
        self.port = self.server.sockets[0].getsockname()[1]

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self._writers.append(writer)
        heard: list[str] = []
        self.heard.append(heard)
        mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True

        async def talk() -> None:
            n = 0
            while True:
                hb = mavlink.MAVLink_heartbeat_message(
                    mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0,
                    mavlink.MAV_STATE_STANDBY, 3)
                writer.write(hb.pack(mav))
                mav.seq = (mav.seq + 1) % 256
                pos = mavlink.MAVLink_global_position_int_message(
                    n * 100, 473977420, 85455940, 488000, 0, 0, 0, 0, 0)
                writer.write(pos.pack(mav))
                mav.seq = (mav.seq + 1) % 256
                if n == 3 and self.connections == 1:
                    writer.write(b"\xfd\x09garbage-not-mavlink\x00\xff" * 4)
                n += 1
                await writer.drain()
                await asyncio.sleep(0.02)

        task = asyncio.create_task(talk())
        self._tasks.add(task)
        try:
            while data := await reader.read(4096):
                heard += [m.get_type() for m in parser.parse_buffer(data) or []]
        except (ConnectionError, OSError):
            pass
        finally:
            task.cancel()
            self._tasks.discard(task)

    def reset(self) -> None:
        """RST every open connection and close the port (connects are refused)."""
        for w in self._writers:
            sock = w.get_extra_info("socket")
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            w.transport.abort()
        self._writers.clear()
        if self.server is not None:
            self.server.close()
            self.server = None

    async def stop(self) -> None:
        self.reset()
        for t in list(self._tasks):
            t.cancel()


async def _tcp_reset_while_udp_flows() -> dict[str, Any]:
    peer = TcpPeer()
    await peer.start()
    udp_port = free_port_base(1)
    hub = LinkHub()
    tcp, udp = open_links(f"tcp:127.0.0.1:{peer.port},udpin:127.0.0.1:{udp_port}", hub)
    out: dict[str, Any] = {}
    try:
        async with fleet(1, udp_port):
            assert await tcp.wait_heartbeat(WAIT_S) and await udp.wait_heartbeat(WAIT_S)
            await until(lambda: tcp.counters.garbage > 0, "the peer's garbage counted")
            tcp.send(tcp.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                              mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            await until(lambda: "HEARTBEAT" in peer.heard[0], "our heartbeat at the peer")
            peer.reset()
            await until(lambda: not tcp.connected, "the reset noticed")
            out["problem"] = tcp.problem
            tcp_before, udp_before = tcp.counters.received, udp.counters.received
            # The TCP vehicle is gone; the UDP vehicle must keep flowing meanwhile.
            await until(lambda: udp.counters.received > udp_before + 50, "UDP while TCP is down")
            out["connected_during_outage"] = tcp.connected
            out["tcp_during_outage"] = tcp.counters.received - tcp_before
            out["sent_while_down"] = (tcp.counters.sent, tcp.counters.errors)
            tcp.send(tcp.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                              mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            out["after_send_while_down"] = (tcp.counters.sent, tcp.counters.errors)
            await peer.start()  # the same port again: the link must find it by itself
            await until(lambda: tcp.counters.received > tcp_before + 20, "TCP after reconnect")
            tcp.send(tcp.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                              mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
            await until(lambda: len(peer.heard) == 2 and "HEARTBEAT" in peer.heard[1],
                        "our heartbeat on the new connection")
            out.update(reconnects=tcp.counters.reconnects, connections=peer.connections,
                       sysid=tcp.sysid, udp_reconnects=udp.counters.reconnects,
                       garbage=tcp.counters.garbage, connected=tcp.connected)
    finally:
        tcp.close()
        udp.close()
        await peer.stop()
    return out


def test_a_reset_tcp_link_reconnects_while_another_link_keeps_flowing() -> None:
    r = asyncio.run(_tcp_reset_while_udp_flows())
    assert r["problem"]  # why it is down, for the operator (reset or closed by the peer)
    assert r["connected_during_outage"] is False and r["tcp_during_outage"] == 0
    sent, errors = r["sent_while_down"]
    assert r["after_send_while_down"] == (sent, errors + 1)  # dropped and counted, not raised
    assert r["connected"] and r["reconnects"] == 1 and r["connections"] == 2
    assert r["sysid"] == 7 and r["udp_reconnects"] == 0
    assert r["garbage"] > 0


# ------------------------------------------------------------------ nothing blocks the loop

def _stalled_listener() -> tuple[socket.socket, list[socket.socket], int]:
    """A TCP port whose accept queue is full: a further connect hangs in SYN_SENT."""
    lsock = socket.socket()
    lsock.bind(("127.0.0.1", 0))
    lsock.listen(0)
    port = lsock.getsockname()[1]
    fillers = []
    for _ in range(4):
        s = socket.socket()
        s.setblocking(False)
        with contextlib.suppress(BlockingIOError):
            s.connect(("127.0.0.1", port))
        fillers.append(s)
    time.sleep(0.2)
    probe = socket.socket()
    probe.settimeout(1.0)
    try:
        probe.connect(("127.0.0.1", port))
        hangs = False
    except TimeoutError:
        hangs = True
    except OSError:
        hangs = False
    finally:
        probe.close()
    if not hangs:
        for s in [lsock, *fillers]:
            s.close()
        pytest.skip("this kernel does not stall connects to a full accept queue")
    return lsock, fillers, port


async def _udp_flows_while_tcp_connect_hangs(port: int) -> dict[str, Any]:
    udp_port = free_port_base(1)
    tcp, udp = open_links(f"tcp:127.0.0.1:{port},udpin:127.0.0.1:{udp_port}")
    try:
        async with fleet(1, udp_port):
            assert await udp.wait_heartbeat(WAIT_S)
            first = udp.counters.received
            await until(lambda: udp.counters.received > first + 50, "UDP during the connect")
            return {"tcp_connected": tcp.connected, "tcp_received": tcp.counters.received,
                    "udp_grew": udp.counters.received - first, "tcp_problem": tcp.problem}
    finally:
        tcp.close()
        udp.close()


def test_a_tcp_connect_that_hangs_does_not_delay_another_links_messages(
        monkeypatch: pytest.MonkeyPatch) -> None:
    # One attempt outlasts the test: the UDP messages must come while it is still pending
    # (a connect that blocked the loop would hold them until the test's timeout).
    monkeypatch.setattr(link_module, "TCP_CONNECT_TIMEOUT_S", 600.0)
    lsock, fillers, port = _stalled_listener()
    try:
        r = asyncio.run(_udp_flows_while_tcp_connect_hangs(port))
    finally:
        for s in [lsock, *fillers]:
            s.close()
    assert r["tcp_connected"] is False and r["tcp_received"] == 0
    assert r["tcp_problem"] == "connecting"  # still the first attempt
    assert r["udp_grew"] > 50


# ------------------------------------------------------------------ garbage on UDP

async def _udp_garbage() -> VehicleLink:
    port = free_port_base(1)
    (link,) = open_links(f"udpin:127.0.0.1:{port}")
    try:
        async with fleet(1, port) as f:
            assert await link.wait_heartbeat(WAIT_S)
            vehicle_addr = ("127.0.0.1", f.endpoints()[0].port)
            noise = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            hb = mavlink.MAVLink_heartbeat_message(1, 3, 0, 0, 3, 3)
            good = bytearray(hb.pack(mavlink.MAVLink(None, srcSystem=1, srcComponent=1)))
            good[-1] ^= 0xFF  # bad CRC
            for data in (b"\x00not mavlink at all", bytes(good), good[:7]):
                noise.sendto(data, ("127.0.0.1", port))
            noise.close()
            await until(lambda: link.counters.garbage >= 3, "garbage counted")
            before = link.counters.received
            await until(lambda: link.counters.received > before + 5, "the link lives on")
            assert link.peer == vehicle_addr  # garbage never steers where we answer
    finally:
        link.close()
    return link


async def _open_udp(url: str) -> str | None:
    try:
        (link,) = open_links(url)
    except UsageError as exc:
        return str(exc)
    link.close()
    return None


def test_udp_listens_on_addresses_and_localhost_never_on_names_to_look_up() -> None:
    port = free_port_base(1)
    assert asyncio.run(_open_udp(f"udpin:localhost:{port}")) is None
    err = asyncio.run(_open_udp(f"udpin:gcs.example:{port}"))
    assert err == (f"cannot open 'udpin:gcs.example:{port}': listen on an IP address "
                   "(e.g. udpin:0.0.0.0:PORT), not a host name")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", port))
        err = asyncio.run(_open_udp(f"udpin:127.0.0.1:{port}"))
    assert err == f"cannot open 'udpin:127.0.0.1:{port}': Address already in use"


def test_udp_garbage_is_counted_and_dropped() -> None:
    link = asyncio.run(_udp_garbage())
    assert link.counters.garbage == 3 and link.counters.dropped >= 3


# ------------------------------------------------------------------ udpout and serial

async def _udpout() -> VehicleLink:
    vehicle_port = free_port_base(2, 7)
    nobody = vehicle_port + 7  # the vehicle's default ground port: nobody listens there
    (link,) = open_links(f"udpout:127.0.0.1:{vehicle_port}")
    try:
        async with fleet(1, nobody, vehicle_port=vehicle_port):
            # The vehicle only answers once it has heard us: our hello heartbeats.
            assert await link.wait_heartbeat(WAIT_S)
            link.send(link.mav.param_request_read_encode(1, 1, b"NAV_ACC_RAD", -1))
            got: list[Any] = []
            link.listeners.append(lambda m: got.append(m) if m.get_type() == "PARAM_VALUE"
                                  else None)
            await until(lambda: bool(got), "PARAM_VALUE over udpout")
    finally:
        link.close()
    return link


def test_udpout_says_hello_until_the_vehicle_answers() -> None:
    link = asyncio.run(_udpout())
    assert link.sysid == 1 and link.counters.sent == 1 and link.counters.received > 0


async def _serial(path: str, master: int) -> tuple[VehicleLink, bytes]:
    (link,) = open_links(f"serial:{path}:115200")
    mav = mavlink.MAVLink(None, srcSystem=4, srcComponent=1)
    hb = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_QUADROTOR,
                                           mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3, 3)
    try:
        frame = hb.pack(mav)
        os.write(master, b"noise" + frame[:5])  # a frame cut in two, garbage before it
        await asyncio.sleep(0.05)
        os.write(master, frame[5:] + hb.pack(mav))
        assert await link.wait_heartbeat(WAIT_S)
        link.send(link.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS,
                                            mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        loop = asyncio.get_running_loop()
        back = await asyncio.wait_for(loop.run_in_executor(None, os.read, master, 1024), WAIT_S)
    finally:
        link.close()
    return link, back


def test_serial_link_on_a_pty_is_polled_and_answered() -> None:
    pytest.importorskip("serial")
    master, slave = os.openpty()
    try:
        link, back = asyncio.run(_serial(os.ttyname(slave), master))
    finally:
        os.close(master)
        os.close(slave)
    assert link.sysid == 4 and link.counters.received == 2 and link.counters.garbage >= 1
    parsed = mavlink.MAVLink(None).parse_buffer(back)
    assert parsed and parsed[0].get_type() == "HEARTBEAT" and parsed[0].get_srcSystem() == 255


# ------------------------------------------------------------------ duplicate system ids

async def _two_ports_same_sysid() -> str:
    from mavsearch.fly.runner import FlyOptions, Runner
    from mavsearch.scenario import load_scenario

    ports = [free_port_base(1) for _ in range(3)]
    while len(set(ports)) < 3:
        ports = [free_port_base(1) for _ in range(3)]
    sc = load_scenario(DEMO)
    eps = parse_vehicles(",".join(f"udpin:127.0.0.1:{p}" for p in ports))
    runner = Runner(FlyOptions(scenario=sc, endpoints=eps, connect_timeout_s=WAIT_S))
    async with fleet(1, ports[0], sysids=[1]), fleet(1, ports[1], sysids=[2]), \
            fleet(1, ports[2], sysids=[1]):
        try:
            await runner._connect()
        except UsageError as exc:
            return str(exc)
        finally:
            for t in runner._tasks:
                t.cancel()
            for c in runner.crafts:
                c.link.close()
    raise AssertionError("two connections to system 1 were accepted")


async def _two_vehicles_as_one_sysid_on_one_port() -> tuple[VehicleLink, str, list[int]]:
    port = free_port_base(1)
    (link,) = open_links(f"udpin:127.0.0.1:{port}#1")
    try:
        async with fleet(1, port, sysids=[1]) as a, fleet(1, port, sysids=[1]) as b:
            await until(lambda: link.twins is not None, "both senders seen")
            with pytest.raises(UsageError) as err:
                check_distinct_systems([link])
            ports = [a.endpoints()[0].port, b.endpoints()[0].port]
    finally:
        link.close()
    return link, str(err.value), ports


def test_two_vehicles_with_one_system_id_on_one_port_are_named() -> None:
    link, msg, ports = asyncio.run(_two_vehicles_as_one_sysid_on_one_port())
    assert sorted(p for _, p in link.twins) == sorted(ports)
    assert msg.startswith(f"--vehicles: {link.url}: two vehicles send as system id 1 (from ")
    assert all(f"127.0.0.1:{p}" in msg for p in ports) and "MAV_SYS_ID" in msg


def test_two_connections_to_one_system_id_stop_before_takeoff_naming_both() -> None:
    msg = asyncio.run(_two_ports_same_sysid())
    assert msg.startswith("--vehicles: udpin:127.0.0.1:")
    assert "both reach system id 1" in msg and "MAV_SYSID" in msg and "MAV_SYS_ID" in msg
    assert "--sysid" in msg and "\n" not in msg
    first, second = msg.split(" both reach")[0].removeprefix("--vehicles: ").split(" and ")
    assert first != second


# ------------------------------------------------------------------ end to end, one port

@pytest.mark.xdist_group("fast-clock-flights")  # see test_fly_paper.py
def test_fly_the_demo_with_all_vehicles_on_one_ground_port(emulator_factory: Any,
                                                           tmp_path: Path) -> None:
    # The harness probes base, base+1, base+2; the last --port-step given wins: all on base.
    emu = emulator_factory("--port-step", "0", vehicles=None, speed=40.0, scenario=DEMO)
    assert len(set(emu.gcs_ports)) == 1 and len(emu.gcs_ports) == 3
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "mavsearch", "fly", "--vehicles",
         f"udpin:127.0.0.1:{emu.gcs_ports[0]}#1-3", "--mission", str(DEMO), "--steps", "4",
         "--json", "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["steps"] == 4
    records = [json.loads(x) for x in (out / "flight.jsonl").read_text().splitlines()]
    connected = [r for r in records if r["kind"] == "link" and r.get("event") == "connected"]
    assert sorted((r["vehicle"], r["sysid"]) for r in connected) == [(1, 1), (2, 2), (3, 3)]
    decided = {r["vehicle"] for r in records if r["kind"] == "decision"}
    assert decided == {1, 2, 3}



# ------------------------------------------------------------------ a flight over a reset TCP link

class TcpRelay:
    """Vehicle 1's UDP ground port offered as a TCP server (as a serial-to-TCP bridge or
    ArduPilot SITL offer it): datagrams from the vehicle go down the TCP stream, frames
    from the stream go to the vehicle as datagrams.  ``reset_after`` camera frames into
    the flight it resets the TCP connection (RST) and takes the next one."""

    def __init__(self, udp_port: int, reset_after: int) -> None:
        self.udp_port = udp_port
        self.reset_after = reset_after
        self.connections = 0
        self.resets = 0
        self.tunnels = 0
        self.vehicle: tuple[str, int] | None = None
        self.writer: asyncio.StreamWriter | None = None
        self.udp: asyncio.DatagramTransport | None = None
        self.server: asyncio.AbstractServer | None = None

    async def start(self) -> int:
        relay = self

        class FromVehicle(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                relay.vehicle = addr[:2]
                if len(data) > 9 and data[0] == 0xFD and data[7] == 129:  # TUNNEL (385)
                    relay.tunnels += 1
                if relay.writer is not None:
                    relay.writer.write(data)
                if relay.tunnels >= relay.reset_after and not relay.resets and relay.writer:
                    relay.resets += 1
                    sock = relay.writer.get_extra_info("socket")
                    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
                    relay.writer.transport.abort()
                    relay.writer = None

        loop = asyncio.get_running_loop()
        self.udp, _ = await loop.create_datagram_endpoint(
            FromVehicle, local_addr=("127.0.0.1", self.udp_port))
        self.server = await asyncio.start_server(self._serve, "127.0.0.1", 0)
        return int(self.server.sockets[0].getsockname()[1])

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.connections += 1
        self.writer = writer
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        with contextlib.suppress(ConnectionError, OSError):
            while data := await reader.read(4096):
                for msg in parser.parse_buffer(data) or []:
                    if msg.get_type() != "BAD_DATA" and self.vehicle and self.udp:
                        self.udp.sendto(bytes(msg.get_msgbuf()), self.vehicle)
        if self.writer is writer:
            self.writer = None

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
        if self.udp is not None:
            self.udp.close()
        if self.writer is not None:
            self.writer.transport.abort()


async def _fly_with_a_reset(emu: Any, scenario: Path, out: Path) -> tuple[int, str, TcpRelay]:
    relay = TcpRelay(emu.gcs_ports[0], reset_after=4)
    tcp_port = await relay.start()
    urls = [f"tcp:127.0.0.1:{tcp_port}"] + [f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports[1:]]
    try:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "mavsearch", "fly", "--vehicles", ",".join(urls),
            "--mission", str(scenario), "--json", "--out", str(out), "--link-timeout", "5",
            cwd=REPO, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        stdout, stderr = await asyncio.wait_for(proc.communicate(), 150)
    finally:
        relay.close()
    assert proc.returncode == 0, stderr.decode()
    return proc.returncode, stdout.decode(), relay


@pytest.mark.xdist_group("fast-clock-flights")  # see test_fly_paper.py
def test_a_flight_goes_on_through_a_tcp_reset(emulator_factory: Any, tmp_path: Path) -> None:
    scenario = tmp_path / "short.toml"
    scenario.write_text(DEMO.read_text().replace("steps = 120", "steps = 12"))
    emu = emulator_factory(vehicles=None, speed=20.0, scenario=scenario)
    out = tmp_path / "out"
    _, stdout, relay = asyncio.run(_fly_with_a_reset(emu, scenario, out))
    assert relay.resets == 1 and relay.connections == 2  # reset mid-search, then reconnected
    summary = json.loads(stdout)
    assert summary["steps"] == 12 and not summary["failures"]
    records = [json.loads(x) for x in (out / "flight.jsonl").read_text().splitlines()]
    last = max(r["step"] for r in records if r["kind"] == "decision")
    # Vehicle 1 (the TCP one) was heard again: it decides to the end, as do the others.
    assert {r["vehicle"] for r in records if r["kind"] == "decision" and r["step"] == last} == \
        {1, 2, 3}
