"""``mavsearch plan SCENARIO --pattern lawnmower [--format plan|wpl] [-o FILE]``: the
conventional survey of the same area with the same vehicles, for a ground station.

The boustrophedon strips are the lawnmower baseline's
(:class:`mavsearch.core.solvers.Lawnmower`): UAV i of n sweeps band i of the
rows, strips ``2r+1`` apart (r = the sensor's footprint radius), from its
start cell; one QGroundControl .plan or QGC WPL 110 file per vehicle, with the
area as a geofence in the .plan.  Fly it, then compare with the search.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mavsearch.export.output import EXTENSIONS, write_all
from mavsearch.export.route import lawnmower_path, route
from mavsearch.export.run import area_ring
from mavsearch.export_cli import add_airframe_flags, airframe, route_files
from mavsearch.scenario import load_scenario

PATTERNS = ("lawnmower",)

EXAMPLES = """\
examples:
  mavsearch plan demo --pattern lawnmower                  # demo-lawnmower-uav1.plan, ...
  mavsearch plan paper-5.2-moving-targets --pattern lawnmower --format wpl -o survey.waypoints
  mavsearch plan my-area.toml --pattern lawnmower --autopilot ardupilot --vehicle-type multicopter
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", help="scenario TOML or bundled scenario name")
    parser.add_argument("--pattern", required=True, choices=PATTERNS,
                        help="lawnmower: boustrophedon strips, one band of rows per vehicle")
    parser.add_argument("--format", default="plan", choices=("plan", "wpl"),
                        help="plan: QGroundControl (default); wpl: QGC WPL 110 (MAVProxy)")
    parser.add_argument("-o", "--output", type=Path, metavar="FILE",
                        help="where to write (default NAME-PATTERN-uavN.plan|.waypoints here); "
                             "{vehicle} in the name is the vehicle number, else -uavN is added")
    add_airframe_flags(parser, "default px4 / fixed-wing")


def run(args: argparse.Namespace) -> int:
    sc = load_scenario(args.scenario)
    numbers = range(1, len(sc.vehicles) + 1)
    routes = [route(sc, n, lawnmower_path(sc, n)) for n in numbers]
    out = args.output or Path(f"{sc.name}-{args.pattern}-uav{{vehicle}}"
                              f"{EXTENSIONS[args.format]}")
    files = route_files(routes, args.format, out, area_ring(sc.area),
                        {n: airframe(None, n, args) for n in numbers})
    for path in write_all(files):
        print(path)
    return 0
