"""Errors a user can cause; the CLIs print them in one line and exit with status 2."""

from __future__ import annotations

USAGE_EXIT = 2


class UsageError(ValueError):
    """A bad flag, connection string or other user input (not a scenario file)."""
