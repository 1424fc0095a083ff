"""DIR/runs.csv, streamed: one row per finished run, flushed as it comes, resumable.

Each row is written with a single ``write`` and flushed, so a sweep killed at
any moment leaves complete rows and at worst a torn last line; ``--resume``
cuts that line off and runs only the runs that have no row.  DIR/sweep.json
records the plan (:meth:`Plan.identity`) so that ``--resume`` refuses to mix
two different sweeps in one file.
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, TextIO

from mavsearch.errors import UsageError
from mavsearch.sweep.plan import Plan
from mavsearch.sweep.run import columns

__all__ = ["RunStore", "atomic_write"]

RUNS = "runs.csv"
PLAN = "sweep.json"


def atomic_write(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file: never a half-written file."""
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _line(fields: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(fields)
    return buf.getvalue()


class RunStore:
    """The finished runs of one sweep in DIR; :meth:`check` reads, :meth:`open` writes."""

    def __init__(self, out: Path, plan: Plan) -> None:
        self.out = out
        self.plan = plan
        self.header = columns(plan.keys, plan.checkpoints)
        self.done: set[int] = set()
        self._keep_bytes: int | None = None  # where the last complete row ends
        self._file: TextIO | None = None

    @property
    def runs_path(self) -> Path:
        return self.out / RUNS

    def check(self, resume: bool) -> None:
        """What DIR holds, before anything is written: UsageError when it cannot be used."""
        if self.out.exists() and not self.out.is_dir():
            raise UsageError(f"--out: {self.out} exists and is not a directory")
        plan_file = self.out / PLAN
        if not plan_file.exists() and not self.runs_path.exists():
            return
        if not resume:
            raise UsageError(f"--out: {self.out} already holds a sweep: add --resume to "
                             f"finish it, or choose another --out")
        try:
            recorded = json.loads(plan_file.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UsageError(f"--resume: cannot read {plan_file} ({exc})") from None
        ours = self.plan.identity()
        if recorded.get("scenario_sha256") != ours["scenario_sha256"]:
            raise UsageError(f"--resume: {self.out} holds a sweep of another scenario (or the "
                             f"file changed since: {recorded.get('scenario')})")
        for key, value in ours.items():
            if key != "scenario" and recorded.get(key) != value:  # the path may be spelt anew
                raise UsageError(f"--resume: {self.out} holds a different sweep ({key} was "
                                 f"{recorded.get(key)!r}, now {value!r})")
        if self.runs_path.exists():
            self._read()

    def _read(self) -> None:
        data = self.runs_path.read_bytes()
        end = data.rfind(b"\n") + 1  # anything after the last newline is a torn row
        self._keep_bytes = end
        rows = list(csv.reader(io.StringIO(data[:end].decode("utf-8"))))
        name = self.runs_path
        if not rows:
            return
        if rows[0] != self.header:
            raise UsageError(f"--resume: {name} has another header than this sweep's")
        runs = self.plan.runs
        keys = len(self.plan.keys)
        for line, row in enumerate(rows[1:], start=2):
            if len(row) != len(self.header) or not row[0].isdigit():
                raise UsageError(f"--resume: {name} line {line} is not a row of this sweep")
            index = int(row[0])
            if index >= len(runs) or index in self.done:
                raise UsageError(f"--resume: {name} line {line}: run {index} is unknown "
                                 f"or given twice")
            run = runs[index]
            if (tuple(row[1:1 + keys]) != self.plan.points[run.point].labels
                    or row[1 + keys] != str(run.seed)):
                raise UsageError(f"--resume: {name} line {line}: run {index} does not match "
                                 f"this sweep's values and seed")
            self.done.add(index)

    def open(self) -> None:
        """Create DIR (and the plan file, the header) or reopen it to append; lock it."""
        self.out.mkdir(parents=True, exist_ok=True)
        if not (self.out / PLAN).exists():
            atomic_write(self.out / PLAN, json.dumps(self.plan.identity(), indent=2) + "\n")
        f = self.runs_path.open("a+", encoding="utf-8", newline="")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            raise UsageError(f"--out: {self.out} is in use by another sweep") from None
        if self._keep_bytes is not None:
            f.truncate(self._keep_bytes)  # drop a torn last row (a kill mid-write)
        if os.fstat(f.fileno()).st_size == 0:
            f.write(_line(self.header))
            f.flush()
        self._file = f

    def append(self, row: list[str]) -> None:
        assert self._file is not None and len(row) == len(self.header)
        self._file.write(_line(row))
        self._file.flush()
        self.done.add(int(row[0]))

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RunStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
