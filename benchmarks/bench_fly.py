"""The paper §5.2 mission flown end to end over MAVLink: ``mavsearch fly`` against the emulator.

Not a test: starts ``python -m sim_autopilot SCENARIO`` and ``python -m mavsearch
fly`` as two processes on free loopback ports, for each speed factor, and
prints a rich table (``--markdown``: the rows for docs/performance.md, section
"Flying over MAVLink"): wall time, the speed factor achieved (vehicle time /
wall time during the search), CPU seconds of the planner and of the emulator
(from ``wait4``), and how closely the flight followed its plan.

    python benchmarks/bench_fly.py [--speeds 50,100] [--steps 600] [--radio mesh] [--one-port]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rich.console import Console

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tables import markdown, rich_table  # noqa: E402  (benchmarks/tables.py)

from mavsearch.fly.demo import free_port_base  # noqa: E402
from mavsearch.scenario import load_scenario  # noqa: E402
from mavsearch.simulate import simulate  # noqa: E402


def _cpu(ru: Any) -> float:
    return float(ru.ru_utime + ru.ru_stime)


def _identical(scenario: str, log: Path, steps: int) -> float:
    """Fraction of fly's decisions equal to simulate's (same scenario, seed 0)."""
    sim = simulate(load_scenario(scenario), 0, steps=steps)
    same = total = 0
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        if rec["kind"] != "decision" or rec["step"] + 1 >= steps:
            continue
        total += 1
        same += tuple(rec["cell"]) == tuple(sim.tracks[rec["step"] + 1, rec["vehicle"] - 1, :2])
    return same / max(total, 1)


def fly_once(scenario: str, speed: float, steps: int | None, radio: str,
             vehicle_type: str, one_port: bool = False) -> dict[str, Any]:
    n = len(load_scenario(scenario).vehicles)
    base = free_port_base(n)
    step = 0 if one_port else 10
    emu_cmd = [sys.executable, "-m", "sim_autopilot", scenario, "--gcs-port-base", str(base),
               "--port-step", str(step), "--speed", f"{speed:g}", "--vehicle-type", vehicle_type]
    if radio == "local":
        emu_cmd += ["--radio-range", "0"]
    with tempfile.TemporaryDirectory() as tmp:
        emu = subprocess.Popen(emu_cmd, cwd=ROOT, stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
        urls = (f"udpin:127.0.0.1:{base}#1-{n}" if one_port else
                ",".join(f"udpin:127.0.0.1:{base + 10 * i}" for i in range(n)))
        fly_cmd = [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls, "--mission",
                   scenario, "--json", "--radio", radio, "--out", str(Path(tmp) / "out")]
        if steps:
            fly_cmd += ["--steps", str(steps)]
        t0 = time.perf_counter()
        out_path = Path(tmp) / "stdout.json"
        with out_path.open("w") as out:
            fly = subprocess.Popen(fly_cmd, cwd=ROOT, stdout=out, stderr=subprocess.DEVNULL)
            _, status, fly_ru = os.wait4(fly.pid, 0)
        wall = time.perf_counter() - t0
        emu.send_signal(signal.SIGINT)
        _, _, emu_ru = os.wait4(emu.pid, 0)
        fly.returncode = os.waitstatus_to_exitcode(status)
        emu.returncode = 0
        if fly.returncode != 0:
            raise SystemExit(f"fly exited {fly.returncode} at speed {speed}")
        summary = json.loads(out_path.read_text())
        identical = _identical(scenario, Path(tmp) / "out" / "flight.jsonl", summary["steps"])
    f = summary["fly"]
    decisions = sum(summary["modes"].values())
    return {
        "speed": speed,
        "steps": summary["steps"],
        "mission_s": f["mission_s"],
        "wall_s": wall,
        "search_wall_s": summary["wall_s"],
        "speed_seen": f["speed_factor"],
        "fly_cpu_s": _cpu(fly_ru),
        "emu_cpu_s": _cpu(emu_ru),
        "coverage": summary["coverage"],
        "captured": sum(summary["captured"].values()),
        "targets": sum(summary["targets"].values()),
        "exchanges": summary["exchanges"],
        "on_plan": 1 - f["cell_mismatch"] / max(decisions, 1),
        "identical": identical,
        "missed": f["missed_frames"],
        "uploads": sum(v["uploads"] for v in f["vehicles"]),
        "retries": sum(v["upload_retries"] for v in f["vehicles"]),
        "bytes_per_msg": f["radio_bytes_per_message"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "missions" / "paper-5.2-moving-targets.toml"))
    ap.add_argument("--speeds", default="50,100")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--radio", default="mesh", choices=("mesh", "local"))
    ap.add_argument("--vehicle-type", default="fixed-wing", choices=("fixed-wing", "multicopter"))
    ap.add_argument("--one-port", action="store_true",
                    help="all vehicles on one ground port (--port-step 0, fly URL#1-N)")
    ap.add_argument("--markdown", action="store_true")
    args = ap.parse_args()
    rows = [fly_once(args.scenario, float(s), args.steps, args.radio, args.vehicle_type,
                     args.one_port)
            for s in args.speeds.split(",")]
    cols = ["speed", "steps", "mission_s", "wall_s", "speed_seen", "fly_cpu_s", "emu_cpu_s",
            "coverage", "captured", "exchanges", "on_plan", "identical", "missed", "uploads",
            "retries",
            "bytes_per_msg"]
    def fmt(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) and abs(v) < 10 else (
            f"{v:.1f}" if isinstance(v, float) else str(v))

    cells = [[fmt(r[c]) for c in cols] for r in rows]
    Console().print(rich_table(f"fly {Path(args.scenario).name} over MAVLink "
                               f"({args.vehicle_type}, radio {args.radio})", cols, cells))
    if args.markdown:
        print(markdown(cols, cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
