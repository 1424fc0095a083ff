"""fly's own UDP ports under hostile datagrams while it flies: every step decided.

A stranger (another system id, from another address) sends fly's listening
ports a share of ``tests/wire_fuzz.py``'s stream (random bytes, truncated,
bit-flipped and lying frames, MAVLink 1, absurd fields) during a whole short
mission.  fly must drop and count it and fly the search as it would have.
Frames that pretend to come from the vehicle itself are signing's business
(tests/mavsearch/fly/test_fly_options.py), not this test's.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
from wire_fuzz import blast

from mavsearch.scenario import load_scenario

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"
STEPS = 20
PER_PORT = 3_000
BURST = 100
STRANGER = 200


@pytest.mark.xdist_group("fast-clock-flights")  # garbage at fly while it flies: keep apart
def test_fly_drops_and_counts_garbage_and_decides_every_step(emulator_factory: Any,
                                                             tmp_path: Path) -> None:
    scenario = tmp_path / "scenario.toml"
    scenario.write_text(DEMO.read_text().replace("steps = 120", f"steps = {STEPS}"))
    n = len(load_scenario(scenario).vehicles)
    emu = emulator_factory(vehicles=n, speed=5.0, scenario=scenario)
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports)
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls, "--mission",
         str(scenario), "--json", "--out", str(out)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    log = out / "flight.jsonl"

    def fuzz() -> None:
        # Once the search runs (fly's ports are open and it has decided), a burst at
        # each port in turn, spread over the mission.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            if log.exists() and '"kind":"decision"' in log.read_text():
                break
            time.sleep(0.2)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for burst in range(PER_PORT // BURST):
                for i, port in enumerate(emu.gcs_ports):
                    blast(s, ("127.0.0.1", port), BURST, seed=1000 * i + burst,
                          target=i + 1, source=STRANGER, burst=BURST, pause_s=0.0)
                time.sleep(0.05)

    sender = threading.Thread(target=fuzz, daemon=True)
    sender.start()
    stdout, stderr = proc.communicate(timeout=240)
    sender.join(timeout=60)
    assert proc.returncode == 0, stderr
    summary = json.loads(stdout)
    assert summary["steps"] == STEPS
    records = [json.loads(line) for line in (out / "flight.jsonl").read_text().splitlines()]
    decided = {(r["step"], r["vehicle"]) for r in records if r.get("kind") == "decision"}
    assert decided == {(k, v) for k in range(STEPS) for v in range(1, n + 1)}
    garbage = sum(v["garbage"] for v in summary["fly"]["vehicles"])
    assert garbage > 0
