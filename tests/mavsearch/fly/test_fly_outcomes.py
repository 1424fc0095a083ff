"""What fly reports and how it ends, around a flight: an emulator flown twice, restarted,
a vehicle rebooted, every vehicle lost, stop signals, a killed demo and its report
rebuilt from flight.jsonl.  All against the emulator over loopback UDP."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import control, start_emulator

from mavsearch.fly.cli import EXIT_COMPLETED, EXIT_INTERRUPTED, EXIT_VEHICLES_LOST

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"
SPEED = 40.0


def _short(tmp: Path, steps: int) -> Path:
    path = tmp / "short.toml"
    path.write_text(DEMO.read_text().replace("steps = 120", f"steps = {steps}"))
    return path


def _fly(emu: Any, scenario: Path, out: Path, *args: str) -> subprocess.Popen[str]:
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports)
    return subprocess.Popen(
        [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls, "--mission", str(scenario),
         "--json", "--out", str(out), *args],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _records(out: Path) -> list[dict[str, Any]]:
    path = out / "flight.jsonl"
    if not path.exists():
        return []
    lines = path.read_text().splitlines()
    recs = []
    for line in lines:
        try:
            recs.append(json.loads(line))
        except json.JSONDecodeError:  # the line being written
            break
    return recs


def _wait_for(out: Path, what: Any, timeout: float = 90.0) -> list[dict[str, Any]]:
    """Until ``what(records)`` holds (polling flight.jsonl)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        recs = _records(out)
        if what(recs):
            return recs
        time.sleep(0.05)
    kinds = [r['kind'] for r in _records(out)][-20:]
    raise AssertionError(f"flight.jsonl never showed it: {kinds}")


def _steps(n: int) -> Any:
    return lambda recs: sum(r["kind"] == "step" for r in recs) >= n


def _end(proc: subprocess.Popen[str], timeout: float = 120.0) -> tuple[int, dict[str, Any], str]:
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, (json.loads(stdout) if stdout.strip() else {}), stderr


def _timeline(out: Path) -> list[dict[str, str]]:
    with (out / "timeline.csv").open() as fh:
        return list(csv.DictReader(fh))


def _events(recs: list[dict[str, Any]], vehicle: int | None = None) -> list[str]:
    return [r["event"] for r in recs if r["kind"] == "link" and r.get("report")
            and (vehicle is None or r["vehicle"] == vehicle)]


# ---------------------------------------------------------------------- flying twice


def test_flying_twice_against_one_emulator_flies_two_searches(emulator_factory: Any,
                                                               tmp_path: Path) -> None:
    scen = _short(tmp_path, 10)
    emu = emulator_factory("--control-port", "0", vehicles=3, speed=SPEED, scenario=scen)
    summaries = []
    starts = []
    for run in (1, 2):
        out = tmp_path / f"out{run}"
        code, summary, err = _end(_fly(emu, scen, out))
        assert code == EXIT_COMPLETED, err
        summaries.append(summary)
        c = control(emu, cmd="counters")
        starts.append(c["now_s"] - c["mission_s"])  # the emulator's mission start
    for s in summaries:
        assert s["end_reason"] == "completed"
        assert s["steps"] == s["steps_flown"] == 10
        assert s["fly"]["missed_frames"] <= 3  # of 30: frames came, every step decided
        assert s["coverage"] > s["coverage_curve"][0] > 0
        assert s["exchanges"] > 0
    # The second search started its own mission clock (R(t), faults) with its cameras ...
    assert starts[1] > starts[0] + 9 * 5.0
    # ... and saw no frame of the first (the cameras were stopped first).
    assert all(v["stale_frames"] <= 3 for v in summaries[1]["fly"]["vehicles"])
    # Same world, same seed, same start cells: step 0 observes the same cells.
    assert summaries[1]["coverage_curve"][0] == summaries[0]["coverage_curve"][0]


# ---------------------------------------------------------------------- all lost


def test_every_vehicle_lost_ends_non_zero_saying_what_was_flown(tmp_path: Path) -> None:
    emu = start_emulator(vehicles=3, speed=SPEED, scenario=DEMO)
    out = tmp_path / "out"
    try:
        proc = _fly(emu, DEMO, out, "--lost-wait", "0")  # the wall floor: 10 s
        _wait_for(out, _steps(12))
        emu.proc.kill()  # the emulator dies: every vehicle at once
        emu.proc.wait()
        code, summary, err = _end(proc)
    finally:
        emu.stop()
    assert code == EXIT_VEHICLES_LOST, err
    assert summary["end_reason"] == "all vehicles lost"
    recs = _records(out)
    flown = [r["step"] for r in recs if r["kind"] == "step" and any(r["alive"])]
    last = max(flown)
    decided = max(r["step"] for r in recs if r["kind"] == "decision")
    assert summary["last_step_flown"] == last == decided  # no step reported that was not flown
    assert summary["steps"] == summary["steps_flown"] == last + 1 < 120
    assert summary["fly"]["mission_s"] == last * 5.0
    rows = _timeline(out)
    assert len(rows) == last + 1 and int(rows[-1]["alive"]) > 0
    assert len({f["vehicle"] for f in summary["failures"]}) == 3 and summary["alive_end"] > 0
    for v in summary["fly"]["vehicles"]:
        assert v["status"] == "lost"
        assert abs(v["last_heard_mission_s"] - last * 5.0) <= 2 * 5.0  # heard until the end
    assert any("none came back" in n for n in summary["fly"]["notes"])
    assert (out / "map.png").stat().st_size > 0


# ---------------------------------------------------------------------- reboots


@pytest.mark.xdist_group("fast-clock-flights")
def test_emulator_restarted_mid_mission_brings_every_vehicle_back(tmp_path: Path) -> None:
    scen = _short(tmp_path, 70)
    emu = start_emulator(vehicles=3, speed=SPEED, scenario=scen)
    out = tmp_path / "out"
    again = None
    try:
        proc = _fly(emu, scen, out, "--lost-wait", "600")
        _wait_for(out, _steps(10))
        emu.proc.kill()
        emu.proc.wait()
        _wait_for(out, lambda r: _events(r).count("lost") == 3, 30)
        # The same ground ports: booted again, disarmed on the ground, clocks from 0.
        again = start_emulator(vehicles=3, speed=SPEED, scenario=scen,
                               gcs_port_base=emu.gcs_ports[0])
        code, summary, err = _end(proc, 180)
    finally:
        emu.stop()
        if again is not None:
            again.stop()
    assert code == EXIT_COMPLETED, err
    recs = _records(out)
    for v in (1, 2, 3):
        ev = _events(recs, v)
        assert ev[:3] == ["lost", "relaunching", "relaunched"], ev
    relaunched = {r["vehicle"]: r["first_step"] for r in recs
                  if r["kind"] == "link" and r.get("event") == "relaunched"}
    back = min(relaunched.values())
    assert back < 70
    # Back in the search: they decide again, armed and in the air.
    dec = {(r["step"], r["vehicle"]) for r in recs if r["kind"] == "decision"}
    for v, first in relaunched.items():
        assert any((k, v) in dec for k in range(first, 70)), v
    tele = [r for r in recs if r["kind"] == "telemetry" and "step" in r and r["step"] >= back + 2
            and r["status"] == "searching"]
    assert tele and all(t["armed"] and t["rel_alt_m"] > 20 for t in tele)
    assert summary["failures"] == [] and summary["alive_end"] == 3
    assert summary["steps"] == 70 and summary["steps_flown"] < 70  # the gap is not "flown"
    assert all(v["relaunched"] == 1 for v in summary["fly"]["vehicles"])


def test_a_rebooted_vehicle_is_relaunched_before_it_rejoins(emulator_factory: Any,
                                                            tmp_path: Path) -> None:
    scen = _short(tmp_path, 60)
    emu = emulator_factory("--control-port", "0", vehicles=3, speed=SPEED, scenario=scen)
    out = tmp_path / "out"
    proc = _fly(emu, scen, out)
    _wait_for(out, _steps(8))
    assert control(emu, cmd="reboot", vehicle=2)["ok"]
    code, summary, err = _end(proc, 180)
    assert code == EXIT_COMPLETED, err
    recs = _records(out)
    ev = _events(recs, 2)
    assert "relaunching" in ev and "relaunched" in ev and "relaunch_failed" not in ev
    assert "rejoined" not in ev[:ev.index("relaunching")]  # never "rejoined" from the ground
    first = next(r["first_step"] for r in recs if r.get("event") == "relaunched")
    assert first < 60
    dec = {(r["step"], r["vehicle"]) for r in recs if r["kind"] == "decision"}
    assert all((k, 1) in dec and (k, 3) in dec for k in range(60))  # the others never waited
    assert any((k, 2) in dec for k in range(first, 60))
    uploads = [r for r in recs if r["kind"] == "upload" and r["vehicle"] == 2
               and r["step"] >= first and "failed" not in r]
    assert uploads
    v2 = summary["fly"]["vehicles"][1]
    assert v2["reboots"] == 1 and v2["relaunched"] == 1 and v2["status"] == "done"
    assert summary["failures"] == [] and summary["alive_end"] == 3


def test_a_vehicle_whose_frames_stop_but_which_flies_on_decides_every_step(
        emulator_factory: Any, tmp_path: Path) -> None:
    # Vehicle 2's camera takes nothing for 20 s of its time (four 5 s steps) while the
    # vehicle flies and talks on: it is not lost, and its steps are decided without an
    # observation (before, each such step went undecided and its plan fell behind).
    scen = _short(tmp_path, 30)
    emu = emulator_factory("--control-port", "0", vehicles=3, speed=SPEED, scenario=scen)
    out = tmp_path / "out"
    proc = _fly(emu, scen, out)
    _wait_for(out, _steps(8))
    assert control(emu, cmd="blind", vehicle=2, seconds=20.0)["ok"]
    code, summary, err = _end(proc, 180)
    assert code == EXIT_COMPLETED, err
    blinded = control(emu, cmd="counters", vehicle=2)["cameras"]["2"]["blinded"]
    assert blinded >= 3
    recs = _records(out)
    dec = {(r["step"], r["vehicle"]) for r in recs if r["kind"] == "decision"}
    assert all((k, v) in dec for k in range(30) for v in (1, 2, 3))
    assert summary["fly"]["missed_frames"] >= blinded - 1  # the frames were missing
    assert "lost" not in _events(recs, 2)
    assert summary["failures"] == [] and summary["alive_end"] == 3


# ---------------------------------------------------------------------- signals


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_loiters_and_writes_the_full_report(emulator_factory: Any,
                                                          tmp_path: Path, sig: int) -> None:
    emu = emulator_factory(vehicles=3, speed=20.0, scenario=DEMO)
    out = tmp_path / "out"
    proc = _fly(emu, DEMO, out)
    _wait_for(out, _steps(5))
    proc.send_signal(sig)
    code, summary, err = _end(proc, 60)
    assert code == EXIT_INTERRUPTED, err
    assert summary["end_reason"] == "interrupted" and summary["fly"]["interrupted"]
    for name in ("summary.json", "timeline.csv", "map.png", "coverage.png"):
        assert (out / name).stat().st_size > 0
    rows = _timeline(out)
    assert len(rows) == summary["steps"] == summary["steps_flown"]
    assert int(rows[-1]["alive"]) == summary["alive_end"] == 3  # the table and the rows agree
    notes = [r["text"] for r in _records(out) if r["kind"] == "note"]
    assert any(signal.Signals(sig).name in n for n in notes)
    assert any("3 vehicle(s) told to loiter" in n for n in notes)


def test_a_second_signal_aborts_at_once_keeping_flight_jsonl(emulator_factory: Any,
                                                             tmp_path: Path) -> None:
    emu = emulator_factory(vehicles=3, speed=2.0, scenario=DEMO)  # slow: the exit takes a while
    out = tmp_path / "out"
    proc = _fly(emu, DEMO, out)
    _wait_for(out, lambda r: sum(x.get("event") == "connected" for x in r) == 3)
    proc.send_signal(signal.SIGTERM)
    _wait_for(out, lambda r: any("SIGTERM" in x.get("text", "") for x in r), 30)
    proc.send_signal(signal.SIGTERM)
    code, _summary, err = _end(proc, 30)
    assert code == 128 + signal.SIGTERM, err
    assert "aborted" in err
    assert not (out / "summary.json").exists()
    recs = _records(out)  # kept, with what was done (the abort may come before its note)
    assert recs and any("SIGTERM: ending the search" in r.get("text", "") for r in recs)


# ---------------------------------------------------------------------- demo


def _children(pid: int) -> list[int]:
    """Processes whose parent is ``pid`` (Linux /proc)."""
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def _gone(pid: int, timeout: float = 15.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return True
        if state == "Z":
            return True
        time.sleep(0.05)
    return False


def _demo(tmp: Path, scenario: Path, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "mavsearch", "demo", str(scenario), "--speed",
                             "20", "--json", "--out", str(out)], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG")
def test_demo_sigterm_ends_cleanly_and_its_emulator_with_it(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _demo(tmp_path, DEMO, out)
    _wait_for(out, _steps(4))
    emulators = _children(proc.pid)
    assert len(emulators) == 1
    proc.send_signal(signal.SIGTERM)
    code, summary, err = _end(proc, 60)
    assert code == EXIT_INTERRUPTED, err
    assert summary["end_reason"] == "interrupted"
    assert _gone(emulators[0])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and PR_SET_PDEATHSIG")
def test_demo_killed_leaves_no_emulator_and_its_report_is_rebuilt_from_the_log(
        tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _demo(tmp_path, DEMO, out)
    _wait_for(out, _steps(9))
    emulators = _children(proc.pid)
    assert len(emulators) == 1
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=30)
    assert _gone(emulators[0])  # the kernel's parent-death signal stopped it
    assert not (out / "summary.json").exists()
    recs = _records(out)  # what the log holds, read independently of the rebuild
    steps = [r for r in recs if r["kind"] == "step"]
    while steps and not any(steps[-1]["alive"]):
        steps.pop()
    rebuilt = subprocess.run([sys.executable, "-m", "mavsearch", "report", str(out), "--json"],
                             cwd=REPO, capture_output=True, text=True, timeout=60)
    assert rebuilt.returncode == 0, rebuilt.stderr
    summary = json.loads(rebuilt.stdout)
    assert json.loads((out / "summary.json").read_text()) == summary
    assert summary["steps"] == len(steps) >= 9
    assert summary["coverage_curve"] == [s["coverage"] for s in steps]
    assert summary["exchanges"] == sum(s["exchanges"] for s in steps)
    caps = sorted((c[0], s["step"]) for s in steps for c in s["captures"])
    assert sorted((c["target"], c["step"]) for c in summary["captures"]) == caps
    assert summary["end_reason"].startswith("log ends") and summary["fly"]["interrupted"]
    rows = _timeline(out)
    assert [int(r["alive"]) for r in rows] == [sum(s["alive"]) for s in steps]
    assert (out / "map.png").stat().st_size > 0 and (out / "coverage.png").stat().st_size > 0
    modes = summary["modes"]
    assert sum(modes.values()) == sum(1 for r in recs if r["kind"] == "decision"
                                      and r["step"] < len(steps))
