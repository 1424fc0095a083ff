"""The demo flown by ``mavsearch fly`` on ArduPilot-style emulated vehicles (copter, plane).

The emulator's ``--autopilot ardupilot`` personality plays what real ArduPilot
SITL did (legacy MISSION_REQUEST, home at item 0, NaN kills the process,
GUIDED take-off for copters and a NAV_TAKEOFF item for planes, WPNAV_SPEED,
a finished mission that stays stopped or RTLs): fly must get through all of
it without a shim (docs/architecture.md, "Real autopilots").
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from emulator_harness import control, fly_against

REPO = Path(__file__).resolve().parents[3]
STEPS = 8


@pytest.mark.parametrize("vehicle_type", ["multicopter", "fixed-wing"])
def test_demo_flies_on_ardupilot_vehicles(emulator_factory: Any, tmp_path: Path,
                                          vehicle_type: str) -> None:
    scen = tmp_path / "demo.toml"
    scen.write_text((REPO / "missions" / "demo.toml").read_text()
                    .replace("steps = 120", f"steps = {STEPS}"))
    emu = emulator_factory("--autopilot", "ardupilot", "--vehicle-type", vehicle_type,
                           "--control-port", "0", "--radio-range", "0", vehicles=3,
                           speed=10.0, scenario=scen)
    summary, records = fly_against(emu, scen, tmp_path / "out", "--radio", "local",
                                   timeout=240)
    assert summary["steps"] == STEPS
    connected = [r for r in records if r.get("event") == "connected"]
    assert [r["autopilot"] for r in connected] == ["ArduPilot"] * 3
    # Every vehicle decided every step, and no upload failed.
    decided = {(r["step"], r["vehicle"]) for r in records if r["kind"] == "decision"}
    assert len(decided) == 3 * STEPS
    uploads = [r for r in records if r["kind"] == "upload"]
    assert uploads and not [r for r in uploads if "failed" in r]
    # Speeds were set where the vehicle keeps them (WPNAV_SPEED / AIRSPEED_CRUISE).
    name = "WPNAV_SPEED" if vehicle_type == "multicopter" else "AIRSPEED_CRUISE"
    assert sum(name in r.get("text", "") for r in records if r["kind"] == "note") == 3
    # Nothing fly sent killed an autopilot (a NaN would have), and all are still flying.
    counters = control(emu, cmd="counters")
    assert set(counters["fpe_traps"].values()) == {0}
    assert all(counters["alive"].values())


@pytest.mark.parametrize("vehicle_type", ["multicopter", "fixed-wing"])
def test_demo_flies_on_strict_px4_vehicles(emulator_factory: Any, tmp_path: Path,
                                           vehicle_type: str) -> None:
    """PX4 as its SITL behaved after boot (``--px4-strict``): legacy MISSION_REQUEST
    until fly sends MISSION_ITEM_INT, a mission startable about a second after its ACK,
    SET_CURRENT onto a DO item runs it and reports the next."""
    scen = tmp_path / "demo.toml"
    scen.write_text((REPO / "missions" / "demo.toml").read_text()
                    .replace("steps = 120", f"steps = {STEPS}"))
    emu = emulator_factory("--px4-strict", "--vehicle-type", vehicle_type, vehicles=3,
                           speed=10.0, scenario=scen)
    out = tmp_path / "out"
    summary, records = fly_against(emu, scen, out, timeout=240)
    assert summary["steps"] == STEPS
    decided = {(r["step"], r["vehicle"]) for r in records if r["kind"] == "decision"}
    assert len(decided) == 3 * STEPS
    if vehicle_type == "fixed-wing":  # it would refuse every mission without a landing
        notes = " ".join(r.get("text", "") for r in records if r["kind"] == "note")
        assert "MIS_TKO_LAND_REQ 2 -> 0 for the search" in notes
    uploads = [r for r in records if r["kind"] == "upload"]
    assert uploads and not [r for r in uploads if "failed" in r]
