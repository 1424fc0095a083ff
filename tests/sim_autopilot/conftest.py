"""Emulator fixtures: the one harness in tests/emulator_harness.py."""

from emulator_harness import emulator, emulator_factory  # noqa: F401
