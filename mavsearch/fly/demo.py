"""``mavsearch demo [SCENARIO]``: the bundled emulator, flown by ``fly``, in one command.

Starts ``python -m sim_autopilot SCENARIO --gcs-port-base P --speed F`` as a
subprocess on free loopback ports, flies the scenario on it with the same
runner as ``mavsearch fly`` (live view on a terminal), writes the report and
stops the emulator, whatever happened: on the way out (also after SIGTERM,
SIGHUP or a second signal), and, on Linux, even when demo itself is killed
(SIGKILL): the emulator is started with the parent-death signal set
(``prctl(PR_SET_PDEATHSIG, SIGTERM)``), so the kernel stops it when demo dies.
Exit statuses are fly's (``mavsearch/fly/cli.py``).
"""

from __future__ import annotations

import argparse
import asyncio
import atexit
import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mavsearch.errors import UsageError
from mavsearch.fly.cli import (
    EXIT_SETUP_FAILED,
    Aborted,
    add_common,
    check_common,
    check_scenario,
    exit_status,
    fly,
    options_from,
    say_internal_error,
    show_summary,
)
from mavsearch.fly.link import parse_url
from mavsearch.fly.runner import FlyError
from mavsearch.orphans import die_with_parent
from mavsearch.scenario import load_scenario
from mavsearch.swarm.exchange import EXCHANGES

DEFAULT_SCENARIO = "demo"  # the bundled missions/demo.toml
DEFAULT_SPEED = 30.0
PORT_STEP = 10
def _stop(proc: subprocess.Popen[bytes]) -> None:
    """SIGINT (the emulator's clean stop), then SIGKILL if it lingers."""
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()

EXAMPLES = """\
examples:
  mavsearch demo
  mavsearch demo paper-5.4-member-failure --speed 100 --out out/5.4
  mavsearch demo --steps 20 --json
"""


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port_base(n: int, step: int = PORT_STEP, start: int | None = None) -> int:
    """A base port B with B, B+step, ... B+step*(n-1) all free on UDP 127.0.0.1."""
    base = start or 20000 + (os.getpid() * 37) % 20000
    for _ in range(2000):
        if base + step * n < 65000 and all(_udp_free(base + step * i) for i in range(n)):
            return base
        base = 20000 + (base + 7 * step - 20000) % 40000
    raise UsageError("no free UDP ports found for the emulator")


@contextlib.contextmanager
def emulator(scenario: str, n: int, speed: float, seed: int, extra: list[str] | None = None,
             port_base: int | None = None) -> Iterator[tuple[list[int], subprocess.Popen[bytes]]]:
    """Run the bundled emulator as a subprocess; yields the ground-side ports and the process."""
    base = port_base or free_port_base(n)
    ports = [base + PORT_STEP * i for i in range(n)]
    cmd = [sys.executable, "-m", "sim_autopilot", scenario, "--gcs-port-base", str(base),
           "--port-step", str(PORT_STEP), "--speed", f"{speed:g}", "--seed", str(seed),
           *(extra or [])]
    log = tempfile.TemporaryFile()  # noqa: SIM115 (closed in the finally below)
    # Its own session: a Ctrl-C at the terminal is for fly (loiter, report), and
    # the emulator must keep flying until fly has told the vehicles so.
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                            cwd=Path(__file__).resolve().parents[2], start_new_session=True,
                            preexec_fn=die_with_parent)
    atexit.register(_stop, proc)  # whatever way demo's interpreter exits
    try:
        yield ports, proc
    finally:
        _stop(proc)
        atexit.unregister(_stop)
        log.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help="scenario TOML or bundled scenario name (default demo)")
    parser.add_argument("--speed", type=float, default=DEFAULT_SPEED,
                        help=f"emulator speed factor (default {DEFAULT_SPEED:g})")
    add_common(parser)


def run(args: argparse.Namespace) -> int:
    check_common(args)
    if not 0 < args.speed <= 1000:
        raise UsageError(f"--speed must be in (0, 1000], got {args.speed:g}")
    scenario = load_scenario(args.scenario)
    check_scenario(args, scenario, "demo")
    n = len(scenario.vehicles)
    # An exchange the vehicles' radios do not carry (local: the planner gates sharing
    # itself) has the emulator's radio switched off.
    carried = EXCHANGES[args.radio].vehicle_radios  # type: ignore[attr-defined]  # the class
    extra = [] if carried else ["--radio-range", "0"]
    show = not args.json and sys.stderr.isatty()
    # The emulator runs in another directory: give it the file, absolute.
    with emulator(str(Path(scenario.source).resolve()), n, args.speed, args.seed,
                  extra) as (ports, proc):
        endpoints = [parse_url(f"udpin:127.0.0.1:{p}") for p in ports]
        options = options_from(args, scenario, endpoints, None)
        try:
            runner, summary = asyncio.run(fly(options, args.out, show, args.web, args.tiles))
        except FlyError as exc:
            print(f"mavsearch demo: error: {exc}", file=sys.stderr)
            return EXIT_SETUP_FAILED
        except Aborted as exc:
            print(f"mavsearch demo: aborted by a second {exc}", file=sys.stderr)
            return exc.status
        except UsageError as exc:
            if proc.poll() is not None:
                raise UsageError(f"the emulator exited with status {proc.returncode}") from None
            raise exc
    show_summary(summary, args.json)
    say_internal_error(runner, "demo", args.out)
    return exit_status(summary)
