"""Faults on the real emulator: vehicle failure (runtime and scheduled), a scheduled cut window."""

from __future__ import annotations

import socket
import time
from pathlib import Path
from typing import Any

from emulator_harness import control
from pymavlink.dialects.v20 import common as M

from mavsearch.protocol import CAMERA_FRAME, CameraFrame

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo.toml"


def scenario_with(tmp_path: Path, faults: str) -> Path:
    path = tmp_path / "faulty.toml"
    path.write_text(DEMO.read_text() + "\n" + faults)
    return path


def collect(gcs: Any, seconds: float) -> list[Any]:
    """Every message from the vehicle for ``seconds`` of wall time, in arrival order."""
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        msg = gcs.conn.recv_match(blocking=True, timeout=left)
        if msg is not None and msg.get_type() != "BAD_DATA" and msg.get_srcSystem() == gcs.target:
            out.append(msg)
    return out


def start_camera(gcs: Any, interval_s: float = 5.0) -> int:
    """Start the camera (and so the mission clock); the vehicle time of frame 0, in ms."""
    ack = gcs.command(M.MAV_CMD_IMAGE_START_CAPTURE, 0, interval_s, 0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    msg = gcs.wait("TUNNEL", 5.0, lambda m: m.payload_type == CAMERA_FRAME)
    assert msg is not None
    frame = CameraFrame.decode(bytes(msg.payload[: msg.payload_length]))
    assert frame.frame == 0
    return frame.time_boot_ms


def test_runtime_kill_stops_heartbeats_for_good(emulator_factory: Any) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=2, speed=20.0)
    gcs1, gcs2 = emu.gcs(1), emu.gcs(2)
    gcs1.connect()
    gcs2.connect()
    control(emu, cmd="kill", vehicle=1)
    time.sleep(0.2)  # what was already on the wire
    while gcs1.conn.recv_match(blocking=False) is not None:
        pass
    assert collect(gcs1, 2.0) == []  # 40 s of vehicle time: not one message
    assert any(m.get_type() == "HEARTBEAT" for m in collect(gcs2, 0.5))  # the other flies on
    status = control(emu, cmd="counters")
    assert status["alive"] == {"1": False, "2": True}


def test_scheduled_failure_kills_at_its_mission_time(emulator_factory: Any, tmp_path: Path) -> None:
    fault = '[[faults]]\nkind = "vehicle_failure"\nvehicle = 2\nat_s = 4.0\n'
    path = scenario_with(tmp_path, fault)
    emu = emulator_factory("--control-port", "0", vehicles=None, scenario=path, speed=20.0)
    gcs1, gcs2 = emu.gcs(1), emu.gcs(2)
    gcs1.connect()
    gcs2.connect()
    t0 = start_camera(gcs1)
    stream = collect(gcs2, 1.5)  # 30 s of vehicle time
    stamps = [m.time_boot_ms for m in stream if hasattr(m, "time_boot_ms")]
    assert stamps and max(stamps) >= t0  # it lived into the mission ...
    assert max(stamps) <= t0 + 4000 + 1500  # ... and died at 4 s of mission time (+ a late tick)
    assert collect(gcs2, 0.5) == []
    assert any(m.get_type() == "HEARTBEAT" for m in collect(gcs1, 0.5))
    assert control(emu, cmd="counters")["alive"] == {"1": True, "2": False, "3": True}


def test_link_cut_window_drops_exactly_that_window(emulator_factory: Any, tmp_path: Path) -> None:
    path = scenario_with(
        tmp_path,
        '[[faults]]\nkind = "link_cut"\nvehicle = 1\nstart_s = 10.0\nend_s = 20.0\n'
        'direction = "up"\n',
    )
    emu = emulator_factory("--control-port", "0", vehicles=None, scenario=path, speed=20.0)
    gcs = emu.gcs(1)
    gcs.connect()
    t0 = start_camera(gcs, interval_s=100.0)
    start, end = t0 + 10_000, t0 + 20_000
    stream = collect(gcs, 1.6)  # up to ~32 s of mission time
    stamped = [(i, m.time_boot_ms) for i, m in enumerate(stream) if hasattr(m, "time_boot_ms")]
    assert stamped and stamped[-1][1] > end + 2000, "the test did not see past the window"
    assert not [t for _, t in stamped if start <= t < end]
    before = max((i, t) for i, t in stamped if t < start)
    after = min((i, t) for i, t in stamped if t >= end)
    # Exactly the window: telemetry right up to its start and from its end on
    # (within a stream period or a late tick of the loaded emulator).
    assert start - before[1] <= 1500 and after[1] - end <= 1500
    heartbeats = [i for i, m in enumerate(stream) if m.get_type() == "HEARTBEAT"]
    assert any(i < before[0] for i in heartbeats) and any(i > after[0] for i in heartbeats)
    # ~10 heartbeats fall inside the window; none of them arrives (one may sit on its edge).
    assert len([i for i in heartbeats if before[0] < i < after[0]]) <= 1
    link = control(emu, cmd="counters", vehicle=1)["links"]["1"]
    assert link["dropped_cut_up"] > 0 and link["dropped_cut_down"] == 0


def test_python_control_api_on_an_in_process_fleet() -> None:
    """The runtime control as tests use it in-process: a Fleet on one asyncio loop."""
    import asyncio

    from sim_autopilot import cli

    ground = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ground.bind(("127.0.0.1", 0))
    ground.setblocking(False)
    port = ground.getsockname()[1]
    args = cli.build_parser().parse_args(["--gcs-port-base", str(port), "--speed", "20"])
    fleet, scenario = cli.build(args)
    ext: Any = cli.install_extensions(fleet, scenario, args.seed)
    parser = M.MAVLink(None, 245, 190)
    parser.robust_parsing = True

    async def heartbeats(seconds: float) -> int:
        loop = asyncio.get_running_loop()
        n = 0
        end = loop.time() + seconds
        while (left := end - loop.time()) > 0:
            try:
                data = await asyncio.wait_for(loop.sock_recv(ground, 65536), left)
            except TimeoutError:
                break
            n += sum(m.get_type() == "HEARTBEAT" for m in parser.parse_buffer(data) or [])
        return n

    async def main() -> tuple[int, int, dict[str, Any]]:
        await fleet.start()
        try:
            alive = await heartbeats(0.6)
            ext.control.kill(1)
            await asyncio.sleep(0.1)
            while True:  # drain what was on the wire
                try:
                    ground.recv(65536)
                except BlockingIOError:
                    break
            dead = await heartbeats(1.0)
            return alive, dead, ext.control.counters(1)
        finally:
            await fleet.stop()
            ground.close()

    alive, dead, counters = asyncio.run(main())
    assert alive > 0 and dead == 0
    assert counters["alive"] == {"1": False}
    assert counters["links"]["1"]["tx_datagrams"] > 0


def test_boot_fault_clock_needs_no_camera(emulator_factory: Any, tmp_path: Path) -> None:
    fault = '[[faults]]\nkind = "vehicle_failure"\nvehicle = 3\nat_s = 1.0\n'
    path = scenario_with(tmp_path, fault)
    emu = emulator_factory("--fault-clock", "boot", "--control-port", "0", vehicles=None,
                           scenario=path, speed=20.0)
    gcs = emu.gcs(3)
    deadline = time.monotonic() + 5.0
    while control(emu, cmd="counters", vehicle=3)["alive"]["3"]:
        assert time.monotonic() < deadline, "vehicle 3 did not die at 1 s after boot"
        time.sleep(0.05)
    while gcs.conn.recv_match(blocking=False) is not None:
        pass
    assert collect(gcs, 0.5) == []
    counters = control(emu, cmd="counters")
    assert counters["alive"] == {"1": True, "2": True, "3": False}
    assert not counters["mission_started"]
