"""``mavsearch completion SHELL``: print the shell hook that completes mavsearch's commands.

The completions themselves come from argcomplete, which reads the same
argparse parser the commands use, so every sub-command, flag and choice
completes without a second list to keep; it is the optional ``completion``
extra.
"""

from __future__ import annotations

import argparse
import sys

from mavsearch.errors import UsageError

SHELLS = ("bash", "zsh", "fish", "tcsh")

EXAMPLES = """\
examples:
  eval "$(mavsearch completion bash)"            # this shell; add it to ~/.bashrc to keep it
  mavsearch completion zsh > ~/.zfunc/_mavsearch
  mavsearch completion fish > ~/.config/fish/completions/mavsearch.fish
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("shell", choices=SHELLS, help="the shell to print the hook for")


def run(args: argparse.Namespace) -> int:
    try:
        import argcomplete
    except ImportError:
        raise UsageError("shell completion needs argcomplete: "
                         "pip install 'mavsearch[completion]'") from None
    sys.stdout.write(argcomplete.shellcode(["mavsearch"], shell=args.shell))
    return 0
