"""fly beside other traffic on the same wire: a second ground station, odd frames.

Each test flies the demo (shortened) with ``mavsearch fly`` against the
emulator over loopback UDP while a real pymavlink client sends on the same
ports, and checks that the flight goes on (every decision made, nobody lost)
and that what fly saw is counted or reported.  docs/reliability.md, "Bad
links", has the figures.
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import flight_records, fly_argv
from test_fly_loss import SPEED, plans_resolved
from test_fly_missions import REPO, decisions, variant

from mavsearch.scenario import load_scenario

STEPS = 40
OTHER_GCS = 200  # the second ground station's system id


def start_fly(emu: Any, scenario: Path, out: Path, *args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(fly_argv(emu, scenario, out, *args), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str], out: Path) -> tuple[dict[str, Any],
                                                            list[dict[str, Any]]]:
    try:
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    return json.loads(stdout), flight_records(out)


def searching(out: Path, proc: subprocess.Popen[str], deadline_s: float = 300.0) -> bool:
    """Wait until fly has made a decision (the search runs); False if it never did."""
    log = out / "flight.jsonl"
    end = time.monotonic() + deadline_s
    while time.monotonic() < end and proc.poll() is None:
        if log.exists() and '"kind":"decision"' in log.read_text():
            return True
        time.sleep(0.2)
    return False


class SecondStation(threading.Thread):
    """A pymavlink ground station (system 200) on vehicle ``sysid``'s own UDP port, as
    MAVProxy would be: it heartbeats, reads a parameter, downloads the mission and asks
    for the home position, twice a second, and once the search runs it switches the
    vehicle to AUTO.LOITER (PX4's DO_SET_MODE 1, 4, 3) until that is ACKed."""

    def __init__(self, port: int, sysid: int, proc: subprocess.Popen[str],
                 out: Path) -> None:
        super().__init__(daemon=True)
        self.port, self.sysid, self.proc, self.out = port, sysid, proc, out
        self.stop = threading.Event()
        self.replies: dict[str, int] = {}
        self.mode_ack: int | None = None
        self.loiter_at: float | None = None  # the vehicle time its ACK carried

    def run(self) -> None:
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common as M

        conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{self.port}",
                                          source_system=OTHER_GCS, source_component=190,
                                          dialect="common")
        v = self.sysid
        try:
            switch_after = None
            while not self.stop.is_set() and self.proc.poll() is None:
                conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                conn.mav.param_request_read_send(v, 1, b"MPC_XY_VEL_MAX", -1)
                conn.mav.mission_request_list_send(v, 1, 0)
                conn.mav.command_long_send(v, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                           M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
                if switch_after is None and (self.out / "flight.jsonl").exists() and \
                        '"kind":"decision"' in (self.out / "flight.jsonl").read_text():
                    switch_after = time.monotonic() + 2.0  # a few steps into the search
                if self.mode_ack is None and switch_after and time.monotonic() > switch_after:
                    conn.mav.command_long_send(v, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                               M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 4, 3,
                                               0, 0, 0, 0)
                end = time.monotonic() + 0.5
                while (left := end - time.monotonic()) > 0:
                    msg = conn.recv_match(blocking=True, timeout=left)
                    if msg is None:
                        break
                    kind = msg.get_type()
                    if getattr(msg, "target_system", OTHER_GCS) == OTHER_GCS or \
                            kind in ("HEARTBEAT", "PARAM_VALUE"):
                        self.replies[kind] = self.replies.get(kind, 0) + 1
                    if kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_DO_SET_MODE and \
                            msg.target_system == OTHER_GCS:
                        self.mode_ack = int(msg.result)
        finally:
            conn.close()


@pytest.mark.xdist_group("fast-clock-flights")
def test_a_second_ground_station_on_a_vehicles_port_neither_stops_nor_blinds_the_search(
        emulator_factory: Any, tmp_path: Path) -> None:
    scen = variant(tmp_path, steps=STEPS)
    n = len(load_scenario(scen).vehicles)
    emu = emulator_factory(vehicles=n, speed=SPEED, scenario=scen)
    out = tmp_path / "out"
    proc = start_fly(emu, scen, out, "--link-timeout", "1")
    other = SecondStation(emu.vehicle_ports[1], 2, proc, out)
    other.start()  # from before fly hears the vehicle: it must not keep fly from it
    try:
        summary, records = finish(proc, out)
    finally:
        other.stop.set()
        other.join(timeout=30)
    # The other station was served all along: telemetry and the replies to its requests.
    assert other.replies.get("HEARTBEAT", 0) > 20, other.replies
    assert other.replies.get("PARAM_VALUE", 0) > 0 and other.replies.get("MISSION_COUNT", 0) > 0
    assert other.mode_ack == 0, other.replies  # MAV_RESULT_ACCEPTED: it did switch modes
    # fly flew on: every decision made, vehicle 2 never lost, its plans confirmed.
    assert summary["end_reason"] == "completed" and summary["steps"] == STEPS
    assert len(decisions(records)) >= n * STEPS - 3
    assert not [r for r in records if r["kind"] == "link" and r.get("event") == "lost"]
    assert plans_resolved(records, 2, STEPS) == []
    # What the other station did that fly could see is reported: the mode change.
    changes = [r for r in records if r["kind"] == "link" and r.get("event") == "mode"
               and r["vehicle"] == 2]
    print("second station", other.replies, "mode changes", changes,
          "notes", summary["fly"]["notes"])
    assert any(r["mode"] == "AUTO.LOITER" and not r["ours"] for r in changes), changes
    assert any("AUTO.LOITER" in note for note in summary["fly"]["notes"]), summary["fly"]["notes"]
    assert summary["fly"]["vehicles"][1]["foreign_mode_changes"] >= 1
    # ... and taken back: vehicle 2 flies its mission again and decides to the end.
    left = min(r["step"] for r in changes if r["mode"] == "AUTO.LOITER")
    assert any(r["mode"] == "AUTO.MISSION" and r["step"] >= left for r in changes), changes
    dec = decisions(records)
    assert sum((k, 2) in dec for k in range(left, STEPS)) >= STEPS - left - 2


class Stranger(threading.Thread):
    """Odd but well-formed traffic on the wire once the search runs, from another
    address: to each of fly's ports MAVLink 1 heartbeats of system 77 and MAVLink 2
    positions of system 78; to each vehicle's port a MAVLink 1 request for its home
    position (answered), DO_SET_MODE AUTO.LAND for system 9 (not these vehicles),
    and on vehicle 1's radio a map snapshot of another scenario's 40 x 30 grid."""

    def __init__(self, emu: Any, proc: subprocess.Popen[str], out: Path) -> None:
        super().__init__(daemon=True)
        self.emu, self.proc, self.out = emu, proc, out
        self.v1_homes = 0  # HOME_POSITIONs answering our MAVLink 1 requests
        self.sent = 0

    def run(self) -> None:
        import socket

        import numpy as np
        from pymavlink.dialects.v10 import common as V1
        from pymavlink.dialects.v20 import common as M

        from mavsearch.core.agent import SharedState
        from mavsearch.protocol import RADIO_TX, TUNNEL_PAYLOAD_MAX, chunk_message

        if not searching(self.out, self.proc):
            return
        v1_77 = V1.MAVLink(None, srcSystem=77, srcComponent=1)
        v1_gcs = V1.MAVLink(None, srcSystem=201, srcComponent=190)
        v2_78 = M.MAVLink(None, srcSystem=78, srcComponent=1)
        v2_gcs = M.MAVLink(None, srcSystem=201, srcComponent=190)
        counts = np.zeros((40, 30), dtype=np.uint16)
        counts[5, 5] = 3
        foreign = SharedState(index=1, step=3, cell=(5, 5), counts=counts, heading=0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.settimeout(0.05)
            end = time.monotonic() + 8.0
            while time.monotonic() < end and self.proc.poll() is None:
                for i, (gcs, veh) in enumerate(zip(self.emu.gcs_ports, self.emu.vehicle_ports,
                                                   strict=True)):
                    for data in (
                        v1_77.heartbeat_encode(2, 12, 0x81, 0, 4).pack(v1_77),
                        v2_78.global_position_int_encode(1000, 0, 0, 0, 0, 0, 0, 0, 0)
                        .pack(v2_78),
                    ):
                        s.sendto(data, ("127.0.0.1", gcs))
                    for data in (
                        v1_gcs.command_long_encode(i + 1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                   M.MAVLINK_MSG_ID_HOME_POSITION,
                                                   0, 0, 0, 0, 0, 0).pack(v1_gcs),
                        v2_gcs.command_long_encode(9, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 4, 6,
                                                   0, 0, 0, 0).pack(v2_gcs),
                    ):
                        s.sendto(data, ("127.0.0.1", veh))
                    self.sent += 4
                for chunk in chunk_message(foreign.step, foreign.to_bytes()):
                    payload = list(chunk) + [0] * (TUNNEL_PAYLOAD_MAX - len(chunk))
                    s.sendto(v2_gcs.tunnel_encode(1, 1, RADIO_TX, len(chunk), payload)
                             .pack(v2_gcs), ("127.0.0.1", self.emu.vehicle_ports[0]))
                # What comes back to us (we are a ground station the vehicles serve now:
                # their telemetry never pauses, so read for a tenth of a second).
                drain = time.monotonic() + 0.1
                while time.monotonic() < drain:
                    try:
                        data = s.recv(65535)
                    except (TimeoutError, OSError):
                        break
                    for msg in v2_gcs.parse_buffer(data) or []:
                        if msg.get_type() == "HOME_POSITION":
                            self.v1_homes += 1
                time.sleep(0.1)


@pytest.mark.xdist_group("fast-clock-flights")
def test_mavlink1_frames_other_systems_and_another_scenarios_map_are_counted_not_flown(
        emulator_factory: Any, control: Any, tmp_path: Path) -> None:
    scen = variant(tmp_path, steps=STEPS)
    n = len(load_scenario(scen).vehicles)
    emu = emulator_factory("--control-port", "0", vehicles=n, speed=SPEED, scenario=scen)
    out = tmp_path / "out"
    proc = start_fly(emu, scen, out)
    stranger = Stranger(emu, proc, out)
    stranger.start()
    try:
        summary, records = finish(proc, out)
    finally:
        stranger.join(timeout=60)
    counters = control(emu, cmd="counters")["links"]
    f = summary["fly"]
    print("stranger sent", stranger.sent, "homes", stranger.v1_homes, "radio garbage",
          f["radio_garbage"], [(v["foreign"], v["garbage"]) for v in f["vehicles"]],
          {v: c["other_target"] for v, c in counters.items()})
    assert stranger.sent > 100
    # The flight went on as if nothing came: every decision, nobody lost, no landing.
    assert summary["end_reason"] == "completed" and summary["steps"] == STEPS
    assert len(decisions(records)) >= n * STEPS - 3
    assert not [r for r in records if r["kind"] == "link" and r.get("event") == "lost"]
    assert not [r for r in records if r["kind"] == "link" and r.get("event") == "mode"
                and not r["ours"]]
    # fly: other systems' frames (MAVLink 1 and 2) counted on every link ...
    assert all(v["foreign"] > 0 for v in f["vehicles"]), f["vehicles"]
    # ... and another scenario's map, broadcast by vehicle 1's radio, refused.
    assert f["radio_garbage"] > 0
    # The emulator: MAVLink 1 requests answered, commands for system 9 counted, not obeyed.
    assert stranger.v1_homes > 0
    assert all(c["other_target"] > 0 for c in counters.values()), counters
