"""Real ArduPilot and PX4 SITL processes for the ``sitl`` tests (docs/operators.md).

The autopilots are found through one variable, ``MAVSEARCH_SITL_DIR``: a
directory holding an ArduPilot tree built with ``./waf copter plane`` in
``ardupilot/`` and/or a PX4 tree built as ``px4_sitl_default`` in ``px4/``::

    $MAVSEARCH_SITL_DIR/ardupilot/build/sitl/bin/arducopter
    $MAVSEARCH_SITL_DIR/ardupilot/build/sitl/bin/arduplane
    $MAVSEARCH_SITL_DIR/px4/build/px4_sitl_default/bin/px4

A test whose autopilot is not there skips, naming the path it looked for;
nothing is ever downloaded.  :class:`SitlSwarm` starts N instances the way a
user does (own system id, home at the mission origin, a speed-up), each in its
own working directory with its output in a log file there, and stops them all
(SIGTERM, then SIGKILL) at the end.  ArduPilot instances get free TCP ports
(``--base-port``); PX4's ports follow from its instance number (``-i N``:
MAVLink to UDP 14540+N), so a free run of instance numbers is chosen.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from emulator_harness import free_port_base

from mavsearch.scenario import Scenario

SITL_DIR_ENV = "MAVSEARCH_SITL_DIR"
SPEEDUP = 5.0  # what 3 instances + fly sustain on a 2-core machine (docs/operators.md)

AP_BIN = Path("ardupilot/build/sitl/bin")
AP_DEFAULTS = {  # the autopilot's own SITL defaults, as sim_vehicle.py uses them
    "copter": ("arducopter", "quad", Path("ardupilot/Tools/autotest/default_params/copter.parm")),
    "plane": ("arduplane", "plane", Path("ardupilot/Tools/autotest/models/plane.parm")),
}
PX4_BUILD = Path("px4/build/px4_sitl_default")
PX4_MODELS = {"copter": "sihsim_quadx", "plane": "sihsim_airplane"}
PX4_MAX_INSTANCE = 9  # from 10 on, PX4 sends every instance to UDP 14549


def sitl_dir() -> Path | None:
    value = os.environ.get(SITL_DIR_ENV, "").strip()
    return Path(value).expanduser() if value else None


def locate(autopilot: str, kind: str, root: Path | None = None) -> tuple[Path, Path] | str:
    """(binary, ArduPilot defaults file or PX4 build dir), or why it cannot be found."""
    root = sitl_dir() if root is None else root
    if root is None:
        return (f"{SITL_DIR_ENV} is not set (a directory with ardupilot/ and/or px4/ SITL "
                "builds, see docs/operators.md)")
    if autopilot == "ardupilot":
        name, _model, defaults = AP_DEFAULTS[kind]
        binary = root / AP_BIN / name
        if not binary.is_file():
            return f"no ArduPilot SITL binary at {binary} (./waf configure --board sitl; " \
                   "./waf copter plane)"
        if not (root / defaults).is_file():
            return f"no ArduPilot SITL defaults at {root / defaults}"
        return binary, root / defaults
    build = root / PX4_BUILD
    binary = build / "bin" / "px4"
    if not binary.is_file() or not (build / "etc").is_dir():
        return f"no PX4 SITL build at {build} (cmake -DCONFIG=px4_sitl_default; ninja)"
    return binary, build


def require(autopilot: str, kind: str) -> tuple[Path, Path]:
    found = locate(autopilot, kind)
    if isinstance(found, str):
        pytest.skip(found)
    return found


@dataclass
class SitlProcess:
    name: str
    sysid: int
    url: str  # how fly (or our payload, sim-autopilot --attach) reaches it
    proc: subprocess.Popen[bytes]
    workdir: Path
    log: Path
    second_url: str = ""  # another ground station's way in while the first is connected
    started: float = field(default_factory=time.monotonic)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 15) -> str:
        with contextlib.suppress(OSError):
            lines = self.log.read_text(errors="replace").splitlines()
            return "\n".join(lines[-n:])
        return ""

    def cpu_s(self) -> float:
        """User + system CPU seconds of the process so far (Linux /proc)."""
        with contextlib.suppress(OSError, ValueError, IndexError):
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return float("nan")

    def wait_for_line(self, text: str, timeout: float,
                      or_else: Callable[[], bool] = lambda: False) -> None:
        """Until the log shows ``text`` (or ``or_else()`` holds); RuntimeError if it ends."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError):
                if text in self.log.read_text(errors="replace") or or_else():
                    return
            if not self.alive():
                break
            time.sleep(0.2)
        raise RuntimeError(f"{self.name} did not print {text!r} within {timeout:g} s "
                           f"(exit {self.proc.poll()}):\n{self.tail()}")


class SitlSwarm:
    """N SITL processes of one kind, started as a user would; stop() ends them all."""

    def __init__(self, workdir: Path) -> None:
        self.workdir = workdir
        self.procs: list[SitlProcess] = []

    def _spawn(self, name: str, sysid: int, url: str, cmd: list[str],
               env: dict[str, str] | None = None) -> SitlProcess:
        wd = self.workdir / name
        wd.mkdir(parents=True, exist_ok=True)
        log = wd / "sitl.log"
        with log.open("wb") as fh:
            proc = subprocess.Popen(cmd, cwd=wd, stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env={**os.environ, **(env or {})},
                                    start_new_session=True)
        p = SitlProcess(name, sysid, url, proc, wd, log)
        self.procs.append(p)
        return p

    def ardupilot(self, kind: str, scenario: Scenario, n: int | None = None,
                  speedup: float = SPEEDUP) -> list[SitlProcess]:
        """``arducopter``/``arduplane`` -I i --sysid i+1 --home origin --speedup S, each on
        a free TCP base port (SERIAL0 = tcp:127.0.0.1:base, what fly connects to)."""
        binary, defaults = require("ardupilot", kind)
        _name, model, _ = AP_DEFAULTS[kind]
        a = scenario.area
        home = f"{a.origin_lat},{a.origin_lon},{a.origin_alt_m},0"
        n = len(scenario.vehicles) if n is None else n
        out = []
        bases = free_port_base(n, step=10, tcp=True, span=9)  # SERIALn on TCP base+0..8
        rc_ins = free_port_base(n)
        for i in range(n):
            base, rc_in = bases + 10 * i, rc_ins + i
            cmd = [str(binary), "--model", model, "--speedup", f"{speedup:g}",
                   "--defaults", str(defaults), "--base-port", str(base), "-I", str(i),
                   "--rc-in-port", str(rc_in), "--sysid", str(i + 1), "-w", "--home", home]
            p = self._spawn(f"{kind}-{i + 1}", i + 1, f"tcp:127.0.0.1:{base}", cmd)
            p.second_url = f"tcp:127.0.0.1:{base + 2}"  # SERIAL1, MAVLink 2 in SITL
            out.append(p)
        for p in out:
            p.wait_for_line("Waiting for connection", 60.0)
        return out

    def px4(self, kind: str, scenario: Scenario, n: int | None = None,
            speedup: float = SPEEDUP) -> list[SitlProcess]:
        """``px4 -i N -d etc`` with PX4_SIM_MODEL (SIH), PX4_SIM_SPEED_FACTOR and
        PX4_HOME_LAT/LON/ALT; PX4 sets MAV_SYS_ID = N + 1 and sends its onboard
        link to UDP 14540+N (what fly listens on)."""
        binary, build = require("px4", kind)
        n = len(scenario.vehicles) if n is None else n
        first = _free_px4_instances(n)
        a = scenario.area
        env = {"PX4_SIM_MODEL": PX4_MODELS[kind], "PX4_SIM_SPEED_FACTOR": f"{speedup:g}",
               "PX4_HOME_LAT": str(a.origin_lat), "PX4_HOME_LON": str(a.origin_lon),
               "PX4_HOME_ALT": str(a.origin_alt_m)}
        out = []
        for inst in range(first, first + n):
            cmd = [str(binary), "-i", str(inst), "-d", str(build / "etc")]
            p = self._spawn(f"px4-{kind}-{inst + 1}", inst + 1,
                            f"udpin:127.0.0.1:{14540 + inst}", cmd, env)
            p.second_url = p.url  # free again once the first listener is gone
            out.append(p)
        for inst, p in enumerate(out, start=first):
            # its onboard link's own port bound: up, even if its output is still buffered
            p.wait_for_line("Startup script returned successfully", 90.0,
                            lambda inst=inst: not _port_free(socket.SOCK_DGRAM, 14580 + inst))
        return out

    def dead(self) -> list[str]:
        """The processes that have ended on their own, with their exit status and log tail."""
        return [f"{p.name} (pid {p.proc.pid}) exited {p.proc.returncode}:\n{p.tail()}"
                for p in self.procs if not p.alive()]

    def stop(self, timeout: float = 15.0) -> None:
        for p in self.procs:
            if p.alive():
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.proc.pid, signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for p in self.procs:
            try:
                p.proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.proc.pid, signal.SIGKILL)
                p.proc.wait()


def _px4_ports(inst: int) -> list[tuple[int, int]]:
    """(socket type, port) PX4 instance ``inst`` binds or is sent to (px4-rc.mavlink)."""
    udp = socket.SOCK_DGRAM
    return [(udp, 14540 + inst), (udp, 14580 + inst), (udp, 18570 + inst), (udp, 14280 + inst),
            (udp, 13030 + inst), (udp, 19450 + inst)]


def _free_px4_instances(n: int) -> int:
    for first in range(PX4_MAX_INSTANCE + 2 - n):
        # PX4 also holds /tmp/px4_lock-N (flock) while instance N runs; its ports say so too.
        if all(_port_free(t, port) for i in range(first, first + n)
               for t, port in _px4_ports(i)):
            return first
    raise RuntimeError(f"no {n} consecutive PX4 instance numbers with free ports "
                       "(UDP 14540+N, 14580+N, 18570+N, ...): is another PX4 SITL running?")


def _port_free(kind: int, port: int) -> bool:
    s = socket.socket(socket.AF_INET, kind)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        return False
    finally:
        s.close()
    return True


@pytest.fixture
def sitl_swarm(tmp_path: Path) -> Iterator[SitlSwarm]:
    swarm = SitlSwarm(tmp_path / "sitl")
    try:
        yield swarm
    finally:
        swarm.stop()
