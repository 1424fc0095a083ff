"""flight.jsonl: an append-only log of one flight, one JSON object per line.

Every record has ``kind`` (telemetry, decision, upload, exchange, link, step,
note), ``wall_s`` (seconds since the run began, for the operator) and, where
it means something, ``vehicle`` (1-based) and ``mission_s`` (vehicle time
since the search began).  Lines are buffered and flushed once per decision
step, so a crash loses at most the step in flight; link events and notes,
rare and what an operator looks for first (also before the search starts),
are flushed as they come.

For the replay (``mavsearch view DIR``) a ``maps`` record holds the swarm's
target-probability map (the cell-wise maximum over the searching vehicles'
p maps, Eq. 12-13, as the live page draws it) every :func:`map_every` steps,
written and flushed with its step.  It is stored as :func:`encode_map` makes
it: 8 bits per cell relative to the map's maximum, zlib-compressed, base64; a
60 x 50 grid costs about a kilobyte.  The uncertainty map needs no record: it
is rebuilt from the cells the steps observed (Eq. 23).

The ``begin`` and ``run`` records also carry ``utc``, the UTC time of the
record (ISO 8601): with the ``wall_s`` of the others it places the flight in
real time (the times of ``mavsearch export --format kml|geojson``).
"""

from __future__ import annotations

import base64
import datetime as dt
import json
import math
import time
import zlib
from pathlib import Path
from typing import IO, Any

import numpy as np

FLUSHED_AT_ONCE = frozenset({"link", "note"})
STAMPED = frozenset({"begin", "run"})  # these records carry the UTC time too
MAPS_PER_FLIGHT = 150  # at most about this many maps records, whatever the steps
MAP_LEVELS = 255


def map_every(steps: int) -> int:
    """Steps between two ``maps`` records: every step up to 150 steps, then fewer."""
    return max(1, math.ceil(steps / MAPS_PER_FLIGHT))


def encode_map(a: np.ndarray) -> dict[str, Any]:
    """A (W, H) map of values >= 0 as a compact JSON-ready dict (module docstring):
    the display needs the shape of the map, not its third digit."""
    a = np.nan_to_num(np.asarray(a, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    a = np.clip(a, 0.0, None)
    top = float(a.max()) if a.size else 0.0
    q = np.zeros(a.shape, dtype=np.uint8) if top <= 0 else \
        np.rint(a / top * MAP_LEVELS).astype(np.uint8)
    # Rows of y, x fastest: the order the page reads.
    data = base64.b64encode(zlib.compress(q.T.tobytes(), 6)).decode("ascii")
    return {"w": int(a.shape[0]), "h": int(a.shape[1]), "max": top, "u8": data}


def decode_map(rec: dict[str, Any]) -> np.ndarray:
    """:func:`encode_map`'s dict back to a (W, H) float map (to 1/255 of its maximum)."""
    w, h = int(rec["w"]), int(rec["h"])
    try:
        raw = zlib.decompress(base64.b64decode(rec["u8"], validate=True))
    except zlib.error as exc:  # binascii.Error is a ValueError already
        raise ValueError(f"not a compressed map ({exc})") from None
    if len(raw) != w * h:
        raise ValueError(f"a {w} x {h} map holds {len(raw)} cells")
    q = np.frombuffer(raw, dtype=np.uint8).reshape(h, w).T
    return q.astype(np.float64) * (float(rec["max"]) / MAP_LEVELS)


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


def utc_text(t: dt.datetime) -> str:
    """ISO 8601 in UTC to the millisecond, ``Z`` for the zone (as KML and GeoJSON use)."""
    return t.astimezone(dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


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
        if kind in STAMPED:
            rec["utc"] = utc_text(dt.datetime.now(dt.UTC))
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
