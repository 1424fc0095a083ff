"""``mavsearch fly``: fly a scenario's search with real or emulated vehicles over MAVLink.

    mavsearch fly --vehicles udp:14550,udp:14560,udp:14570 --mission missions/demo.toml
                  [--radio mesh|local] [--dispatch mission|reposition]
                  [--signing-key-file F] [--out DIR] [--json] [--seed N]
                  [--link-timeout S] [--lost-wait S] [--steps K] [--on-exit loiter|rtl]
    mavsearch fly --vehicles udp:14550#1-3 ...   (three vehicles on one port, by system id)

Exit status (``EXIT_*`` below; the README has the table): 0 the search
completed; 1 setup failed (no take-off, start cell never reached, a vehicle
refused fly's mission state); 2 bad input or an unreachable vehicle (the
message names the connection string); 3 vehicles lost: every vehicle was lost
and none came back within ``--lost-wait`` (report written); 4 interrupted by
SIGINT, SIGTERM or SIGHUP (the vehicles told to loiter or return, report
written); 5 internal error: a task fly runs for the whole flight (the link
watcher, the ground-station heartbeat) failed, a bug in fly, and the search
stopped as on a signal (report written, the error in its notes and on
stderr); 128 + the signal's number when a second signal aborts at once
(flight.jsonl holds what was flown; ``mavsearch report DIR`` rebuilds the rest).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import signal
import sys
from pathlib import Path
from typing import Any

from mavsearch import argtypes
from mavsearch.core.agent import POLICIES
from mavsearch.errors import UsageError
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.link import parse_vehicles
from mavsearch.fly.radio import MODES
from mavsearch.fly.runner import (
    ALL_LOST,
    COMPLETED,
    INTERNAL_ERROR,
    FlyError,
    FlyOptions,
    Runner,
)
from mavsearch.resources import check_memory
from mavsearch.scenario import Scenario, load_scenario
from mavsearch.signing import load_key as load_signing_key

(EXIT_COMPLETED, EXIT_SETUP_FAILED, EXIT_BAD_INPUT, EXIT_VEHICLES_LOST, EXIT_INTERRUPTED,
 EXIT_INTERNAL_ERROR) = range(6)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


class Aborted(Exception):
    """A second stop signal: fly ended at once (flight.jsonl kept, no report)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.status = 128 + signum


def exit_status(summary: dict[str, Any]) -> int:
    """What a script learns from fly's exit status (module docstring, README)."""
    reason = summary.get("end_reason")
    if reason == COMPLETED:
        return EXIT_COMPLETED
    if reason == ALL_LOST:
        return EXIT_VEHICLES_LOST
    if reason == INTERNAL_ERROR:
        return EXIT_INTERNAL_ERROR
    return EXIT_INTERRUPTED

EXAMPLES = """\
examples:
  sim-autopilot demo --speed 20 &    # three emulated vehicles -> udp 14550, 14560, 14570
  mavsearch fly --vehicles udp:14550,udp:14560,udp:14570 --mission demo --out out/fly
  mavsearch fly --vehicles tcp:127.0.0.1:5760 --mission my-area.toml --radio local
"""


def add_common(parser: argparse.ArgumentParser) -> None:
    """Flags ``fly`` and ``demo`` share."""
    parser.add_argument("--out", metavar="DIR", help="write summary.json, timeline.csv, map.png, "
                        "coverage.png and flight.jsonl into DIR")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    parser.add_argument("--seed", type=argtypes.integer(0), default=0,
                        help="planner/world seed (default 0)")
    parser.add_argument("--policy", default="horizon", choices=POLICIES)
    parser.add_argument("--radio", default="mesh", choices=MODES,
                        help="mesh: share maps through the vehicles' radios (default); local: "
                             "gate sharing by reported positions inside the planner")
    parser.add_argument("--dispatch", default="mission", choices=("mission", "reposition"),
                        help="rolling mission upload (default) or DO_REPOSITION per step")
    parser.add_argument("--lookahead", default="straight", choices=("straight", "plan"),
                        help="waypoints uploaded after the decided cell: straight on (default) "
                             "or the rest of the planned sequence")
    parser.add_argument("--area-margin", type=argtypes.number(0.0, 100_000.0, unit="metres"),
                        default=200.0, metavar="M",
                        help="no waypoint is ever sent farther than M metres outside the search "
                             "area (default 200)")
    parser.add_argument("--link-timeout", type=argtypes.number(0.0, 3600.0, lo_open=True,
                                                               unit="seconds"),
                        default=3.0, metavar="S",
                        help="a vehicle whose news is this many seconds of vehicle time behind "
                             "the swarm's (silent, or heard late) is lost (default 3; never "
                             "less than 1 wall second)")
    parser.add_argument("--lost-wait", type=argtypes.number(0.0, 86400.0, unit="seconds"),
                        default=120.0, metavar="S",
                        help="every vehicle lost: seconds of vehicle time to wait for one to "
                             "come back before the search ends, exit 3 (default 120; never "
                             "less than 10 wall seconds)")
    parser.add_argument("--connect-timeout", type=argtypes.number(0.0, 3600.0, lo_open=True,
                                                                  unit="seconds"),
                        default=15.0, metavar="S",
                        help="seconds to wait for each vehicle's heartbeat (default 15)")
    parser.add_argument("--steps", type=argtypes.integer(1), metavar="K",
                        help="fly only the first K decision steps (at most the mission's)")
    parser.add_argument("--on-exit", default="loiter", choices=("loiter", "rtl"),
                        help="what vehicles are told at the end or on Ctrl-C")
    add_web(parser, None, "show the flight live in a browser at http://HOST:PORT/ (HOST "
                          "defaults to 127.0.0.1, loopback only; 0.0.0.0 listens on every "
                          "interface)")


def add_web(parser: argparse.ArgumentParser, default: str | None, help_text: str) -> None:
    """``--web [HOST:]PORT`` and ``--tiles URL``: the browser map (mavsearch/web)."""
    parser.add_argument("--web", metavar="[HOST:]PORT", default=default, help=help_text)
    parser.add_argument("--tiles", metavar="URL", help="base-map tile URL template for the "
                        "browser map, e.g. http://tiles.local/{z}/{x}/{y}.png (default: "
                        "none, the grid over plain coordinates)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--vehicles", required=True, metavar="URL[#ID|#A-B][,...]",
                        help="connection strings, one per scenario vehicle, in order: udp:PORT, "
                             "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, "
                             "serial:DEV[:BAUD]; several vehicles on one connection are told "
                             "apart by system id: udp:14550#2 is system 2 on port 14550, "
                             "udp:14550#1-3 stands for #1,#2,#3")
    parser.add_argument("--mission", required=True, metavar="SCENARIO",
                        help="scenario TOML file, or a bundled scenario's name")
    parser.add_argument("--signing-key-file", metavar="F",
                        help="MAVLink 2 signing key: 32 raw bytes, 64 hex digits or a passphrase "
                             "(docs/protocol.md); default $MAVSEARCH_SIGNING_KEY")
    parser.add_argument("--require-signing", action="store_true",
                        help="ignore what vehicles send unsigned or signed with another key "
                             "(needs a key)")
    add_common(parser)


def check_common(args: argparse.Namespace) -> None:
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise UsageError(f"--out {args.out}: exists and is not a directory")
    if args.web:  # before anything flies: a bad address or a missing extra is exit 2
        from mavsearch.web.server import aiohttp_web, parse_address

        parse_address(args.web)
        aiohttp_web()


def check_scenario(args: argparse.Namespace, scenario: Scenario, command: str) -> None:
    """What ``fly`` and ``demo`` check once the scenario is read: steps, memory."""
    if args.steps is not None and args.steps > scenario.steps:
        raise UsageError(f"--steps {args.steps}: {scenario.source} has only {scenario.steps} steps")
    check_memory(scenario, args.steps, what=f"{command} {scenario.source}")


def options_from(args: argparse.Namespace, scenario: Any, endpoints: list[Any],
                 key: bytes | None) -> FlyOptions:
    return FlyOptions(scenario=scenario, endpoints=endpoints, seed=args.seed, policy=args.policy,
                      radio=args.radio, dispatch=args.dispatch, signing_key=key,
                      link_timeout_s=args.link_timeout, lost_wait_s=args.lost_wait,
                      connect_timeout_s=args.connect_timeout,
                      steps=args.steps, on_exit=args.on_exit, lookahead=args.lookahead,
                      area_margin_m=args.area_margin,
                      require_signed=getattr(args, "require_signing", False))


async def fly(options: FlyOptions, out: str | None, show: bool, web: str | None = None,
              tiles: str | None = None) -> tuple[Runner, dict[str, Any]]:
    """Fly, then write the report.  SIGINT, SIGTERM and SIGHUP end the search cleanly
    (vehicles told to loiter or return, report written); a second one raises
    :class:`Aborted` at once, with flight.jsonl flushed and nothing else written.
    With ``web`` ([HOST:]PORT) the browser map shows the flight (mavsearch.web.live)."""
    from mavsearch.core import kernels
    from mavsearch.fly.report import fly_summary, write_fly_outputs

    # The planner's compiled kernels load (or compile) now, before any vehicle is
    # connected: in the first step they cost a second or more of wall time, which is
    # many steps of vehicle time at a high speed-up.
    kernels.warm()
    log = FlightLog(Path(out) / "flight.jsonl" if out else None)
    live_cm: Any = contextlib.nullcontext()
    view = None
    say = (lambda m: print(m, file=sys.stderr)) if not show else None
    runner = Runner(options, log, say=say)
    if show:
        from rich.console import Console
        from rich.live import Live

        from mavsearch.fly.view import LiveView

        view = LiveView(runner)
        console = Console(stderr=True)
        runner.say = lambda m: console.log(m)
        live_cm = Live(view, console=console, refresh_per_second=4, transient=False)
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    signals: list[int] = []

    def on_signal(signum: int) -> None:
        signals.append(signum)
        name = signal.Signals(signum).name
        if len(signals) == 1:
            runner.note(f"{name}: ending the search (a second signal aborts at once)")
            runner.stop()  # finish the step, tell the vehicles to loiter, write the report
        else:
            runner.abort()
            log.write("note", text=f"second signal ({name}): aborted")
            log.flush()
            if task is not None:
                task.cancel()

    def on_first_after(signum: int, _frame: object) -> None:
        # The search is over and the vehicles told: a first signal now changes nothing,
        # the next one aborts the report.
        signals.append(signum)
        signal.signal(signum, abort_now)

    for sig in STOP_SIGNALS:
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, on_signal, sig)
    try:
        web_cm: Any = contextlib.nullcontext()
        if web:
            from mavsearch.web.live import live_map

            web_cm = live_map(runner, web, tiles)
        with live_cm:
            async with web_cm:
                await runner.run()
    except asyncio.CancelledError:
        if len(signals) < 2:
            raise
    finally:
        for sig in STOP_SIGNALS:
            with contextlib.suppress(Exception):
                loop.remove_signal_handler(sig)
        log.close()
    if len(signals) >= 2:
        raise Aborted(signals[-1])

    def abort_now(signum: int, _frame: object) -> None:  # while the report is written
        raise Aborted(signum)

    before = {sig: signal.signal(sig, abort_now if signals else on_first_after) for sig in
              STOP_SIGNALS}
    try:
        summary = fly_summary(runner)
        if out:  # interrupted before step 0 too: the report says so (0 steps)
            write_fly_outputs(runner, out)  # all or nothing: an abort leaves no half file
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
    return runner, summary


def print_summary(summary: dict[str, Any]) -> None:
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"mavsearch fly: {summary['scenario']}")
    t.add_column("what")
    t.add_column("value")
    fly_part = summary["fly"]
    t.add_row("ended", summary["end_reason"])
    last = summary["last_step_flown"]
    t.add_row("steps flown", f"{summary['steps_flown']} of {summary['steps']}"
              + (f" (last step {last})" if last is not None else ""))
    t.add_row("mission time", f"{fly_part['mission_s']:.0f} s at x{fly_part['speed_factor']:.1f}")
    t.add_row("alive at the end", f"{summary['alive_end']} of {summary['uavs']}")
    t.add_row("coverage", f"{100 * summary['coverage']:.1f} %")
    caps = ", ".join(f"class {k}: {summary['captured'][k]}/{summary['targets'][k]}"
                     for k in summary["targets"] if summary["targets"][k])
    t.add_row("captured", caps or "-")
    t.add_row("exchanges", f"{summary['exchanges']} (radio {fly_part['radio']})")
    t.add_row("failures", ", ".join(f"vehicle {f['vehicle']} at {f['time_s']:.0f} s "
                                    f"({f['seen']})" for f in summary["failures"]) or "none")
    for v in fly_part["vehicles"]:
        heard = v.get("last_heard_mission_s")
        t.add_row(f"vehicle {v['vehicle']}", f"{v['status']}, last heard at mission time "
                  + (f"{heard:.0f} s" if heard is not None else "-")
                  + (f", relaunched {v['relaunched']}x" if v.get("relaunched") else ""))
    t.add_row("uploads", str(sum(v["uploads"] for v in fly_part["vehicles"])))
    for note in fly_part["notes"]:
        t.add_row("note", note)
    Console().print(t)


def run(args: argparse.Namespace) -> int:
    check_common(args)
    endpoints = parse_vehicles(args.vehicles)
    scenario = load_scenario(args.mission)
    check_scenario(args, scenario, "fly")
    key = load_signing_key(args.signing_key_file)
    if args.require_signing and key is None:
        raise UsageError("--require-signing needs a key (--signing-key-file F or "
                         "$MAVSEARCH_SIGNING_KEY)")
    options = options_from(args, scenario, endpoints, key)
    if len(endpoints) != len(scenario.vehicles):
        raise UsageError(f"--vehicles gives {len(endpoints)} connection(s) but {args.mission} "
                         f"has {len(scenario.vehicles)} vehicles")
    show = not args.json and sys.stderr.isatty()
    try:
        runner, summary = asyncio.run(fly(options, args.out, show, args.web, args.tiles))
    except FlyError as exc:
        print(f"mavsearch fly: error: {exc}", file=sys.stderr)
        return EXIT_SETUP_FAILED
    except Aborted as exc:
        print(f"mavsearch fly: aborted by a second {exc}", file=sys.stderr)
        return exc.status
    show_summary(summary, args.json)
    say_internal_error(runner, "fly", args.out)
    return exit_status(summary)


def say_internal_error(runner: Runner, command: str, out: str | None) -> None:
    """The one line a failed background task leaves on stderr (exit 5, the README);
    it says a report was written only when one was (``--out``)."""
    if runner.internal_error is not None:
        written = f" (report written to {out})" if out else ""
        print(f"mavsearch {command}: internal error: {runner.internal_error}; the search "
              f"stopped{written}", file=sys.stderr)


def show_summary(summary: dict[str, Any], as_json: bool) -> None:
    """The summary on stdout (JSON or a table); a closed terminal (SIGHUP) is no error."""
    with contextlib.suppress(OSError):
        if as_json:
            print(json.dumps(summary), flush=True)
        else:
            print_summary(summary)
