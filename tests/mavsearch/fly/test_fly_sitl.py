"""``mavsearch fly`` against real autopilots: ArduPilot and PX4 SITL (issue 8's acceptance).

Three vehicles of one kind per test, started as a user starts them
(tests/sitl_harness.py: own system id, home at the mission origin, x5), fly a
mission they can fly (missions/sitl-copter.toml, missions/sitl-plane.toml):
connect, wait until ready, arm, take off, run in, every step decided,
coverage within 0.1 of ``simulate`` on the same mission and seed, and the
vehicles end airborne in loiter; no SITL process dies.  Each is flown
through our payload (``sim-autopilot --attach``: our camera and radio on the
vehicle's own link); fly holds no world model, so it flies no vehicle without
a camera (tests/mavsearch/fly/test_fly_options.py).  Marked ``sitl``: they
run with ``make test-sitl SITL_DIR=...`` and skip, naming what is missing,
without ``MAVSEARCH_SITL_DIR``.  Each test leaves evidence.json (fly's exit,
its last messages, CPU per SITL process) and the SITL logs in its tmp dir.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from emulator_harness import free_port_base, start_attach
from sitl_harness import SITL_DIR_ENV, SitlProcess, SitlSwarm, locate, require

from mavsearch.scenario import load_scenario
from mavsearch.simulate import simulate

REPO = Path(__file__).resolve().parents[3]
MISSIONS = REPO / "missions"
FLY_TIMEOUT_S = 1200.0  # wall: boot, readiness, take-off, run-in and 40 steps at x5, loaded
COVERAGE_TOLERANCE = 0.1

# payload: through sim-autopilot --attach (our camera and radio on the vehicle's link).
CASES = [(a, k, how) for how in ("payload",) for a, k in
         (("px4", "copter"), ("px4", "plane"), ("ardupilot", "copter"), ("ardupilot", "plane"))]


def fly(urls: str, mission: Path, out: Path) -> tuple[int, str, str]:
    """The real CLI, as a user runs it; Ctrl-C (SIGINT) at the time limit, so fly still
    tells the vehicles to loiter and writes its report."""
    cmd = [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls, "--mission",
           str(mission), "--json", "--out", str(out), "--connect-timeout", "60"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        stdout, stderr = proc.communicate(timeout=FLY_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        try:
            stdout, stderr = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
        stderr += f"\n[test] fly did not finish within {FLY_TIMEOUT_S:g} s: SIGINT sent"
    return proc.returncode, stdout, stderr


def vehicle_state(p: SitlProcess, timeout: float = 20.0) -> dict[str, Any]:
    """Mode, armed and height above home of one vehicle, read by a second ground station
    (after fly and our payload have let go of the first link)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(p.second_url, source_system=246, autoreconnect=False)
    state: dict[str, Any] = {"vehicle": p.name}
    try:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not {"mode", "rel_alt_m"} <= state.keys():
            msg = conn.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True,
                                  timeout=1.0)
            if msg is None or msg.get_srcSystem() != p.sysid:
                continue
            if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                if "mode" not in state:  # ArduPilot streams nothing on a link unasked
                    conn.mav.command_long_send(
                        p.sysid, 1, mavutil.mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                        33, 200_000, 0, 0, 0, 0, 0)  # GLOBAL_POSITION_INT at 5 Hz
                state["mode"] = mavutil.mode_string_v10(msg)
                state["armed"] = bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif msg.get_type() == "GLOBAL_POSITION_INT":
                state["rel_alt_m"] = msg.relative_alt / 1000.0
    finally:
        conn.close()
    return state


def evidence(path: Path, *, rc: int | None, stderr: str, summary: dict[str, Any] | None,
             swarm: SitlSwarm, states: list[dict[str, Any]], sim_coverage: float) -> None:
    now = time.monotonic()
    path.write_text(json.dumps({
        "fly_exit": rc,
        "fly_stderr_tail": stderr.splitlines()[-60:],
        "coverage": summary.get("coverage") if summary else None,
        "simulate_coverage": sim_coverage,
        "steps": summary.get("steps") if summary else None,
        "speed_factor": summary["fly"].get("speed_factor") if summary else None,
        "notes": summary["fly"].get("notes") if summary else None,
        "sitl": [{"name": p.name, "sysid": p.sysid, "url": p.url, "alive": p.alive(),
                  "exit": p.proc.returncode, "cpu_s": round(p.cpu_s(), 1),
                  "wall_s": round(now - p.started, 1)} for p in swarm.procs],
        "after": states,
    }, indent=1))


@pytest.mark.sitl
@pytest.mark.xdist_group("sitl")  # one swarm at a time: they share the CPU and PX4's ports
@pytest.mark.timeout(FLY_TIMEOUT_S + 300)
@pytest.mark.parametrize(("autopilot", "kind", "how"), CASES,
                         ids=[f"{a}-{k}-{h}" for a, k, h in CASES])
def test_three_vehicles_fly_the_search(autopilot: str, kind: str, how: str,
                                       sitl_swarm: SitlSwarm, tmp_path: Path) -> None:
    require(autopilot, kind)
    mission = MISSIONS / f"sitl-{kind}.toml"
    sc = load_scenario(mission)
    sim = simulate(sc, 0)
    procs = getattr(sitl_swarm, autopilot)(kind, sc)
    out = tmp_path / "fly"
    attach, attach_lines = None, []
    urls = ",".join(p.url for p in procs)
    if how == "payload":
        ground = free_port_base(len(procs))
        attach, attach_lines = start_attach(mission, [p.url for p in procs], ground)
        urls = ",".join(f"udpin:127.0.0.1:{ground + i}" for i in range(len(procs)))
    try:
        rc, stdout, stderr = fly(urls, mission, out)
    finally:
        if attach is not None:
            attach.terminate()
            attach.wait(15)
    stderr += "".join(f"\n[attach] {line}" for line in attach_lines)
    summary = None
    with contextlib.suppress(json.JSONDecodeError):
        summary = json.loads(stdout) if stdout.strip() else None
    states = [vehicle_state(p) for p in procs if p.alive()]
    sim_cov = float(sim.coverage_curve[-1])
    evidence(tmp_path / "evidence.json", rc=rc, stderr=stderr, summary=summary,
             swarm=sitl_swarm, states=states, sim_coverage=sim_cov)
    tail = "\n".join(stderr.splitlines()[-25:])

    assert not sitl_swarm.dead(), "a SITL process died:\n" + "\n".join(sitl_swarm.dead())
    assert rc == 0, f"fly exited {rc}:\n{tail}"
    assert summary is not None and summary["steps"] == sc.steps, tail
    records = [json.loads(line) for line in (out / "flight.jsonl").read_text().splitlines()]
    decided = {(r["step"], r["vehicle"]) for r in records if r["kind"] == "decision"}
    missing = sorted({(k, v) for k in range(sc.steps) for v in range(1, len(procs) + 1)}
                     - decided)
    assert not missing, f"steps not decided (step, vehicle): {missing[:10]} ... of {len(missing)}"
    # Coverage is whole cells over the grid: exactly 0.1 apart is within (float noise).
    assert abs(summary["coverage"] - sim_cov) <= COVERAGE_TOLERANCE + 1e-9, \
        f"coverage {summary['coverage']:.3f}, simulate {sim_cov:.3f}"
    notes = [r.get("text", "") for r in records if r["kind"] == "note"]
    assert f"{len(procs)} vehicle(s) told to loiter" in notes, notes[-5:]
    if how == "payload":
        assert "simulating its camera" not in " ".join(notes), notes  # our payload's camera
        assert attach is not None and attach.returncode == 0
    # ArduCopter holds in GUIDED: its LOITER follows the pilot's throttle, which SITL
    # holds at minimum, so a copter parked in LOITER lands and disarms.
    holds = ("LOITER", "RTL", "HOLD") + (("GUIDED",) if (autopilot, kind) == (
        "ardupilot", "copter") else ())
    for st in states:
        assert st.get("armed") and st.get("rel_alt_m", 0.0) > 5.0, st  # still flying
        assert any(w in st.get("mode", "") for w in holds), st


# ---------------------------------------------------------------- without SITL


def test_sitl_tests_say_what_is_missing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The reason a sitl test skips names the variable or the path it looked for."""
    monkeypatch.delenv(SITL_DIR_ENV, raising=False)
    assert SITL_DIR_ENV in str(locate("ardupilot", "copter"))
    reason = locate("ardupilot", "plane", root=tmp_path)
    assert isinstance(reason, str)
    assert str(tmp_path / "ardupilot/build/sitl/bin/arduplane") in reason
    reason = locate("px4", "copter", root=tmp_path)
    assert isinstance(reason, str) and str(tmp_path / "px4/build/px4_sitl_default") in reason
    (tmp_path / "px4/build/px4_sitl_default/bin").mkdir(parents=True)
    (tmp_path / "px4/build/px4_sitl_default/etc").mkdir()
    (tmp_path / "px4/build/px4_sitl_default/bin/px4").write_text("")
    assert locate("px4", "plane", root=tmp_path) == (
        tmp_path / "px4/build/px4_sitl_default/bin/px4", tmp_path / "px4/build/px4_sitl_default")
