"""``mavsearch missions``: the bundled scenarios, which any command takes by bare name."""

from __future__ import annotations

import argparse
import json
import sys

from mavsearch.scenario import bundled_scenarios, load_scenario

EXAMPLES = """\
examples:
  mavsearch missions
  mavsearch missions --json
  mavsearch simulate paper-5.2-moving-targets --seed 1   # a bundled scenario by name
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true",
                        help="print one JSON list (name, file, description, vehicles, grid, steps)")


def run(args: argparse.Namespace) -> int:
    rows = []
    for name, path in bundled_scenarios().items():
        sc = load_scenario(path)
        rows.append({"name": name, "file": str(path), "description": sc.description,
                     "vehicles": len(sc.vehicles), "targets": len(sc.targets),
                     "grid": [sc.area.width, sc.area.height], "cell_m": sc.area.cell_m,
                     "steps": sc.steps, "step_s": sc.step_s})
    if args.json:
        sys.stdout.write(json.dumps(rows) + "\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title="bundled scenarios (give the name to simulate, demo, fly --mission)")
    for col in ("name", "UAVs", "targets", "grid", "mission"):
        table.add_column(col, no_wrap=True)
    table.add_column("description")
    for r in rows:
        w, h = r["grid"]
        table.add_row(r["name"], str(r["vehicles"]), str(r["targets"]),
                      f"{w}x{h} x {r['cell_m']:g} m", f"{r['steps']} x {r['step_s']:g} s",
                      r["description"])
    Console(file=sys.stdout).print(table)
    return 0
