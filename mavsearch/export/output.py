"""Where export files go, and writing them all or none."""

from __future__ import annotations

import importlib
import os
import tempfile
from pathlib import Path
from typing import Any

from mavsearch.errors import UsageError

EXTENSIONS = {"plan": ".plan", "wpl": ".waypoints", "kml": ".kml", "geojson": ".geojson"}


def optional(module: str, what: str) -> Any:
    """Import a library of the ``export`` extra, or say in one line how to install it."""
    try:
        return importlib.import_module(module)
    except ImportError:
        raise UsageError(f"{what} needs {module}: pip install 'mavsearch[export]'") from None


def per_vehicle(out: Path, vehicles: list[int]) -> dict[int, Path]:
    """One file per vehicle from ``-o``: ``{vehicle}`` in the name is replaced; otherwise,
    with several vehicles, ``-uavN`` goes before the suffix."""
    if "{vehicle}" in out.name:
        return {v: out.with_name(out.name.replace("{vehicle}", str(v))) for v in vehicles}
    if len(vehicles) == 1:
        return {vehicles[0]: out}
    return {v: out.with_name(f"{out.stem}-uav{v}{out.suffix}") for v in vehicles}


def write_all(files: dict[Path, str]) -> list[Path]:
    """Write every file or none: each goes to a temporary name first, and all are renamed
    into place only when all were written."""
    for path in files:
        if not path.parent.is_dir():
            raise UsageError(f"-o: directory {path.parent} does not exist")
        if path.is_dir():
            raise UsageError(f"-o: {path} is a directory")
    done: list[tuple[Path, Path]] = []
    try:
        for path, text in files.items():
            fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
            done.append((Path(tmp), path))
    except OSError as exc:
        for tmp, _ in done:
            tmp.unlink(missing_ok=True)
        raise UsageError(f"-o: cannot write ({exc.strerror or exc})") from None
    for tmp, path in done:
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    return list(files)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
