"""Emulator cost: CPU per vehicle at real time, and how fast a small fleet can run.

Starts ``python -m sim_autopilot`` as a child process, binds every vehicle's
ground port here and drains it (counting datagrams by message id from the
MAVLink 2 header, without parsing them), arms the vehicles and sends them off
(takeoff; they then loiter, so the flight model runs all the time), and reads
the child's CPU time (user + system, ``/proc/<pid>/stat``) over the measured
window.  The window opens a warm-up after the emulator printed ``ready``, so
start-up (imports, sockets) is never in it, however loaded the machine is.

    python benchmarks/bench_emulator.py                 # both tables
    python benchmarks/bench_emulator.py --quick         # shorter runs
    python benchmarks/bench_emulator.py --fleets 100,250 --speeds none --markdown
    python benchmarks/bench_emulator.py --in-process --fleets 100,250   # the step loop only

Table 1: N vehicles at real time with PX4's default stream rates: CPU, and the
heartbeats and all telemetry received against the nominal rates.
Table 2: delivered / nominal per message type for the largest fleet.
Table 3: the paper's 4-vehicle scenario at increasing --speed: CPU of one core,
and the heartbeats and all telemetry received against the nominal rates x speed
(each stream sends at most telemetry.MAX_BURST messages per tick, so a ratio
below 1 means telemetry is thinned, not that vehicle time lags: kinematics,
mission timers and camera frames follow vehicle time at any speed).
"""

from __future__ import annotations

import argparse
import os
import selectors
import signal
import socket
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from anywhere, uninstalled

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M
from rich.console import Console
from tables import markdown, rich_table

from mavsearch.fly.demo import free_port_base
from sim_autopilot.telemetry import DEFAULT_RATES_HZ

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "missions" / "paper-5.2-moving-targets.toml"
READY_TIMEOUT_S = 300.0  # start-up of 250 vehicles on a loaded machine
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
PER_VEHICLE_HZ = sum(DEFAULT_RATES_HZ.values())


@dataclass
class Result:
    vehicles: int
    speed: float
    wall_s: float
    cpu_s: float
    by_id: Counter[int] = field(default_factory=Counter)  # datagrams per message id

    @property
    def cpu_pct(self) -> float:
        return 100.0 * self.cpu_s / self.wall_s

    @property
    def ms_per_vehicle_s(self) -> float:
        """CPU milliseconds per second of one vehicle's vehicle time."""
        return 1000.0 * self.cpu_s / (self.vehicles * self.speed * self.wall_s)

    @property
    def datagrams(self) -> int:
        return sum(self.by_id.values())

    def ratio(self, msg_id: int | None = None) -> float:
        """Received / nominal, for one message id or (None) all default streams."""
        if msg_id is None:
            got = sum(self.by_id[m] for m in DEFAULT_RATES_HZ)
            hz = PER_VEHICLE_HZ
        else:
            got, hz = self.by_id[msg_id], DEFAULT_RATES_HZ[msg_id]
        return got / (hz * self.vehicles * self.speed * self.wall_s)


def _cpu_s(pid: int) -> float:
    """utime + stime of a live process (Linux /proc), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _msg_id(data: bytes) -> int | None:
    """A MAVLink 2 frame's message id (bytes 7..9, little-endian); one frame per datagram."""
    if len(data) > 9 and data[0] == 0xFD:
        return data[7] | data[8] << 8 | data[9] << 16
    return None


def run(vehicles: int, speed: float, seconds: float, scenario: Path | None = None,
        warmup: float = 2.0) -> Result:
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
    cmd += ["--gcs-port-base", str(base), "--port-step", "1", "--speed", str(speed),
            # A safety net only: the benchmark stops it (SIGTERM) after the window.
            "--duration", str(READY_TIMEOUT_S + warmup + seconds)]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE)
    assert proc.stdout is not None
    os.set_blocking(proc.stdout.fileno(), False)
    sel.register(proc.stdout, selectors.EVENT_READ, None)
    mav = M.MAVLink(None, srcSystem=245, srcComponent=190)
    commanded: set[int] = set()
    by_id: Counter[int] = Counter()
    out = b""
    t_ready = t_measure = t_end = None
    deadline = time.monotonic() + READY_TIMEOUT_S
    cpu0 = cpu1 = 0.0
    try:
        while proc.poll() is None:
            now = time.monotonic()
            if t_ready is None and now > deadline:
                raise RuntimeError(f"the emulator did not get ready in {READY_TIMEOUT_S:.0f} s")
            if t_measure is not None and now >= t_measure and t_end is None:
                by_id.clear()
                cpu0, t_measure, t_end = _cpu_s(proc.pid), now, now + seconds
            if t_end is not None and now >= t_end:
                cpu1 = _cpu_s(proc.pid)
                break
            for key, _ in sel.select(0.05):
                if key.data is None:  # the emulator's stdout: wait for "ready"
                    out += os.read(proc.stdout.fileno(), 65536)
                    if t_ready is None and b"\nready:" in b"\n" + out:
                        t_ready = time.monotonic()
                        t_measure = t_ready + warmup
                    out = out[-4096:]
                    continue
                s, i = key.fileobj, key.data
                while True:
                    try:
                        data, addr = s.recvfrom(4096)  # type: ignore[union-attr]
                    except BlockingIOError:
                        break
                    by_id[_msg_id(data)] += 1  # type: ignore[index]
                    if i not in commanded:
                        commanded.add(i)
                        for msg in (
                            M.MAVLink_command_long_message(i + 1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                            M.MAVLink_command_long_message(i + 1, 1, 22, 0, *[float("nan")] * 7),
                        ):
                            s.sendto(msg.pack(mav), addr)  # type: ignore[union-attr]
        if t_end is None or cpu1 == 0.0:
            raise RuntimeError(f"the emulator exited early (status {proc.returncode})")
        measured = time.monotonic() - t_measure  # type: ignore[operator]
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for s in sinks:
            s.close()
    return Result(vehicles, speed, measured, cpu1 - cpu0, by_id)


class _StepClock:
    """Vehicle time that moves only when the benchmark says (Fleet.step's clock)."""

    def __init__(self) -> None:
        self.t = 0.0
        self.speed = 1.0

    def now(self) -> float:
        return self.t


def run_in_process(vehicles: int, seconds: float, tick_s: float = 0.02) -> float:
    """CPU ms per vehicle-second of the fleet's own work, without the event loop's
    timing: ``Fleet.step`` and the tick loop's look-ahead every ``tick_s`` of vehicle
    time (50 ticks a second, as the tick loop at real time on an idle machine), real
    sockets sending to ports nobody reads.  Deterministic in what it does, so a
    loaded machine changes its CPU time less than the process benchmark's."""
    import asyncio

    from sim_autopilot import cli

    sinks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(vehicles)]
    for s in sinks:
        s.bind(("127.0.0.1", 0))
    args = cli.build_parser().parse_args(["--vehicles", str(vehicles)])
    fleet, scenario = cli.build(args)
    fleet.peers = [s.getsockname() for s in sinks]
    clock = _StepClock()
    fleet.clock = clock  # type: ignore[assignment]
    cli.install_extensions(fleet, scenario, 0, **cli.control.extension_options(args))

    async def go() -> float:
        await fleet.start()
        fleet._running = False  # the benchmark steps it
        for v in fleet.vehicles:  # armed and taking off, then loitering
            for m in (M.MAVLink_command_long_message(v.sysid, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
                      M.MAVLink_command_long_message(v.sysid, 1, 22, 0, *[float("nan")] * 7)):
                fleet._handle(v.sysid - 1, m, 0.0)
        for _ in range(round(5.0 / tick_s)):  # 5 s of warm-up: the climb
            clock.t += tick_s
            fleet.step(clock.t)
        c0 = time.process_time()
        for _ in range(round(seconds / tick_s)):
            clock.t += tick_s
            fleet.step(clock.t)
            fleet._sleep_wall(clock.t)
        cpu = time.process_time() - c0
        await fleet.stop()
        return 1000.0 * cpu / (vehicles * seconds)

    try:
        return asyncio.run(go())
    finally:
        for s in sinks:
            s.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="5 s windows instead of 15 s")
    ap.add_argument("--fleets", default="1,10,100,250", help="vehicle counts at real time")
    ap.add_argument("--speeds", default="1,10,100,200,500,1000",
                    help="speeds for the paper's 4 vehicles ('none': skip)")
    ap.add_argument("--markdown", action="store_true", help="also print markdown rows")
    ap.add_argument("--in-process", action="store_true",
                    help="only the fleet's step loop in this process (run_in_process)")
    args = ap.parse_args()
    secs = 5.0 if args.quick else 15.0
    console = Console()
    fleets = [int(n) for n in args.fleets.split(",") if n]
    if args.in_process:
        console.print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; "
                      "CPU = this process's time.process_time()")
        icols = ("vehicles", "CPU ms per vehicle-s", "CPU % of a core at real time")
        irows = []
        for n in fleets:
            ms = run_in_process(n, secs)
            irows.append((str(n), f"{ms:.3f}", f"{ms * n / 10:.1f}"))
        console.print(rich_table("Fleet.step in process, 50 ticks per second", icols, irows))
        if args.markdown:
            print(markdown(icols, irows))
        return
    console.print(f"machine: {os.cpu_count()} cores, Python {sys.version.split()[0]}; "
                  "CPU = user + system time of the emulator process")
    cols = ("vehicles", "speed", "CPU % of a core", "CPU ms per vehicle-s", "datagrams/s",
            "heartbeats delivered", "telemetry delivered")
    rows, results = [], []
    for n in fleets:
        r = run(n, 1.0, secs)
        results.append(r)
        rows.append((str(n), "1", f"{r.cpu_pct:.1f}", f"{r.ms_per_vehicle_s:.2f}",
                     f"{r.datagrams / r.wall_s:.0f}", f"{r.ratio(HEARTBEAT):.2f}",
                     f"{r.ratio():.2f}"))
    if rows:
        console.print(rich_table("N vehicles at real time (delivered = received / nominal)",
                                 cols, rows))
        if args.markdown:
            print(markdown(cols, rows))
        big = results[-1]
        tcols = ("message", "nominal Hz", "received/s per vehicle", "delivered / nominal")
        trows = [(M.mavlink_map[mid].msgname, f"{hz:g}",
                  f"{big.by_id[mid] / (big.vehicles * big.wall_s):.2f}", f"{big.ratio(mid):.3f}")
                 for mid, hz in DEFAULT_RATES_HZ.items()]
        console.print(rich_table(f"{big.vehicles} vehicles at real time, per message type",
                                 tcols, trows, left=1))
        if args.markdown:
            print(markdown(tcols, trows, left=1))
    if args.speeds == "none":
        return
    scols = ("scenario", "speed", "CPU % of a core", "heartbeats/s", "ratio",
             "telemetry msgs/s", "nominal", "ratio")
    srows = []
    for speed in (float(s) for s in args.speeds.split(",")):
        r = run(4, speed, secs, scenario=PAPER)
        srows.append(("§5.2", f"{speed:g}", f"{r.cpu_pct:.1f}",
                      f"{r.by_id[HEARTBEAT] / r.wall_s:.0f}", f"{r.ratio(HEARTBEAT):.2f}",
                      f"{r.datagrams / r.wall_s:.0f}", f"{4 * speed * PER_VEHICLE_HZ:.0f}",
                      f"{r.ratio():.2f}"))
    console.print(rich_table("the paper's 4 vehicles at increasing speed", scols, srows, left=1))
    if args.markdown:
        print(markdown(scols, srows, left=1))


if __name__ == "__main__":
    main()
