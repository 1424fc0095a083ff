"""``mavsearch simulate SCENARIO``: run a scenario headless on the world model.

Progress on stderr (only when it is a terminal and without ``--json``), a
summary table on stdout, or with ``--json`` exactly one JSON object on stdout.
``--out DIR`` writes summary.json, timeline.csv, map.png and coverage.png.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from mavsearch import argtypes
from mavsearch.errors import UsageError
from mavsearch.resources import check_memory
from mavsearch.scenario import MAX_STEPS, load_scenario
from mavsearch.simulate import POLICIES, simulate, summary_of, write_outputs

EXAMPLES = """\
examples:
  mavsearch simulate demo
  mavsearch simulate paper-5.2-moving-targets --seed 1 --out out/5.2
  mavsearch simulate missions/paper-5.5-comm-sweep.toml --range-m 20000 --json
"""

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario",
                        help="scenario file, or a bundled scenario's name (mavsearch missions)")
    parser.add_argument("--seed", type=argtypes.integer(0), default=0,
                        help="world and planner seed (default 0)")
    parser.add_argument("--policy", choices=POLICIES, default="horizon",
                        help="decision policy (default horizon: exhaustive q-step search)")
    parser.add_argument("--steps", type=argtypes.integer(1, MAX_STEPS), default=None,
                        help="decision steps to run (default: the scenario's)")
    parser.add_argument("--range-m", type=argtypes.number(0.0, unit="metres"), default=None,
                        dest="range_m",
                        help="constant communication distance R in metres (one point of a sweep)")
    parser.add_argument("--out", type=Path, default=None,
                        help="write summary.json, timeline.csv, map.png, coverage.png here")
    parser.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def run(args: argparse.Namespace) -> int:
    scenario = load_scenario(args.scenario)
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        raise UsageError(f"--out: {args.out} exists and is not a directory")
    if args.range_m is not None:
        scenario = scenario.with_range(args.range_m)
    if args.steps is not None:
        scenario = dataclasses.replace(scenario, steps=args.steps)
    check_memory(scenario, what=f"simulate {args.scenario}")

    show_progress = not args.json and sys.stderr.isatty()
    if show_progress:
        from rich.progress import Progress

        with Progress(transient=True) as bar:
            task = bar.add_task(f"{scenario.name} [{args.policy}]", total=scenario.steps)
            result = simulate(scenario, args.seed, args.policy,
                              progress=lambda done, _total: bar.update(task, completed=done))
    else:
        result = simulate(scenario, args.seed, args.policy)

    summary = summary_of(result)
    if args.out is not None:
        try:
            write_outputs(result, args.out, summary)
        except OSError as exc:
            raise UsageError(f"--out: cannot write {args.out} ({exc.strerror or exc})") from None
    if args.json:
        sys.stdout.write(json.dumps(summary, allow_nan=False) + "\n")
    else:
        _print_table(summary, args.out)
    return 0


def _print_table(s: dict[str, Any], out: Path | None) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"simulate {s['scenario']}", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    sep = s["min_separation_m"]
    rows = [
        ("seed / policy", f"{s['seed']} / {s['policy']}"),
        ("steps", f"{s['steps']} x {s['step_s']:g} s"),
        ("coverage", f"{s['coverage']:.1%}"),
        *[(f"captured class {c}", f"{n} / {s['targets'][c]}") for c, n in s["captured"].items()],
        ("exchanges", str(s["exchanges"])),
        ("min separation", "-" if sep is None else f"{sep:.0f} m"),
        ("failures", ", ".join(f"UAV {f['vehicle']} at {f['time_s']:g} s" for f in s["failures"])
         or "none"),
        ("alive at end", f"{s['alive_end']} / {s['uavs']}"),
        ("wall time", f"{s['wall_s']:.2f} s"),
    ]
    if out is not None:
        rows.append(("written to", str(out)))
    for k, v in rows:
        table.add_row(k, v)
    Console(file=sys.stdout).print(table)
