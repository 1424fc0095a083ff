"""Fly tests use the emulator fixture of tests/sim_autopilot/conftest.py (one place).

That conftest is not importable as a module from here, so it is loaded by path;
``emulator_factory`` is re-exported as a fixture and ``start_emulator`` as a helper.
"""

from __future__ import annotations

import importlib.util
import json
import socket
import sys
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[3]
_spec = importlib.util.spec_from_file_location(
    "sim_autopilot_test_harness", REPO / "tests" / "sim_autopilot" / "conftest.py")
assert _spec is not None and _spec.loader is not None
harness = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = harness
_spec.loader.exec_module(harness)

emulator_factory = harness.emulator_factory  # the fixture, re-exported
start_emulator = harness.start_emulator


def _control(emu: Any, **request: Any) -> dict[str, Any]:
    """One request to the emulator's UDP/JSON control port."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5.0)
        s.sendto(json.dumps(request).encode(), ("127.0.0.1", emu.control_port))
        data, _ = s.recvfrom(65536)
    return json.loads(data)


@pytest.fixture
def control() -> Any:
    """``control(emu, cmd=..., ...)``: the emulator's runtime control, as a fixture."""
    return _control
