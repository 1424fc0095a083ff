"""MAVProxy 1.8.x (an independent MAVLink ground station) drives the emulator as PX4 SITL.

MAVProxy runs as an operator runs it (``--master=udp:127.0.0.1:P``, which binds the
vehicle's ground port, default modules, no map or console), typed at over stdin.
It loads a QGC WPL mission with ``wp load``, arms with ``arm throttle`` and starts
the mission the two ways PX4 operators do with 1.8.75 (``mode AUTO`` does not work
for PX4 there).  What it prints is checked, and then, with MAVProxy gone, an
independent pymavlink ground station on the same port checks the vehicle itself:
armed, AUTO.MISSION, and the mission downloaded back item for item.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import pytest
from mavproxy_harness import MavProxy
from pymavlink import mavutil

from sim_autopilot.params import px4_params

pytest.importorskip("MAVProxy", reason="MAVProxy is not installed (pip install MAVProxy)")

# QGC WPL 110: seq current frame command p1 p2 p3 p4 lat lon alt autocontinue.
# Line 0 is home (frame 0, AMSL); MAVProxy uploads it as item 0.
WPL = [
    (0, 1, 0, 16, 0.0, 0.0, 0.0, 0.0, 47.397742, 8.545594, 488.0, 1),
    (1, 0, 3, 22, 0.0, 0.0, 0.0, 0.0, 47.398500, 8.545594, 40.0, 1),
    (2, 0, 3, 16, 0.0, 5.0, 0.0, 0.0, 47.399500, 8.546500, 40.0, 1),
    (3, 0, 3, 16, 0.0, 5.0, 0.0, 0.0, 47.399500, 8.548000, 40.0, 1),
    (4, 0, 3, 20, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1),
]


def _write_wpl(path: Path) -> None:
    rows = ["QGC WPL 110"]
    for seq, cur, frame, cmd, p1, p2, p3, p4, lat, lon, alt, auto in WPL:
        rows.append(
            "\t".join(
                [str(seq), str(cur), str(frame), str(cmd)]
                + [f"{v:.6f}" for v in (p1, p2, p3, p4, lat, lon, alt)]
                + [str(auto)]
            )
        )
    path.write_text("\n".join(rows) + "\n")


@pytest.mark.parametrize("start", ["long MISSION_START 0 0", "long DO_SET_MODE 1 4 4"])
def test_mavproxy_loads_arms_and_starts_a_mission(
    emulator_factory: Any, tmp_path: Path, start: str
) -> None:
    emu = emulator_factory(vehicles=1, speed=1.0)  # MAVProxy's own timeouts are wall time
    plan = tmp_path / "mission.txt"
    _write_wpl(plan)
    mp = MavProxy(emu.gcs_ports[0], tmp_path)
    try:
        # It sees a PX4 vehicle: sysid 1 / compid 1, a PX4 mode name from custom_mode.
        mp.expect(r"^Detected vehicle 1:1 on link 0")
        mp.expect(r"^online system 1")
        mp.expect(r"^Mode [A-Z]")
        mp.send("status HEARTBEAT")
        hb = mp.expect(r"HEARTBEAT \{type : (\d+), autopilot : (\d+), base_mode : (\d+)")
        assert int(hb[2]) == mavutil.mavlink.MAV_AUTOPILOT_PX4
        assert not int(hb[3]) & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED

        mp.send(f"wp load {plan}")
        mp.expect(rf"^Loaded {len(WPL)} waypoints from ")
        mp.expect(r"^Got MISSION_ACK: TYPE_MISSION: ACCEPTED")

        mp.send("arm throttle")
        mp.expect(r"^Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED")
        mp.expect(r"^ARMED$")

        mp.send(start)
        name = start.split()[1]
        mp.expect(rf"^Got COMMAND_ACK: {name}: ACCEPTED")
        mp.expect(r"^Mode MISSION$")  # pymavlink's name for AUTO.MISSION
    finally:
        mp.close()

    # MAVProxy is gone; the vehicle still sends to the ground port it used.
    gcs = emu.gcs(1)
    gcs.connect()
    hb = gcs.wait("HEARTBEAT")
    assert hb is not None
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
    assert mavutil.interpret_px4_mode(hb.base_mode, hb.custom_mode) == "MISSION"

    items = gcs.download()
    assert items is not None, "the mission MAVProxy uploaded could not be downloaded"
    assert len(items) == len(WPL)
    for got, (seq, _cur, frame, cmd, p1, p2, p3, p4, lat, lon, alt, auto) in zip(
        items, WPL, strict=True
    ):
        assert (got.seq, got.frame, got.command, got.autocontinue) == (seq, frame, cmd, auto)
        assert (got.param1, got.param2, got.param3, got.param4) == (p1, p2, p3, p4)
        assert (got.x, got.y) == (round(lat * 1e7), round(lon * 1e7))
        assert got.z == pytest.approx(alt)

    # Nothing MAVProxy sent (MAVFTP, REQUEST_DATA_STREAM, param and terrain traffic...)
    # tripped the emulator.
    assert emu.stop() == 0
    err = emu.proc.stderr.read() if emu.proc.stderr else ""
    assert "error in" not in err, err


def test_mavproxy_reads_px4_parameters(emulator_factory: Any, tmp_path: Path) -> None:
    # MAVProxy asks for @PARAM/param.pck by MAVFTP first; the emulator's NAK (no such
    # file, as PX4) sends it straight to PARAM_REQUEST_LIST.
    emu = emulator_factory("--param", "NAV_DLL_ACT=2", "--param", "NAV_ACC_RAD=12.5",
                           vehicles=1, speed=1.0)
    mp = MavProxy(emu.gcs_ports[0], tmp_path)
    try:
        mp.expect(r"^online system 1")
        count = mp.expect(r"^Received (\d+) parameters$", timeout=20.0)
        assert int(count[1]) == len(px4_params(True, None, None))
        mp.send("param show NAV_DLL_ACT")
        assert mp.expect(r"^NAV_DLL_ACT\s+(\S+)")[1] == "2"  # a PX4 integer, bytewise
        mp.send("param show NAV_ACC_RAD")
        assert float(mp.expect(r"^NAV_ACC_RAD\s+(\S+)")[1]) == pytest.approx(12.5)
    finally:
        mp.close()


def test_mavproxy_flies_an_ardupilot_copter(emulator_factory: Any, tmp_path: Path) -> None:
    # ArduPilot's own ground station: it names ArduCopter's modes from custom_mode, asks
    # for streams with REQUEST_DATA_STREAM, reads parameters as plain floats and sends
    # zeros (never NaN) in unused command parameters.
    emu = emulator_factory("--autopilot", "ardupilot", "--vehicle-type", "multicopter",
                           vehicles=1, speed=1.0)
    plan = tmp_path / "mission.txt"
    _write_wpl(plan)
    mp = MavProxy(emu.gcs_ports[0], tmp_path)
    try:
        mp.expect(r"^online system 1")
        mp.expect(r"^Mode STABILIZE$")
        mp.expect(r"Received \d+ parameters", timeout=30.0)
        mp.send("param show WPNAV_SPEED")
        assert float(mp.expect(r"^WPNAV_SPEED\s+(\S+)", timeout=20.0)[1]) == 1000.0
        mp.send("mode GUIDED")
        mp.expect(r"^Mode GUIDED$")
        # Arming fails ("PreArm: Need Position Estimate") until the EKF is ready, a
        # few seconds after boot; an operator tries again (MAVProxy may have started after
        # the one-off "EKF3 IMU0 is using GPS" text went out).
        for _ in range(30):
            mp.send("arm throttle")
            if mp.expect(r"^ARMED$|COMPONENT_ARM_DISARM: FAILED", timeout=20.0)[0] == "ARMED":
                break
            time.sleep(1.0)
        else:
            raise AssertionError("MAVProxy could not arm the copter")
        mp.send("takeoff 10")
        mp.expect(r"^Got COMMAND_ACK: NAV_TAKEOFF: ACCEPTED")
        mp.send(f"wp load {plan}")
        mp.expect(r"^Got MISSION_ACK: TYPE_MISSION: ACCEPTED")
        mp.send("mode AUTO")
        mp.expect(r"^Mode AUTO$")
    finally:
        mp.close()
    gcs = emu.gcs(1)
    gcs.connect()
    hb = gcs.wait("HEARTBEAT")
    assert (hb.autopilot, hb.custom_mode) == (mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 3)
    assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # alive: no NaN came
    # A new ground station asks for its streams (MAVProxy, leaving, may have stopped its
    # own, and a loaded machine lets it get that far): ArduPilot's REQUEST_DATA_STREAM.
    gcs.send(mavutil.mavlink.MAVLink_request_data_stream_message(
        1, 1, mavutil.mavlink.MAV_DATA_STREAM_POSITION, 4, 1))
    pos = gcs.wait("GLOBAL_POSITION_INT")
    assert pos is not None and pos.relative_alt > 5_000
