"""The emulator as a subprocess on free ports, and a small pymavlink ground station.

Every test that talks to the emulator uses this module (``tests/`` is on the
test path, see pyproject.toml); the conftest.py files re-export its
fixtures:

- :func:`start_emulator` (``*args, vehicles=1, speed=20.0, scenario=None,
  port_step=1, gcs_port_base=None``) starts ``python -m sim_autopilot`` on free ground ports and
  returns an :class:`Emulator` (``gcs_ports``, ``vehicle_ports``,
  ``control_port``, ``gcs(i)``); the ``emulator_factory`` fixture stops them all
  with SIGTERM at the end of the test (and they must exit 0).
- :func:`control` sends one request to the emulator's UDP/JSON control port.
- :class:`Gcs` is a pymavlink ``udpin`` connection on vehicle i's ground port with
  ``command()``, ``upload()``, ``download()``, ``wait()`` helpers; it answers the
  vehicle the way MAVSDK/QGC do (binds the port, the vehicle sends there).

Ground ports are drawn below the kernel's ephemeral range (32768+) in a slice per
xdist worker and probed by binding, so parallel workers never collide.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as M

REPO = Path(__file__).resolve().parents[1]
GCS_SYSID, GCS_COMPID = 245, 190  # as MAVSDK


def free_udp_ports(n: int) -> list[int]:
    """n loopback UDP ports free a moment ago (bound together, so all different)."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


def free_port_base(n: int, step: int = 1, tries: int = 200, *, tcp: bool = False,
                   span: int = 1) -> int:
    """A base port such that base + step*i + j (i < n, j < span) are all free UDP
    (or, with ``tcp``, TCP) ports now."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    slot = int(worker[2:]) if worker[2:].isdigit() else 0
    lo, hi = 20000 + (slot % 4) * 3000, 20000 + (slot % 4 + 1) * 3000
    rng = random.Random()
    for _ in range(tries):
        base = rng.randrange(lo, hi - step * n - span)
        socks = []
        try:
            for i in range(n):
                for j in range(span):
                    s = socket.socket(socket.AF_INET,
                                      socket.SOCK_STREAM if tcp else socket.SOCK_DGRAM)
                    socks.append(s)
                    s.bind(("127.0.0.1", base + step * i + j))
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
        return base
    raise RuntimeError("no free UDP port range")


class Gcs:
    """A pymavlink ground side bound on a vehicle's ground port."""

    def __init__(self, port: int, sysid: int = 1) -> None:
        self.port = port
        self.target = sysid
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="common",
        )

    def close(self) -> None:
        self.conn.close()

    def send(self, msg: M.MAVLink_message) -> None:
        self.conn.mav.send(msg)

    def wait(self, kind: str | Sequence[str], timeout: float = 10.0, cond: Any = None) -> Any:
        """The next message of that type (from our vehicle) satisfying ``cond``, or None."""
        deadline = time.monotonic() + timeout
        kinds = [kind] if isinstance(kind, str) else list(kind)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            msg = self.conn.recv_match(type=kinds, blocking=True, timeout=left)
            if msg is None:
                return None
            if msg.get_srcSystem() != self.target:
                continue
            if cond is None or cond(msg):
                return msg

    def connect(self, timeout: float = 10.0) -> Any:
        """Wait for the vehicle's heartbeat; after it the vehicle answers us."""
        hb = self.wait("HEARTBEAT", timeout)
        assert hb is not None, f"no heartbeat on port {self.port}"
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        return hb

    def command(
        self,
        cmd: int,
        *params: float,
        timeout: float = 5.0,
        retries: int = 3,
        use_int: bool = False,
    ) -> Any:
        """COMMAND_LONG (or COMMAND_INT) -> its COMMAND_ACK, retried like MAVSDK."""
        p = [*params, *[math_nan()] * (7 - len(params))]
        for _ in range(retries):
            if use_int:
                x = int(p[4] * 1e7) if p[4] == p[4] else 0
                y = int(p[5] * 1e7) if p[5] == p[5] else 0
                self.send(
                    M.MAVLink_command_int_message(
                        self.target, 1, M.MAV_FRAME_GLOBAL_INT, cmd, 0, 0, *p[:4], x, y, p[6]
                    )
                )
            else:
                self.send(M.MAVLink_command_long_message(self.target, 1, cmd, 0, *p))
            ack = self.wait("COMMAND_ACK", timeout / retries, lambda m: m.command == cmd)
            if ack is not None:
                return ack
        return None

    def mode(self, timeout: float = 5.0) -> tuple[int, int, int]:
        """(base_mode, custom_mode, system_status) from the next heartbeat."""
        hb = self.wait("HEARTBEAT", timeout)
        assert hb is not None
        return hb.base_mode, hb.custom_mode, hb.system_status

    def upload(
        self, items: Sequence[M.MAVLink_message], timeout: float = 20.0, retry_s: float = 0.5
    ) -> Any:
        """Answer the vehicle's MISSION_REQUEST(_INT)s until its MISSION_ACK (returned).

        Robust to a lossy link: the count is re-sent until the first request
        comes, and the last item is repeated when the vehicle goes quiet (its
        final ACK may have been lost; it repeats the ACK then).
        """
        count = M.MAVLink_mission_count_message(self.target, 1, len(items), 0)
        self.send(count)
        last: M.MAVLink_message | None = None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            wait = min(retry_s, deadline - time.monotonic())
            # Only what is addressed to us: the vehicle answers other stations too.
            msg = self.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], wait,
                            lambda m: m.target_system in (0, GCS_SYSID))
            if msg is None:
                self.send(count if last is None else last)
                continue
            if msg.get_type() == "MISSION_ACK":
                return msg
            last = items[msg.seq]
            self.send(last)
        return None

    def download(
        self, timeout: float = 20.0, legacy: bool = False, retry_s: float = 0.5
    ) -> list[Any] | None:
        """The vehicle's mission, asking again for whatever does not come back."""
        deadline = time.monotonic() + timeout

        def ask(msg: M.MAVLink_message, reply: str, cond: Any) -> Any:
            while time.monotonic() < deadline:
                self.send(msg)
                got = self.wait(reply, min(retry_s, deadline - time.monotonic()), cond)
                if got is not None:
                    return got
            return None

        count = ask(
            M.MAVLink_mission_request_list_message(self.target, 1, 0), "MISSION_COUNT", None
        )
        if count is None:
            return None
        out = []
        req = M.MAVLink_mission_request_message if legacy else M.MAVLink_mission_request_int_message
        reply = "MISSION_ITEM" if legacy else "MISSION_ITEM_INT"
        for seq in range(count.count):
            item = ask(req(self.target, 1, seq, 0), reply, lambda m, s=seq: m.seq == s)
            if item is None:
                return None
            out.append(item)
        self.send(M.MAVLink_mission_ack_message(self.target, 1, M.MAV_MISSION_ACCEPTED, 0))
        return out


def fly_argv(emu: Any, scenario: Path, out: Path, *args: str) -> list[str]:
    """``mavsearch fly --json --out OUT`` on every vehicle of a running emulator, as a
    user runs it."""
    urls = ",".join(f"udpin:127.0.0.1:{p}" for p in emu.gcs_ports)
    return [sys.executable, "-m", "mavsearch", "fly", "--vehicles", urls, "--mission",
            str(scenario), "--json", "--out", str(out), *args]


def flight_records(out: Path) -> list[dict[str, Any]]:
    """The records of ``out``/flight.jsonl."""
    return [json.loads(line) for line in (out / "flight.jsonl").read_text().splitlines()]


def fly_against(emu: Any, scenario: Path, out: Path, *args: str,
                timeout: float = 150.0) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """:func:`fly_argv` run to its end; it must exit 0.  Its summary (stdout) and
    flight.jsonl's records."""
    proc = subprocess.run(fly_argv(emu, scenario, out, *args), cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), flight_records(out)


def control(emu: Any, *, check: bool = True, **request: Any) -> dict[str, Any]:
    """One request to the emulator's UDP JSON control port; with ``check`` it must be ok."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(json.dumps(request).encode(), ("127.0.0.1", emu.control_port))
        answer = json.loads(s.recv(65536))
    if check:
        assert answer["ok"], answer
    return answer


def math_nan() -> float:
    return float("nan")


def waypoint(seq: int, lat: float, lon: float, alt: float = 50.0, **kw: Any) -> Any:
    """A MISSION_ITEM_INT NAV_WAYPOINT in the relative-altitude frame, as MAVSDK sends."""
    return M.MAVLink_mission_item_int_message(
        kw.get("target", 1),
        1,
        seq,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        kw.get("command", M.MAV_CMD_NAV_WAYPOINT),
        0,
        1,
        kw.get("p1", 0.0),
        kw.get("p2", 5.0),
        0.0,
        float("nan"),
        round(lat * 1e7),
        round(lon * 1e7),
        alt,
        0,
    )


@dataclass
class Emulator:
    proc: subprocess.Popen[str]
    gcs_ports: list[int]
    vehicle_ports: list[int] = field(default_factory=list)
    control_port: int | None = None
    lines: list[str] = field(default_factory=list)
    _gcs: list[Gcs] = field(default_factory=list)

    def gcs(self, vehicle: int = 1) -> Gcs:
        """A ground station on vehicle ``vehicle``'s (1-based) ground port."""
        g = Gcs(self.gcs_ports[vehicle - 1], vehicle)
        self._gcs.append(g)
        return g

    def stop(self, timeout: float = 10.0) -> int:
        for g in self._gcs:
            g.close()
        self._gcs.clear()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


def start_emulator(
    *args: str,
    vehicles: int | None = 1,
    speed: float = 20.0,
    scenario: str | Path | None = None,
    port_step: int = 1,
    timeout: float = 30.0,
    gcs_port_base: int | None = None,
) -> Emulator:
    """``gcs_port_base``: these ground ports (an emulator restarted where the last one was)."""
    n = vehicles or 1
    base = free_port_base(n, port_step) if gcs_port_base is None else gcs_port_base
    cmd = [sys.executable, "-m", "sim_autopilot"]
    if scenario is not None:
        cmd.append(str(scenario))
    if vehicles is not None:
        cmd += ["--vehicles", str(vehicles)]
    cmd += [
        "--gcs-port-base",
        str(base),
        "--port-step",
        str(port_step),
        "--speed",
        str(speed),
        *args,
    ]
    proc = subprocess.Popen(
        cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    emu = Emulator(proc, [])
    for line in startup_lines(proc, timeout, "emulator", emu.lines, emu.stop):
        if line.startswith("vehicle "):
            own, gcs = line.split(" udp ")[1:3]
            emu.vehicle_ports.append(int(own.split()[0].rsplit(":", 1)[1]))
            emu.gcs_ports.append(int(gcs.rsplit(":", 1)[1]))
        elif line.startswith("control: "):
            emu.control_port = int(line.rsplit(":", 1)[1])
    return emu


def startup_lines(proc: subprocess.Popen[str], timeout: float, what: str, sink: list[str],
                  on_timeout: Any) -> Iterator[str]:
    """``proc``'s output lines up to its "ready" line; all of them, then and later, also go
    to ``sink``.  A thread reads them, so a silent process cannot hang the test;
    RuntimeError (after ``on_timeout()``) if it is not ready in time or exits first."""
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for raw in proc.stdout:
            sink.append(raw.strip())
            lines.put(raw.strip())
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + timeout
    while True:
        try:
            line = lines.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue.Empty:
            on_timeout()
            raise RuntimeError(f"{what} did not start within {timeout:g} s: {sink}") from None
        if line is None:
            err = proc.stderr.read() if proc.stderr else ""
            raise RuntimeError(f"{what} exited ({proc.wait()}): {err.strip()}")
        yield line
        if line.startswith("ready"):
            return


def start_attach(scenario: Path, urls: list[str], ground_base: int,
                 timeout: float = 90.0) -> tuple[subprocess.Popen[str], list[str]]:
    """``sim-autopilot SCENARIO --attach URLS``: our payload on other autopilots' links,
    vehicle i routed to UDP ``ground_base + i``; returns the process once it says "ready"
    and the list of its output lines (filled on as it runs).  The caller terminates it
    (SIGTERM: exit 0)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "sim_autopilot", str(scenario), "--attach", ",".join(urls),
         "--gcs-port-base", str(ground_base), "--port-step", "1"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: list[str] = []
    for _line in startup_lines(proc, timeout, "sim-autopilot --attach", seen, proc.kill):
        pass
    return proc, seen


@pytest.fixture
def emulator_factory() -> Iterator[Any]:
    started: list[Emulator] = []

    def factory(*args: str, **kw: Any) -> Emulator:
        emu = start_emulator(*args, **kw)
        started.append(emu)
        return emu

    yield factory
    codes = []
    for emu in started:
        with contextlib.suppress(Exception):
            codes.append(emu.stop())
    assert all(c == 0 for c in codes), f"emulator exit codes {codes} (SIGTERM must exit cleanly)"


@pytest.fixture
def emulator(emulator_factory: Any) -> Emulator:
    return emulator_factory(vehicles=1, speed=20.0)
