"""``mavsearch export DIR --format plan|kml|geojson|wpl [-o FILE]``: a finished run for
other tools: QGroundControl (.plan, one per vehicle), MAVProxy/QGC WPL 110 (one per
vehicle), Google Earth (KML) and GIS tools (GeoJSON).

DIR is a ``simulate``, ``fly`` or ``demo`` output directory (``--out``).  The
.plan and WPL files hold each vehicle's flown path (its turning points) at its
altitude and cruise speed, between a take-off and a return to launch, so the
search can be flown again or inspected in a ground station.
"""

from __future__ import annotations

import argparse
import datetime as dt
from pathlib import Path

from mavsearch.errors import UsageError
from mavsearch.export.output import EXTENSIONS, per_vehicle, write_all
from mavsearch.export.route import Route
from mavsearch.export.run import AUTOPILOTS, VEHICLE_TYPES, Airframe, Run, area_ring, load_run

EXAMPLES = """\
examples:
  mavsearch simulate demo --out out/demo && mavsearch export out/demo --format kml
  mavsearch export out/fly --format plan                 # out/fly/uav1.plan, uav2.plan, ...
  mavsearch export out/fly --format wpl -o mission-{vehicle}.waypoints
  mavsearch export out/demo --format geojson -o demo.geojson
  mavsearch export out/sim --format kml --start 2026-06-01T09:00:00Z   # times for Google Earth
"""

NO_CLOCK = dt.datetime(2000, 1, 1, tzinfo=dt.UTC)  # a simulate run's mission time 0


def utc_time(text: str) -> dt.datetime:
    """``--start``: an ISO 8601 time; without a zone it is UTC."""
    try:
        t = dt.datetime.fromisoformat(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an ISO 8601 time (e.g. 2026-06-01T09:00:00Z)") from None
    return t.replace(tzinfo=dt.UTC) if t.tzinfo is None else t.astimezone(dt.UTC)


def add_airframe_flags(parser: argparse.ArgumentParser, default_note: str) -> None:
    parser.add_argument("--autopilot", choices=sorted(AUTOPILOTS),
                        help=f"firmwareType of .plan files ({default_note})")
    parser.add_argument("--vehicle-type", choices=sorted(VEHICLE_TYPES),
                        help=f"vehicleType of .plan files ({default_note})")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", type=Path,
                        help="a simulate/fly/demo output directory")
    parser.add_argument("--format", required=True, choices=tuple(EXTENSIONS),
                        help="plan: QGroundControl, one per vehicle; wpl: QGC WPL 110 (MAVProxy "
                             "wp load), one per vehicle; kml: Google Earth; geojson: RFC 7946")
    parser.add_argument("-o", "--output", type=Path, metavar="FILE",
                        help="where to write (default DIR/uavN.plan|.waypoints, DIR/run.kml, "
                             "DIR/run.geojson); {vehicle} in the name is the vehicle number")
    add_airframe_flags(parser, "default: what the flight's vehicles said, else px4 / fixed-wing")
    parser.add_argument("--start", type=utc_time, metavar="TIME",
                        help="kml/geojson: the UTC time (ISO 8601) of mission time 0, from which "
                             "the tracks' and placemarks' times count (default: when the flight "
                             "began, from its flight.jsonl; a simulate run, which has no clock: "
                             "2000-01-01T00:00:00Z)")


def airframe(run: Run | None, number: int, args: argparse.Namespace) -> Airframe:
    heard = run.airframes.get(number) if run else None
    base = heard or Airframe()
    return Airframe(AUTOPILOTS[args.autopilot] if args.autopilot else base.autopilot,
                    VEHICLE_TYPES[args.vehicle_type] if args.vehicle_type else base.mav_type)


def start_of(run: Run, args: argparse.Namespace) -> dt.datetime:
    """Mission time 0 in UTC: ``--start``, else the flight's, else :data:`NO_CLOCK`."""
    return args.start or run.start_utc or NO_CLOCK


def route_files(routes: list[Route], fmt: str, out: Path, fence: list[tuple[float, float]],
                frames: dict[int, Airframe]) -> dict[Path, str]:
    """The .plan or WPL text of each route, keyed by its file."""
    from mavsearch.export.qgc import plan_text, wpl_text

    paths = per_vehicle(out, [r.vehicle for r in routes])
    if fmt == "plan":
        return {paths[r.vehicle]: plan_text(r, fence, frames[r.vehicle].autopilot,
                                            frames[r.vehicle].mav_type) for r in routes}
    return {paths[r.vehicle]: wpl_text(r) for r in routes}


def run(args: argparse.Namespace) -> int:
    data = load_run(args.dir)
    ext = EXTENSIONS[args.format]
    if args.format in ("plan", "wpl"):
        from mavsearch.export.route import route

        if not data.uavs:
            raise UsageError(f"{args.dir}: tracks.csv holds no vehicle track")
        routes = [route(data.scenario, t.number, t.xy) for t in data.uavs]
        frames = {t.number: airframe(data, t.number, args) for t in data.uavs}
        files = route_files(routes, args.format, args.output or args.dir / f"uav{{vehicle}}{ext}",
                            area_ring(data.scenario.area), frames)
    elif args.format == "kml":
        from mavsearch.export.kml_file import run_kml

        files = {args.output or args.dir / f"run{ext}": run_kml(data, start_of(data, args))}
    else:
        from mavsearch.export.geojson_file import run_geojson

        files = {args.output or args.dir / f"run{ext}": run_geojson(data, start_of(data, args))}
    for path in write_all(files):
        print(path)
    return 0
