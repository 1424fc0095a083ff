"""``mavsearch``: the command line.

Each sub-command lives in its own module exposing ``add_arguments(parser)``,
``run(args) -> int`` and ``EXAMPLES`` (shown at the end of its ``--help``);
this file only dispatches and turns user errors (:class:`ScenarioError`,
:class:`UsageError`) into one line on stderr and exit status 2.  Shell
completion comes from argcomplete (the ``completion`` extra) when installed:
``mavsearch completion bash`` prints the hook.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import os
import sys
from collections.abc import Sequence
from typing import Any, NoReturn

from mavsearch.errors import USAGE_EXIT, UsageError
from mavsearch.scenario import ScenarioError

COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("mavsearch.simulate_cli", "run a scenario headless on the world model"),
    "fly": ("mavsearch.fly.cli", "fly a scenario over MAVLink with real or emulated vehicles"),
    "demo": ("mavsearch.fly.demo", "start the bundled emulator and fly a scenario on it"),
    "export": ("mavsearch.export_cli", "a run's output as QGC .plan, WPL, KML or GeoJSON"),
    "plan": ("mavsearch.plan_cli", "write a conventional survey (lawnmower) for a ground station"),
    "view": ("mavsearch.view_cli", "replay a finished run in the browser, with a time slider"),
    "missions": ("mavsearch.missions_cli", "list the bundled scenarios"),
    "completion": ("mavsearch.completion", "print a shell-completion script"),
    "sweep": ("mavsearch.sweep.cli", "many seeded headless runs of a scenario with varied keys"),
    "report": ("mavsearch.fly.replay", "rebuild a flight's report from its flight.jsonl"),
}


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse exits 2 too; keep it to one line
        self.exit(USAGE_EXIT, f"{self.prog}: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="mavsearch",
        description="Cooperative UAV-swarm search for moving targets, flown over MAVLink.",
        epilog="examples:\n  mavsearch demo\n  mavsearch simulate paper-5.2-moving-targets --out "
               "out/5.2\n  mavsearch COMMAND --help",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"mavsearch {version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (module_name, help_text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        cmd = sub.add_parser(name, help=help_text, description=help_text,
                             epilog=module.EXAMPLES,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(cmd)
        cmd.set_defaults(_run=module.run)
    return parser


def _complete_scenarios(parser: argparse.ArgumentParser, files: Any) -> None:
    """SCENARIO arguments complete to the bundled names and to *.toml files."""
    from mavsearch.scenario import bundled_scenarios

    def complete(prefix: str, **_: Any) -> list[str]:
        return [n for n in bundled_scenarios() if n.startswith(prefix)] + list(files(prefix))

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for cmd in action.choices.values():
                for a in cmd._actions:
                    if a.dest in ("scenario", "mission"):
                        a.completer = complete  # type: ignore[attr-defined]


def version() -> str:
    try:
        return importlib.metadata.version("mavsearch")
    except importlib.metadata.PackageNotFoundError:  # run from a checkout, not installed
        return "unknown"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    if "_ARGCOMPLETE" in os.environ:  # a shell asks for completions (mavsearch completion)
        try:
            import argcomplete
        except ImportError:
            return 1
        _complete_scenarios(parser, argcomplete.completers.FilesCompleter(("toml",)))
        argcomplete.autocomplete(parser)
    args = parser.parse_args(argv)
    try:
        return int(args._run(args))
    except (ScenarioError, UsageError) as exc:
        print(f"mavsearch {args.command}: error: {exc}", file=sys.stderr)
        return USAGE_EXIT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
