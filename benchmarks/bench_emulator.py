"""Emulator cost: CPU per vehicle at real time, and how fast a small fleet can run.

Starts ``python -m sim_autopilot`` as a child process, binds every vehicle's
ground port here and drains it (counting datagrams and heartbeats without
parsing them), arms the vehicles and sends them off (takeoff; they then
loiter, so the fixed-wing model runs all the time), and reads the child's CPU
time from ``/proc/<pid>/stat`` over the measured window (start-up excluded).

    python benchmarks/bench_emulator.py            # both tables
    python benchmarks/bench_emulator.py --quick    # shorter runs

Table 1: N vehicles at real time with PX4's default stream rates.
Table 2: the paper's 4-vehicle scenario at increasing --speed: CPU of one core,
and the heartbeats and all telemetry received against the nominal rates x speed
(each stream sends at most telemetry.MAX_BURST messages per tick, so a ratio
below 1 means telemetry is thinned, not that vehicle time lags: kinematics,
mission timers and camera frames follow vehicle time at any speed).
"""

from __future__ import annotations

import argparse
import os
import selectors
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M

from mavsearch.fly.demo import free_port_base
from sim_autopilot.telemetry import DEFAULT_RATES_HZ

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "missions" / "paper-5.2-moving-targets.toml"


@dataclass
class Result:
    vehicles: int
    speed: float
    wall_s: float
    cpu_s: float
    datagrams: int
    heartbeats: int

    @property
    def cpu_pct(self) -> float:
        return 100.0 * self.cpu_s / self.wall_s


def _cpu_s(pid: int) -> float:
    """utime + stime of a live process (Linux /proc), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(vehicles: int, speed: float, seconds: float, scenario: Path | None = None) -> Result:
    base = free_port_base(vehicles, step=1)
    sinks = []
    sel = selectors.DefaultSelector()
    for i in range(vehicles):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        s.bind(("127.0.0.1", base + i))
        s.setblocking(False)
        sel.register(s, selectors.EVENT_READ, i)
        sinks.append(s)
    cmd = [sys.executable, "-m", "sim_autopilot"]
    if scenario is not None:
        cmd.append(str(scenario))
    else:
        cmd += ["--vehicles", str(vehicles)]
    warmup = 2.0
    cmd += [
        "--gcs-port-base",
        str(base),
        "--port-step",
        "1",
        "--speed",
        str(speed),
        "--duration",
        str(seconds + warmup),
    ]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL)
    mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
    commanded: set[int] = set()
    datagrams = heartbeats = 0
    t_start = time.monotonic()
    t_measure = t_start + warmup
    counting = False
    cpu0 = cpu1 = 0.0
    while proc.poll() is None:
        now = time.monotonic()
        if not counting and now >= t_measure:
            counting, datagrams, heartbeats = True, 0, 0
            cpu0, t_measure = _cpu_s(proc.pid), now
        if now > t_start + warmup + seconds:
            cpu1 = _cpu_s(proc.pid)
            break
        for key, _ in sel.select(0.05):
            s, i = key.fileobj, key.data
            while True:
                try:
                    data, addr = s.recvfrom(4096)  # type: ignore[union-attr]
                except BlockingIOError:
                    break
                datagrams += 1
                # MAVLink 2: message id in bytes 7..9; one message per datagram.
                if len(data) > 9 and data[0] == 0xFD and data[7] == data[8] == data[9] == 0:
                    heartbeats += 1
                if i not in commanded:
                    commanded.add(i)
                    for msg in (
                        M.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                        M.MAVLink_command_long_message(i + 1, 1, 22, 0, *[float("nan")] * 7),
                    ):
                        s.sendto(msg.pack(mav), addr)  # type: ignore[union-attr]
    measured = time.monotonic() - t_measure
    proc.wait()
    for s in sinks:
        s.close()
    return Result(vehicles, speed, measured, cpu1 - cpu0, datagrams, heartbeats)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    secs = 5.0 if args.quick else 15.0
    print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}")
    print("\n| vehicles | speed | CPU % of a core | CPU ms/s per vehicle | datagrams/s |")
    print("|---:|---:|---:|---:|---:|")
    for n in (1, 10, 100):
        r = run(n, 1.0, secs)
        per_vehicle = 10 * r.cpu_pct / n
        print(f"| {n} | 1 | {r.cpu_pct:.1f} | {per_vehicle:.2f} | {r.datagrams / r.wall_s:.0f} |")
    per_vehicle_hz = sum(DEFAULT_RATES_HZ.values())
    print("\n| paper 4 vehicles | speed | CPU % of a core | heartbeats/s | ratio "
          "| telemetry msgs/s | nominal | ratio |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for speed in (1, 10, 100, 200, 500, 1000):
        r = run(4, float(speed), secs, scenario=PAPER)
        hb = r.heartbeats / r.wall_s
        msgs = r.datagrams / r.wall_s
        nominal = 4.0 * speed * per_vehicle_hz
        print(f"| §5.2 | {speed} | {r.cpu_pct:.1f} | {hb:.0f} | {hb / (4.0 * speed):.2f} "
              f"| {msgs:.0f} | {nominal:.0f} | {msgs / nominal:.2f} |")


if __name__ == "__main__":
    main()
