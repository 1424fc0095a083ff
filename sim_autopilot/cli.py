"""``sim-autopilot``: run N emulated PX4 vehicles (and their world) in one process.

    sim-autopilot [SCENARIO] [--vehicles N] [--gcs-port-base 14550] [--port-step 10]
                  [--vehicle-port-base P] [--speed FACTOR] [--vehicle-type fixed-wing|multicopter]
                  [--autopilot px4|ardupilot] [--px4-strict]
                  [--signing-key-file F] [--log FILE] [--seed N] [--control-port P]
                  [--param NAME=VALUE ...]
    sim-autopilot SCENARIO --attach URL[,URL...] [--gcs-port-base P] [--port-step S]

With a SCENARIO the vehicles start on the ground at the centres of their start
cells (mavsearch.geo.GridGeo), headed as the scenario says, with its cruise
speed and altitude; the camera, radio and fault schedule follow it.  Without
one they line up 20 m apart eastwards from PX4 SITL's default home.  Bad flags
or a bad scenario: one line on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import socket
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from mavsearch.errors import USAGE_EXIT, UsageError
from mavsearch.geo import GridGeo
from mavsearch.scenario import Scenario, ScenarioError, load_scenario
from mavsearch.signing import load_key as load_signing_key
from sim_autopilot import control
from sim_autopilot.clock import SimClock
from sim_autopilot.dialects import AUTOPILOTS, PX4
from sim_autopilot.fleet import Fleet, run_fleet
from sim_autopilot.links import Link
from sim_autopilot.params import INT32, ParamStore
from sim_autopilot.vehicle import FIXED_WING, VEHICLE_TYPES, Vehicle, VehicleConfig

PX4_HOME = (47.397742, 8.545594, 488.0)  # PX4 SITL's default home (lat, lon, AMSL m)
DEFAULT_SPACING_M = 20.0
MAX_VEHICLES = 250  # system ids 1..250

EXAMPLES = """\
examples:
  sim-autopilot demo --speed 20          # the bundled demo's three vehicles -> udp 14550/60/70
  sim-autopilot --vehicles 2 --vehicle-type multicopter --control-port 0
"""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit 2
        self.exit(USAGE_EXIT, f"{self.prog}: error: {message}\n")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", nargs="?",
                   help="scenario TOML or bundled scenario name (mavsearch missions)")
    p.add_argument(
        "--vehicles", type=int, help="number of vehicles (default: the scenario's, else 1)"
    )
    p.add_argument("--gcs-host", default="127.0.0.1", help="where the ground sides are (127.0.0.1)")
    p.add_argument(
        "--gcs-port-base", type=int, default=14550, help="vehicle 1's ground port (14550)"
    )
    p.add_argument("--port-step", type=int, default=10,
                   help="ground port step per vehicle (10); 0: all send to one ground port, "
                        "as multi-vehicle PX4 SITL does")
    p.add_argument(
        "--vehicle-port-base", type=int, help="vehicle 1's own UDP port (default: ephemeral)"
    )
    p.add_argument(
        "--speed", type=float, default=1.0, help="vehicle time per wall time (1 = real time)"
    )
    p.add_argument("--vehicle-type", choices=VEHICLE_TYPES, default=FIXED_WING)
    p.add_argument(
        "--autopilot",
        choices=AUTOPILOTS,
        default=PX4,
        help="whose behaviour the vehicles have: PX4 (default) or ArduPilot "
        "(ArduCopter / ArduPlane by --vehicle-type)",
    )
    p.add_argument(
        "--px4-strict",
        action="store_true",
        help="PX4 also as its SITL does after boot: legacy MISSION_REQUEST until the client "
        "sends MISSION_ITEM_INT, a mission startable about 1 s after its ACK, SET_CURRENT "
        "onto a DO item runs it",
    )
    p.add_argument(
        "--signing-key-file",
        type=Path,
        help="MAVLink 2 signing key: 32 raw bytes, 64 hex digits or a passphrase "
        "(docs/protocol.md); default $MAVSEARCH_SIGNING_KEY",
    )
    p.add_argument("--log", type=Path, help="write an event log here")
    p.add_argument("--seed", type=int, default=0, help="seed of the world and the link faults")
    p.add_argument(
        "--control-port", type=int, help="UDP/JSON runtime control on this port (0 = any)"
    )
    p.add_argument("--duration", type=float, help="stop after this many wall seconds")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="a PX4 parameter every vehicle boots with (repeatable), e.g. NAV_DLL_ACT=2",
    )
    p.add_argument(
        "--attach",
        metavar="URL[,URL...]",
        help="no emulated vehicles: attach our camera and radio to real autopilots as their "
        "payload (tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT), each routed to its "
        "ground port (sim_autopilot/attach.py)",
    )
    control.add_arguments(p)  # camera, radio and fault-schedule flags


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sim-autopilot", description=(__doc__ or "").splitlines()[0],
                     epilog=EXAMPLES, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return parser


def compass_from_psi_deg(heading_deg: float) -> float:
    """Scenario heading (degrees counter-clockwise from east) -> compass (clockwise from north)."""
    return (90.0 - heading_deg) % 360.0


def vehicle_configs(
    scenario: Scenario | None,
    n: int | None,
    vehicle_type: str = FIXED_WING,
    *,
    signing: bool = False,
    unix_epoch_s: float | None = None,
    autopilot: str = PX4,
    strict: bool = False,
) -> list[VehicleConfig]:
    """Where and how each vehicle starts; raises UsageError on a bad count."""
    epoch = time.time() if unix_epoch_s is None else unix_epoch_s
    if scenario is not None:
        count = len(scenario.vehicles)
        if n is not None and n != count:
            raise UsageError(f"--vehicles {n}: the scenario has {count} vehicles")
        area = scenario.area
        geo = GridGeo.from_area(area)
        out = []
        for i, spec in enumerate(scenario.vehicles, start=1):
            lat, lon = geo.cell_center_latlon(*spec.start)
            out.append(
                VehicleConfig(
                    i,
                    lat,
                    lon,
                    area.origin_alt_m,
                    compass_from_psi_deg(spec.heading_deg),
                    vehicle_type,
                    spec.speed_mps,
                    spec.altitude_m,
                    signing=signing,
                    geo=geo,
                    unix_epoch_s=epoch,
                    autopilot=autopilot,
                    strict=strict,
                )
            )
        return out
    n = 1 if n is None else n
    if not 1 <= n <= MAX_VEHICLES:
        raise UsageError(f"--vehicles {n}: must be 1..{MAX_VEHICLES}")
    lat0, lon0, alt0 = PX4_HOME
    geo = GridGeo(lat0, lon0, 1.0)
    out = []
    for i in range(1, n + 1):
        lat, lon = geo.metres_to_latlon(DEFAULT_SPACING_M * (i - 1), 0.0)
        out.append(
            VehicleConfig(
                i,
                lat,
                lon,
                alt0,
                0.0,
                vehicle_type,
                None,  # the autopilot's own default speeds and take-off altitude
                None,
                signing=signing,
                geo=geo,
                unix_epoch_s=epoch,
                autopilot=autopilot,
                strict=strict,
            )
        )
    return out


def _check_port(name: str, port: int | None, span: int = 0, *, zero_ok: bool = False) -> None:
    if port is None:
        return
    lo = 0 if zero_ok else 1
    if not lo <= port or port + span > 65535:
        raise UsageError(f"{name} {port}: ports must lie in {lo}..65535 (for all vehicles)")


def boot_params(items: Sequence[str], store: ParamStore) -> dict[str, float]:
    """``--param NAME=VALUE`` strings -> values, checked against the vehicle's
    parameters (name, number, integer-ness, range); raises UsageError."""
    out: dict[str, float] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip().upper()
        spec = store.spec(name)
        if not sep or not name:
            raise UsageError(f"--param {item}: expected NAME=VALUE, e.g. NAV_DLL_ACT=2")
        if spec is None:
            raise UsageError(
                f"--param {item}: no parameter {name}; the emulator has {', '.join(store.names())}"
            )
        try:
            value = float(text)
        except ValueError:
            raise UsageError(f"--param {item}: {text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise UsageError(f"--param {item}: {name} must be a finite number")
        if spec.ptype == INT32 and value != int(value):
            raise UsageError(f"--param {item}: {name} is an integer")
        if not spec.lo <= value <= spec.hi:
            raise UsageError(f"--param {item}: {name} must lie in {spec.lo:g}..{spec.hi:g}")
        if name in ("MAV_SYS_ID", "MAV_SYSID"):
            raise UsageError(f"--param {item}: system ids are given by the vehicle order")
        out[name] = value
    return out


def build(args: argparse.Namespace) -> tuple[Fleet, Scenario | None]:
    """Vehicles, links, clock and fleet from parsed arguments (raises UsageError/ScenarioError)."""
    if not args.speed > 0 or args.speed > 100_000:
        raise UsageError(f"--speed {args.speed:g}: must be > 0 and <= 100000")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration {args.duration:g}: must be > 0 seconds")
    try:
        socket.getaddrinfo(args.gcs_host, None, socket.AF_INET, socket.SOCK_DGRAM)
    except (OSError, UnicodeError):
        raise UsageError(f"--gcs-host {args.gcs_host}: not an IPv4 address or a known host"
                         ) from None
    scenario = load_scenario(args.scenario) if args.scenario else None
    key = load_signing_key(args.signing_key_file)
    epoch = time.time()
    configs = vehicle_configs(
        scenario,
        args.vehicles,
        args.vehicle_type,
        signing=key is not None,
        unix_epoch_s=epoch,
        autopilot=args.autopilot,
        strict=args.px4_strict,
    )
    n = len(configs)
    if args.port_step < 0 and n > 1:
        raise UsageError(f"--port-step {args.port_step}: must be >= 0")
    _check_port("--gcs-port-base", args.gcs_port_base, args.port_step * (n - 1))
    _check_port("--vehicle-port-base", args.vehicle_port_base, n - 1)
    _check_port("--control-port", args.control_port, zero_ok=True)
    clock = SimClock(args.speed)
    now = clock.now()
    vehicles = [Vehicle(c, now) for c in configs]
    for name, value in boot_params(args.param, vehicles[0].params).items():
        for v in vehicles:
            v.params.set(name, value)
    links = [
        Link(c.sysid, c.compid, signing_key=key, seed=args.seed)
        for c in configs
    ]
    fleet = Fleet(
        vehicles,
        links,
        gcs_host=args.gcs_host,
        gcs_port_base=args.gcs_port_base,
        port_step=args.port_step,
        vehicle_port_base=args.vehicle_port_base,
        clock=clock,
    )
    return fleet, scenario


def install_extensions(
    fleet: Fleet, scenario: Scenario | None, seed: int, **options: object
) -> control.Extensions:
    """Camera, radio, fault schedule and runtime control (sim_autopilot.control)."""
    ext = control.Extensions(
        fleet.vehicles_by_sysid,
        fleet.links_by_sysid,
        fleet.emit,
        fleet.kill,
        fleet.now,
        scenario=scenario,
        seed=seed,
        **options,  # type: ignore[arg-type]
    )
    fleet.add_extension(ext)
    return ext


async def _attach(args: argparse.Namespace) -> int:
    from sim_autopilot.attach import Payload, parse_targets, run_attach

    targets = parse_targets(args.attach)
    if not args.scenario:
        raise UsageError("--attach needs a SCENARIO (the world the camera and radio model)")
    if args.vehicles is not None and args.vehicles != len(targets):
        raise UsageError(f"--vehicles {args.vehicles}: --attach gives {len(targets)} vehicles")
    _check_port("--gcs-port-base", args.gcs_port_base, args.port_step * (len(targets) - 1))
    _check_port("--vehicle-port-base", args.vehicle_port_base, len(targets) - 1)
    opts = control.extension_options(args)
    payload = Payload(load_scenario(args.scenario), targets, gcs_host=args.gcs_host,
                      gcs_port_base=args.gcs_port_base, port_step=args.port_step,
                      vehicle_port_base=args.vehicle_port_base, seed=args.seed,
                      radio_range_m=opts["radio_range_m"], camera=opts["camera"],
                      announce=lambda line: print(line, flush=True))
    try:
        await run_attach(payload, duration_s=args.duration)
    except OSError as exc:
        raise UsageError(f"cannot open the ground ports: {exc.strerror}") from None
    return 0


async def _main(args: argparse.Namespace) -> int:
    if args.attach:
        return await _attach(args)
    fleet, scenario = build(args)
    ext = install_extensions(fleet, scenario, args.seed, **control.extension_options(args))
    server = None
    if args.control_port is not None:
        try:
            server = await control.ControlServer.start(ext.control, args.control_port)
        except OSError as exc:
            raise UsageError(f"--control-port {args.control_port}: {exc.strerror}") from None

    def announce(line: str) -> None:
        if line.startswith("ready") and server is not None:
            print(f"control: udp 127.0.0.1:{server.port}", flush=True)
        print(line, flush=True)

    try:
        await run_fleet(fleet, announce=announce, duration_s=args.duration)
    except OSError as exc:
        raise UsageError(f"cannot open the vehicles' UDP ports: {exc.strerror}") from None
    finally:
        if server is not None:
            server.close()
    return 0


def run(args: argparse.Namespace) -> int:
    if args.log is not None:
        try:
            handler = logging.FileHandler(args.log, encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--log {args.log}: cannot be written ({exc.strerror})") from None
        handler.setFormatter(logging.Formatter("%(asctime)s %(name)s %(message)s"))
        root = logging.getLogger("sim_autopilot")
        root.addHandler(handler)
        root.setLevel(logging.INFO)
    return asyncio.run(_main(args))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except (ScenarioError, UsageError) as exc:
        print(f"sim-autopilot: error: {exc}", file=sys.stderr)
        return USAGE_EXIT
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
