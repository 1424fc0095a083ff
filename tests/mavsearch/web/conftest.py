"""The web tests fly the demo against the emulator (tests/emulator_harness.py)."""

from emulator_harness import emulator_factory  # noqa: F401
