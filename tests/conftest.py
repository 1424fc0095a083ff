"""The ``io`` marker, set on collection: tests that start processes or talk over sockets.

``make test-fast`` runs the rest (``-m "not io"``: unit and sans-IO tests, well under a
minute on an idle machine); ``make test`` runs everything.  A test is ``io`` when it
uses the emulator fixtures, lives in a ``*_udp.py`` module or in a ``test_fly_*.py``
module (fly's flights), or starts a process or an emulator itself (``subprocess``,
``start_emulator`` or ``asyncio.run`` of a flight in its body).
"""

from __future__ import annotations

import inspect
import re
from typing import Any

import pytest

EMULATOR_FIXTURES = {"emulator", "emulator_factory"}
STARTS_SOMETHING = re.compile(r"\bsubprocess\.|\bstart_emulator\(|\bPopen\(|\basyncio\.run\(")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "io: starts processes or uses sockets (not in test-fast)")


def _is_io(item: Any) -> bool:
    if EMULATOR_FIXTURES & set(getattr(item, "fixturenames", ())):
        return True
    name = item.path.name
    if name.endswith("_udp.py") or name.startswith("test_fly_"):
        return True
    fn = getattr(item, "function", None)
    try:
        src = inspect.getsource(fn) if fn is not None else ""
    except (OSError, TypeError):
        return False
    return bool(STARTS_SOMETHING.search(src))


def pytest_collection_modifyitems(items: list[Any]) -> None:
    for item in items:
        if _is_io(item):
            item.add_marker(pytest.mark.io)
