"""fly's options against the emulator: signing, DO_REPOSITION dispatch, Ctrl-C, demo."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import control

from mavsearch.fly.cli import EXIT_INTERRUPTED
from mavsearch.fly.flightlog import FlightLog

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"


def _short(tmp: Path, steps: int) -> Path:
    path = tmp / "short.toml"
    path.write_text(DEMO.read_text().replace("steps = 120", f"steps = {steps}"))
    return path


def _fly_cmd(emu: Any, scenario: Path, *args: str) -> list[str]:
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports)
    return [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls,
            "--mission", str(scenario), *args]


def test_signed_links_fly_and_a_signing_mismatch_is_named(emulator_factory: Any,
                                                          tmp_path: Path) -> None:
    key = tmp_path / "key"
    key.write_text("correct horse battery staple\n")  # a passphrase: SHA-256 on both sides
    scen = _short(tmp_path, 8)
    emu = emulator_factory("--signing-key-file", str(key), vehicles=3, speed=40.0,
                           scenario=scen)
    ok = subprocess.run(_fly_cmd(emu, scen, "--signing-key-file", str(key), "--require-signing",
                                 "--json"), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0, ok.stderr
    summary = json.loads(ok.stdout)
    assert summary["steps"] == 8
    # Without the key, or with another, the vehicles would ignore our commands: fly
    # says which it is before it sends any, instead of "no COMMAND_ACK".
    other = tmp_path / "other"
    other.write_text("another passphrase\n")
    for args, why in [((), "signs its messages and fly has no key"),
                      (("--signing-key-file", str(other)), "signs with another key")]:
        bad = subprocess.run(_fly_cmd(emu, scen, *args, "--json"), cwd=REPO,
                             capture_output=True, text=True, timeout=120)
        assert bad.returncode == 2, bad.stderr
        last = bad.stderr.strip().splitlines()[-1]
        assert last.startswith("mavsearch fly: error: vehicle 1 (udpin:127.0.0.1:"), last
        assert why in last, last
        assert "correct horse" not in bad.stderr + bad.stdout  # the key is never printed


def test_ground_station_heartbeat_keeps_pace_with_vehicle_time(emulator_factory: Any,
                                                               tmp_path: Path) -> None:
    # At 40x a heartbeat a wall second is 40 s of silence to the vehicle, beyond
    # COM_DL_LOSS_T = 10 s: a vehicle set to hold on data-link loss would stop searching.
    scen = _short(tmp_path, 10)
    emu = emulator_factory("--param", "NAV_DLL_ACT=1", "--control-port", "0", vehicles=3,
                           speed=40.0, scenario=scen)
    out = tmp_path / "out"
    proc = subprocess.run(_fly_cmd(emu, scen, "--json", "--out", str(out)), cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["steps"] == 10
    records = [json.loads(x) for x in (out / "flight.jsonl").read_text().splitlines()]
    modes = [r["mode"] for r in records if r["kind"] == "telemetry" and "step" in r]
    assert len(modes) == 3 * 10
    assert set(modes) == {"AUTO.MISSION"}  # never HOLD: no vehicle lost its ground station
    # Once fly has gone, the vehicles do lose it; the emulator counts that.
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        losses = control(emu, cmd="counters")["datalink_losses"]
        if all(losses.values()):
            break
        time.sleep(0.1)
    assert losses == {"1": 1, "2": 1, "3": 1}


def test_reposition_dispatch(emulator_factory: Any, tmp_path: Path) -> None:
    scen = _short(tmp_path, 12)
    emu = emulator_factory(vehicles=3, speed=40.0, scenario=scen)
    out = tmp_path / "out"
    proc = subprocess.run(_fly_cmd(emu, scen, "--dispatch", "reposition", "--json",
                                   "--out", str(out)),
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["steps"] == 12
    ups = [json.loads(x) for x in (out / "flight.jsonl").read_text().splitlines()]
    repos = [u for u in ups if u["kind"] == "upload" and "reposition" in u]
    assert len(repos) >= 3 * 11  # one DO_REPOSITION per vehicle and step (the last may race)
    assert all(v["upload_failures"] == 0 for v in summary["fly"]["vehicles"])


def test_ctrl_c_loiters_and_writes_the_report(emulator_factory: Any, tmp_path: Path) -> None:
    emu = emulator_factory(vehicles=3, speed=20.0, scenario=DEMO)
    out = tmp_path / "out"
    proc = subprocess.Popen(_fly_cmd(emu, DEMO, "--json", "--out", str(out)), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "flight.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until a few steps are flown
        if log.exists() and log.read_text().count('"kind":"decision"') >= 15:
            break
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    summary = json.loads(stdout)
    assert summary["fly"]["interrupted"] is True
    assert 5 <= summary["steps"] < 120
    assert (out / "summary.json").exists() and (out / "map.png").exists()
    notes = [json.loads(x) for x in log.read_text().splitlines()]
    assert any(r["kind"] == "note" and "3 vehicle(s) told to loiter" in r["text"] for r in notes)


def test_ctrl_c_during_takeoff_loiters_at_once_and_writes_the_report(emulator_factory: Any,
                                                                     tmp_path: Path) -> None:
    emu = emulator_factory(vehicles=3, speed=2.0, scenario=DEMO)  # a take-off of many seconds
    out = tmp_path / "out"
    proc = subprocess.Popen(_fly_cmd(emu, DEMO, "--json", "--out", str(out)), cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = out / "flight.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:  # until fly has all three vehicles ...
        if log.exists() and log.read_text().count('"event":"connected"') == 3:
            break
        time.sleep(0.1)
    time.sleep(2.0)  # ... and has armed them and sent them up
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    summary = json.loads(stdout)
    assert summary["fly"]["interrupted"] is True and summary["steps"] == 0
    assert json.loads((out / "summary.json").read_text())["steps"] == 0
    records = [json.loads(x) for x in log.read_text().splitlines()]
    assert not any(r["kind"] == "decision" for r in records)
    assert any(r["kind"] == "note" and "3 vehicle(s) told to loiter" in r["text"]
               for r in records)
    g = emu.gcs(1)  # the vehicle itself, once fly has gone
    g.connect()
    hb = g.wait("HEARTBEAT", cond=lambda m: m.custom_mode == 4 << 16 | 3 << 24)
    assert hb is not None, "vehicle 1 is not in AUTO.LOITER"


def test_demo_runs_the_bundled_emulator(tmp_path: Path) -> None:
    scen = _short(tmp_path, 10)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "mavsearch", "demo", str(scen), "--speed", "40",
                           "--json", "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["steps"] == 10 and summary["uavs"] == 3
    assert (out / "flight.jsonl").exists() and (out / "coverage.png").exists()


def test_ctrl_c_at_the_terminal_stops_demo_cleanly(tmp_path: Path) -> None:
    # A terminal's Ctrl-C goes to the whole foreground process group: fly and the
    # emulator it started. The vehicles must still be there to be told to loiter.
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "mavsearch", "demo", str(DEMO), "--speed",
                             "20", "--json", "--out", str(out)], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    log = out / "flight.jsonl"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log.exists() and log.read_text().count('"kind":"decision"') >= 6:
            break
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == EXIT_INTERRUPTED, stderr
    assert json.loads(stdout)["fly"]["interrupted"] is True
    notes = [json.loads(x) for x in log.read_text().splitlines()]
    assert any(r["kind"] == "note" and "3 vehicle(s) told to loiter" in r["text"] for r in notes)


def test_without_a_camera_fly_stops_naming_the_vehicle(emulator_factory: Any,
                                                      tmp_path: Path) -> None:
    """fly takes camera frames over MAVLink only (it holds no world model): a vehicle
    that refuses the camera command (``--no-camera``, as a PX4 SITL without our camera)
    stops the flight before the search, naming it and the way to attach a camera, and
    the vehicles it launched are told to loiter."""
    import asyncio

    from mavsearch.fly import runner as runner_mod
    from mavsearch.fly.link import parse_url
    from mavsearch.scenario import load_scenario

    scen = _short(tmp_path, 10)
    emu = emulator_factory("--no-camera", vehicles=3, speed=40.0, scenario=scen)
    log = tmp_path / "flight.jsonl"
    opts = runner_mod.FlyOptions(
        scenario=load_scenario(scen),
        endpoints=[parse_url(f"udpin:127.0.0.1:{p}") for p in emu.gcs_ports])
    runner = runner_mod.Runner(opts, log=FlightLog(log))
    with pytest.raises(runner_mod.FlyError, match=r"no camera on vehicle 1 .*--attach"):
        asyncio.run(runner.run())
    assert runner.result.records == []  # no step flown on made-up frames
    notes = [json.loads(x) for x in log.read_text().splitlines()]
    assert any(r["kind"] == "note" and "3 vehicle(s) told to loiter" in r["text"] for r in notes)
