"""``mavsearch``: the command line.

Each sub-command lives in its own module exposing ``add_arguments(parser)``
and ``run(args) -> int``; this file only dispatches and turns user errors
(:class:`ScenarioError`, :class:`UsageError`) into one line on stderr and exit
status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import NoReturn

from mavsearch.errors import USAGE_EXIT, UsageError
from mavsearch.scenario import ScenarioError

COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("mavsearch.simulate_cli", "run a scenario headless on the world model"),
    "fly": ("mavsearch.fly.cli", "fly a scenario over MAVLink with real or emulated vehicles"),
    "demo": ("mavsearch.fly.demo", "start the bundled emulator and fly a scenario on it"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse exits 2 too; keep it to one line
        self.exit(USAGE_EXIT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mavsearch",
        description="Cooperative UAV-swarm search for moving targets, flown over MAVLink.",
    )
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._run(args))
    except (ScenarioError, UsageError) as exc:
        print(f"mavsearch {args.command}: error: {exc}", file=sys.stderr)
        return USAGE_EXIT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
