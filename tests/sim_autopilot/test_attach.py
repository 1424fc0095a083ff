"""``sim-autopilot --attach``: our camera and radio riding on another autopilot's link.

The "real" autopilot here is the emulator itself with ``--no-camera`` (it then
answers MAV_CMD_IMAGE_START_CAPTURE UNSUPPORTED, as a PX4/ArduPilot SITL does);
the attach process sits between it and ``mavsearch fly`` on real loopback UDP,
as a companion computer would.  Against real SITL: tests/mavsearch/fly/test_fly_sitl.py.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import REPO, free_port_base, start_attach

from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate

DEMO = REPO / "missions" / "demo.toml"


def short_demo(tmp: Path, steps: int) -> Path:
    path = tmp / "demo-short.toml"
    path.write_text(DEMO.read_text().replace("steps = 120", f"steps = {steps}"))
    return path


@pytest.mark.xdist_group("fast-clock-flights")  # see tests/mavsearch/fly/test_fly_paper.py
def test_fly_through_the_attached_camera_and_radio(emulator_factory: Any, tmp_path: Path) -> None:
    scenario = short_demo(tmp_path, 30)
    emu = emulator_factory("--no-camera", vehicles=3, speed=20.0, scenario=scenario)
    ground = free_port_base(3)
    urls = [f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports]
    attach, attach_lines = start_attach(scenario, urls, ground)
    try:
        out = tmp_path / "out"
        proc = subprocess.run(
            [sys.executable, "-m", "mavsearch", "fly", "--vehicles",
             ",".join(f"udpin:127.0.0.1:{ground + i}" for i in range(3)),
             "--mission", str(scenario), "--json", "--out", str(out)],
            cwd=REPO, capture_output=True, text=True, timeout=170)
    finally:
        attach.terminate()
        attach.wait(10)
        attach_err = attach.stderr.read() if attach.stderr else ""
    assert proc.returncode == 0, f"{proc.stderr}\nattach: {attach_lines}"
    assert attach.returncode == 0, attach_err
    summary = json.loads(proc.stdout)
    notes = " ".join(summary["fly"]["notes"])
    assert "simulating its camera" not in notes, notes  # the attached camera answered
    assert "no emulated radio" not in notes, notes  # and its radio carried the maps
    assert summary["steps"] == 30
    assert summary["exchanges"] > 0
    records = [json.loads(line) for line in (out / "flight.jsonl").read_text().splitlines()]
    decided = {(r["step"], r["vehicle"]) for r in records if r["kind"] == "decision"}
    assert decided == {(k, v) for k in range(30) for v in (1, 2, 3)}
    sim = simulate(load_scenario(scenario), 0)
    assert abs(summary["coverage"] - float(sim.coverage_curve[-1])) <= 0.1


def test_attach_bad_url_is_one_line_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "sim_autopilot", str(DEMO), "--attach", "tcp:127.0.0.1:5760,serial"],
        cwd=REPO, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "'serial'" in proc.stderr, proc.stderr
    proc = subprocess.run([sys.executable, "-m", "sim_autopilot", "--attach", "tcp:127.0.0.1:5760"],
                          cwd=REPO, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2 and "needs a SCENARIO" in proc.stderr, proc.stderr


def test_vehicle_clock_follows_the_vehicle_between_samples() -> None:
    """Frames are due on the vehicle's own clock: time_boot_ms, followed at its rate."""
    from sim_autopilot.attach import VehicleClock

    c = VehicleClock()
    assert c.now(0.0) is None
    c.sample(100.0, wall=10.0)
    assert c.now(10.5) == pytest.approx(100.5)  # rate 1 until measured
    c.sample(110.0, wall=12.0)  # x5 over two wall seconds
    assert c.rate == pytest.approx(5.0)
    assert c.now(12.2) == pytest.approx(111.0)
    c.sample(109.0, wall=12.3)  # a late, older sample does not move the clock back
    assert c.now(12.3) == pytest.approx(111.5)
    c.sample(3.0, wall=20.0)  # a reboot starts over
    assert c.now(20.0) == pytest.approx(3.0)
