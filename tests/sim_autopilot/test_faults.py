"""Fault schedule and runtime control over real Links; the control port over real UDP."""

from __future__ import annotations

import asyncio
import json
import socket
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.scenario import Fault
from sim_autopilot.control import ControlServer, Extensions
from sim_autopilot.faults import FaultSchedule
from sim_autopilot.links import Link
from sim_autopilot.vehicle import Vehicle, VehicleConfig


def heartbeat() -> mavlink2.MAVLink_message:
    return mavlink2.MAVLink_heartbeat_message(1, 12, 0x81, 0, 4, 3)


def sent_at(link: Link, times: list[float]) -> list[float]:
    return [t for t in times if link.send(heartbeat(), t)]


def schedule(faults: list[Fault], time_base: str = "mission") -> tuple[FaultSchedule, list]:
    killed: list[tuple[int, float]] = []
    links = {1: Link(1), 2: Link(2)}
    s = FaultSchedule(faults, links, lambda i, t: killed.append((i, t)), time_base=time_base)
    s.install()
    return s, killed


def test_link_cut_acts_on_mission_time_once_the_mission_starts() -> None:
    s, _ = schedule([Fault("link_cut", 2, 10.0, 20.0, "up")])
    times = [i * 0.5 for i in range(200)]
    assert sent_at(s.links[2], times[:40]) == times[:40]  # not armed before the start
    s.clock.start(50.0)
    later = [t for t in times if t >= 50.0]
    assert sent_at(s.links[2], later) == [t for t in later if not 60.0 <= t < 70.0]
    assert sent_at(s.links[1], later) == later


def test_boot_time_base_arms_at_once() -> None:
    s, _ = schedule([Fault("link_cut", 1, 1.0, 2.0, "both")], time_base="boot")
    times = [i * 0.25 for i in range(16)]
    assert sent_at(s.links[1], times) == [t for t in times if not 1.0 <= t < 2.0]


def test_loss_corrupt_latency_windows_reach_the_link() -> None:
    s, _ = schedule(
        [
            Fault("link_loss", 1, 0.0, 10.0, "down", rate=0.5),
            Fault("link_corrupt", 1, 5.0, None, "up", rate=0.25),
            Fault("link_latency", 2, 0.0, 1.0, "both", latency_ms=200.0, jitter_ms=20.0),
        ],
        time_base="boot",
    )
    f1, f2 = s.links[1].faults, s.links[2].faults
    assert f1.down.at(9.9).loss == 0.5 and f1.down.at(10.0).loss == 0.0
    assert f1.up.at(4.9).corrupt == 0.0 and f1.up.at(1e6).corrupt == 0.25
    eff = f2.up.at(0.5)
    assert (eff.latency_s, eff.jitter_s) == (0.2, 0.02)
    assert f2.down.at(1.0).latency_s == 0.0


def test_vehicle_failure_fires_once_at_its_mission_time() -> None:
    s, killed = schedule([Fault("vehicle_failure", 2, 30.0)])
    s.on_tick(1000.0)
    assert killed == []  # mission not started
    s.clock.start(100.0)
    assert s.next_due() == 130.0
    for t in (110.0, 129.9, 130.02, 140.0, 200.0):
        s.on_tick(t)
    assert killed == [(2, 130.02)]


def test_schedule_rejects_unknown_vehicles() -> None:
    with pytest.raises(ValueError, match="vehicle 3"):
        schedule([Fault("vehicle_failure", 3, 1.0)])


def test_closed_link_passes_nothing_either_way() -> None:
    link = Link(1)
    gcs = mavlink2.MAVLink(None, 255, 190)
    link.close()
    assert link.send(heartbeat(), 0.0) == []
    assert link.receive(gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs), 0.0) == []
    assert link.counters.dropped_dead == 2


# --------------------------------------------------------------- runtime control


class Host:
    """What a fleet gives Extensions, with a settable clock."""

    def __init__(self, n: int = 3) -> None:
        self.t = 0.0
        # Real sans-IO vehicles, on the ground side by side at one spot.
        self.vehicles = {
            i: Vehicle(VehicleConfig(i, 47.4, 8.5, 488.0), 0.0) for i in range(1, n + 1)
        }
        self.links = {i: Link(i) for i in self.vehicles}
        self.killed: list[int] = []
        self.ext = Extensions(self.vehicles, self.links, self.emit, self.kill, lambda: self.t)
        self.ext.install()

    def emit(self, sysid: int, msg: Any, now: float) -> int:
        return len(self.links[sysid].send(msg, now))

    def kill(self, sysid: int, now: float) -> None:
        self.vehicles[sysid].kill(now)
        self.links[sysid].close()
        self.killed.append(sysid)


def test_runtime_cut_for_seconds_from_now() -> None:
    host = Host()
    host.t = 100.0
    assert host.ext.control.cut(2, 30.0, "up") == (100.0, 130.0)
    times = [99.0, 100.0, 129.9, 130.0]
    assert sent_at(host.links[2], times) == [99.0, 130.0]


def test_restore_undoes_runtime_faults_but_keeps_the_schedule() -> None:
    host = Host()
    ctl = host.ext.control
    ctl.set_loss(1, 1.0)
    ctl.set_latency(1, 0.5, 0.1, "down")
    ctl.cut(1, None)
    ctl.restore(1)
    assert sent_at(host.links[1], [1.0, 2.0]) == [1.0, 2.0]
    assert host.links[1].faults.down.at(0.0).latency_s == 0.0


def test_json_requests_and_their_errors() -> None:
    host = Host()
    ctl = host.ext.control
    assert ctl.handle_request({"cmd": "loss", "vehicle": 1, "rate": 0.3, "direction": "up"}) == {
        "ok": True
    }
    assert host.links[1].faults.up.loss == 0.3 and host.links[1].faults.down.loss == 0.0
    assert ctl.handle_request({"cmd": "latency", "vehicle": 3, "ms": 250, "jitter_ms": 10})["ok"]
    assert host.links[3].faults.down.latency_s == 0.25
    assert ctl.handle_request({"cmd": "kill", "vehicle": 2})["ok"] and host.killed == [2]
    counters = ctl.handle_request({"cmd": "counters"})
    assert counters["ok"] and counters["alive"] == {"1": True, "2": False, "3": True}
    assert set(counters["links"]) == {"1", "2", "3"}
    bad = [
        [1, 2],
        {"cmd": "explode"},
        {"cmd": "loss", "vehicle": 9, "rate": 0.1},
        {"cmd": "loss", "vehicle": 1, "rate": 1.5},
        {"cmd": "loss", "vehicle": "1", "rate": 0.1},
        {"cmd": "cut", "vehicle": 1, "seconds": -3},
        {"cmd": "cut", "vehicle": 1, "direction": "sideways"},
        {"cmd": "cut", "seconds": 3},
        {"cmd": "cut", "vehicle": 1, "secs": 3},
    ]
    for req in bad:
        answer = ctl.handle_request(req)
        assert answer["ok"] is False and answer["error"], req
    assert ctl.bad_requests == len(bad)


def test_control_port_over_udp() -> None:
    host = Host()

    async def main() -> list[dict[str, Any]]:
        server = await ControlServer.start(host.ext.control, 0)
        loop = asyncio.get_running_loop()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setblocking(False)
        sock.connect(("127.0.0.1", server.port))
        answers = []
        try:
            for raw in (
                json.dumps({"cmd": "cut", "vehicle": 2, "seconds": 30}).encode(),
                b"\xff not json",
                json.dumps({"cmd": "counters", "vehicle": 2}).encode(),
            ):
                await loop.sock_sendall(sock, raw)
                answers.append(json.loads(await asyncio.wait_for(loop.sock_recv(sock, 65536), 5)))
        finally:
            sock.close()
            server.close()
        return answers

    cut, garbage, counters = asyncio.run(main())
    assert cut == {"ok": True, "start_s": 0.0, "end_s": 30.0}
    assert garbage["ok"] is False and "JSON" in garbage["error"]
    assert counters["ok"] and set(counters["links"]) == {"2"}
    assert counters["control_bad_requests"] == 1
