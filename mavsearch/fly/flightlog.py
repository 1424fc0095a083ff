"""flight.jsonl: an append-only log of one flight, one JSON object per line.

Every record has ``kind`` (telemetry, decision, upload, exchange, link, step,
note), ``wall_s`` (seconds since the run began, for the operator) and, where
it means something, ``vehicle`` (1-based) and ``mission_s`` (vehicle time
since the search began).  Lines are buffered and flushed once per decision
step, so a crash loses at most the step in flight; link events and notes,
rare and what an operator looks for first (also before the search starts),
are flushed as they come.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import IO, Any

FLUSHED_AT_ONCE = frozenset({"link", "note"})


def _clean(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if hasattr(value, "item"):  # numpy scalars
        return _clean(value.item())
    return value


class FlightLog:
    """Append records; ``None`` path = keep nothing (no --out)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path
        self._t0 = time.monotonic()
        self._fh: IO[str] | None = None
        self.records = 0

    def write(self, kind: str, **fields: Any) -> None:
        self.records += 1
        if self.path is None:
            return
        if self._fh is None:
            # Opened on the first record: a run that never reached a vehicle leaves nothing.
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh = self.path.open("a", encoding="utf-8")
        rec = {"kind": kind, "wall_s": round(time.monotonic() - self._t0, 4), **fields}
        self._fh.write(json.dumps(_clean(rec), separators=(",", ":")) + "\n")
        if kind in FLUSHED_AT_ONCE:
            self._fh.flush()

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
        self._fh = None
        self.path = None  # closed for good
