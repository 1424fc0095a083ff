"""The fleet process: many vehicles on their own ports, scenario placement, CLI errors, signals."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import REPO, free_port_base, start_emulator
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

from mavsearch.geo import GridGeo
from mavsearch.scenario import load_scenario
from sim_autopilot import cli, params

DEMO = REPO / "missions" / "demo.toml"


def test_twenty_vehicles_each_answer_on_their_own_port(emulator_factory: Any) -> None:
    emu = emulator_factory(vehicles=20, speed=5.0, port_step=1)
    assert len(set(emu.vehicle_ports)) == 20
    for i in range(1, 21):
        g = emu.gcs(i)
        hb = g.connect()
        assert hb.get_srcSystem() == i and hb.autopilot == M.MAV_AUTOPILOT_PX4
        ack = g.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.get_srcSystem() == i and ack.result == M.MAV_RESULT_ACCEPTED
        # Nothing of another vehicle ever arrives on this port.
        for _ in range(10):
            m = g.conn.recv_match(blocking=True, timeout=2.0)
            assert m is not None and m.get_srcSystem() == i
        g.close()
    emu._gcs.clear()


def test_scenario_places_vehicles_on_their_start_cells(emulator_factory: Any) -> None:
    scenario = load_scenario(DEMO)
    emu = emulator_factory(scenario=DEMO, vehicles=None, speed=5.0)
    assert len(emu.gcs_ports) == len(scenario.vehicles)
    geo = GridGeo.from_area(scenario.area)
    for i, spec in enumerate(scenario.vehicles, start=1):
        g = emu.gcs(i)
        g.connect()
        pos = g.wait("GLOBAL_POSITION_INT")
        assert geo.latlon_to_cell(pos.lat / 1e7, pos.lon / 1e7) == spec.start
        gx, gy = geo.latlon_to_grid(pos.lat / 1e7, pos.lon / 1e7)
        assert (gx, gy) == pytest.approx((spec.start[0] + 0.5, spec.start[1] + 0.5), abs=1e-3)
        assert pos.alt == round(scenario.area.origin_alt_m * 1000)
        compass = (90 - spec.heading_deg) % 360  # 0 = east ccw -> 0 = north cw
        assert pos.hdg == pytest.approx(compass * 100, abs=1)
        g.send(M.MAVLink_param_request_read_message(i, 1, b"FW_AIRSPD_TRIM", -1))
        val = g.wait("PARAM_VALUE")
        assert val.param_value == pytest.approx(spec.speed_mps)


def test_boot_params_reach_every_vehicle(emulator_factory: Any) -> None:
    emu = emulator_factory("--param", "nav_dll_act=2", "--param", "NAV_ACC_RAD=7.5",
                           vehicles=2, speed=5.0)
    for i in (1, 2):
        g = emu.gcs(i)
        g.connect()
        got = {}
        for name in ("NAV_DLL_ACT", "NAV_ACC_RAD", "COM_DL_LOSS_T"):
            g.send(M.MAVLink_param_request_read_message(i, 1, name.encode(), -1))
            got[name] = g.wait("PARAM_VALUE", cond=lambda m, n=name: m.param_id == n)
        # Integers are bytewise on the wire, as PX4 sends them.
        assert got["NAV_DLL_ACT"].param_type == M.MAV_PARAM_TYPE_INT32
        assert params.decode(got["NAV_DLL_ACT"].param_value, M.MAV_PARAM_TYPE_INT32) == 2
        assert got["NAV_ACC_RAD"].param_value == pytest.approx(7.5)
        assert params.decode(got["COM_DL_LOSS_T"].param_value, M.MAV_PARAM_TYPE_INT32) == 10


def test_vehicle_port_base_answers_a_client_that_sends_first() -> None:
    base = free_port_base(2)
    emu = start_emulator("--vehicle-port-base", str(base), vehicles=2, speed=5.0)
    try:
        assert emu.vehicle_ports == [base, base + 1]
        # Like MAVSDK's udpout://: we send to the vehicle's port, it answers our address.
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{base + 1}",
            source_system=245,
            source_component=190,
            dialect="common",
        )
        try:
            conn.mav.command_long_send(2, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
            assert ack is not None and ack.get_srcSystem() == 2
            assert ack.result == M.MAV_RESULT_UNSUPPORTED
        finally:
            conn.close()
    finally:
        assert emu.stop() == 0


def test_sigint_exits_cleanly() -> None:
    emu = start_emulator(vehicles=1, speed=1.0)
    emu.proc.send_signal(signal.SIGINT)
    assert emu.proc.wait(10) == 0


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["no/such.toml"], "no such file"),
        ([str(DEMO), "--vehicles", "5"], "--vehicles 5"),
        (["--speed", "0"], "--speed"),
        (["--vehicles", "0"], "--vehicles 0"),
        (["--gcs-port-base", "65535", "--vehicles", "2"], "--gcs-port-base"),
        (["--vehicle-type", "blimp"], "--vehicle-type"),
        (["--signing-key-file", "/no/such/key"], "--signing-key-file"),
        (["--gcs-host", "no.such.host.invalid"], "--gcs-host no.such.host.invalid"),
        (["--duration", "-5"], "--duration -5"),
        (["--param", "NAV_DLL_ACT"], "--param NAV_DLL_ACT: expected NAME=VALUE"),
        (["--param", "NO_SUCH=1"], "no parameter NO_SUCH"),
        (["--param", "NAV_DLL_ACT=two"], "'two' is not a number"),
        (["--param", "NAV_DLL_ACT=1.5"], "NAV_DLL_ACT is an integer"),
        (["--param", "NAV_DLL_ACT=9"], "must lie in 0..6"),
        (["--param", "NAV_ACC_RAD=nan"], "NAV_ACC_RAD must be a finite number"),
        (["--param", "NAV_DLL_ACT=inf"], "NAV_DLL_ACT must be a finite number"),
        (["--param", "MAV_SYS_ID=7"], "vehicle order"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv: list[str], needle: str, capsys: Any) -> None:
    with pytest.raises(SystemExit) as exc:
        code = cli.main(argv)
        raise SystemExit(code)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err


def test_bad_scenario_field_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text(DEMO.read_text().replace("cell_m = 100.0", "cell_m = -1.0"))
    r = subprocess.run(
        [sys.executable, "-m", "sim_autopilot", str(bad)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert r.returncode == 2
    assert r.stdout == ""
    assert "area.cell_m" in r.stderr and len(r.stderr.strip().splitlines()) == 1


async def _in_process_fleet() -> dict[str, Any]:
    """The Python API: a fleet as a task on the test's own event loop."""
    import asyncio

    from sim_autopilot.clock import SimClock
    from sim_autopilot.fleet import Fleet
    from sim_autopilot.links import Link
    from sim_autopilot.vehicle import Vehicle

    loop = asyncio.get_running_loop()
    got: list[tuple[int, int]] = []  # (sysid, msgid) as received by the ground

    class Ground(asyncio.DatagramProtocol):
        def datagram_received(self, data: bytes, addr: Any) -> None:
            # MAVLink 2 header: sysid in byte 5, message id in bytes 7..9.
            got.append((data[5], int.from_bytes(data[7:10], "little")))

    transports = []
    ports = []
    for _ in range(2):
        t, _ = await loop.create_datagram_endpoint(Ground, local_addr=("127.0.0.1", 0))
        transports.append(t)
        ports.append(t.get_extra_info("sockname")[1])
    clock = SimClock(20.0)
    configs = cli.vehicle_configs(None, 2)
    vehicles = [Vehicle(c, clock.now()) for c in configs]
    links = [Link(c.sysid) for c in configs]
    # Ports need not be contiguous: step from the first to the second.
    fleet = Fleet(
        vehicles, links, gcs_port_base=ports[0], port_step=ports[1] - ports[0], clock=clock
    )
    await fleet.start()
    try:
        while not {1, 2} <= {s for s, mid in got if mid == 0}:
            await asyncio.sleep(0.01)
        fleet.kill(1)
        # What vehicle 1 sent before it died may still wait in the ground's socket.
        await asyncio.sleep(0.2)
        killed_at = len(got)
        t0 = clock.now()
        while clock.now() - t0 < 10.0:  # ten vehicle seconds: ten heartbeats of vehicle 2
            await asyncio.sleep(0.02)
        after = got[killed_at:]
        return {
            "after": after,
            "alive": [v.alive for v in fleet.vehicles],
            "stats": fleet.stats,
            "endpoints": fleet.endpoints(),
        }
    finally:
        await fleet.stop()
        for t in transports:
            t.close()


def test_in_process_fleet_kill_silences_only_that_vehicle() -> None:
    import asyncio

    r = asyncio.run(_in_process_fleet())
    assert r["alive"] == [False, True]
    senders = {s for s, _ in r["after"]}
    assert senders == {2}
    assert sum(1 for s, mid in r["after"] if mid == 0) >= 9
    assert [e.sysid for e in r["endpoints"]] == [1, 2]
