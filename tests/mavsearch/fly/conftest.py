"""Fly tests fly against the emulator (tests/emulator_harness.py) and, marked ``sitl``,
against real ArduPilot/PX4 SITL (tests/sitl_harness.py)."""

from __future__ import annotations

import functools
from typing import Any

import pytest
from emulator_harness import control as _control
from emulator_harness import emulator_factory  # noqa: F401
from sitl_harness import sitl_swarm  # noqa: F401


@pytest.fixture
def control() -> Any:
    """``control(emu, cmd=..., ...)``: the emulator's runtime control, as a fixture."""
    return functools.partial(_control, check=False)
