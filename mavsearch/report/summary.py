"""The run summary: one flat, JSON-ready dict (the ``--json`` output and summary.json)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

CLASSES = ("1", "2", "3", "4")


def per_class(classes: Sequence[int]) -> dict[str, int]:
    """Count of prior classes 1..4, keyed "1".."4" (every key present)."""
    counts = dict.fromkeys(CLASSES, 0)
    for c in classes:
        counts[str(int(c))] += 1
    return counts


def _finite_or_none(value: float | None) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def build_summary(
    *,
    scenario: str,
    scenario_file: str,
    seed: int,
    policy: str,
    step_s: float,
    n_uavs: int,
    n_cells: int,
    coverage_curve: Sequence[float] | np.ndarray,
    target_classes: Sequence[int],
    captures: Sequence[dict[str, Any]],
    exchanges: int,
    min_separation_m: float | None,
    failures: Sequence[dict[str, Any]],
    alive_end: int,
    wall_s: float,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Summary of one run.

    ``captures``: one dict per captured target with at least ``class`` (int);
    ``failures``: one dict per dead vehicle (``vehicle``, ``time_s``).
    ``min_separation_m`` None (JSON null) when no two live UAVs ever coexisted.
    """
    curve = [float(c) for c in coverage_curve]
    out: dict[str, Any] = {
        "scenario": scenario,
        "scenario_file": scenario_file,
        "seed": int(seed),
        "policy": policy,
        "steps": len(curve),
        "step_s": float(step_s),
        "uavs": int(n_uavs),
        "cells": int(n_cells),
        "coverage": curve[-1] if curve else 0.0,
        "coverage_curve": curve,
        "captured": per_class([c["class"] for c in captures]),
        "targets": per_class(target_classes),
        "captures": [dict(c) for c in captures],
        "exchanges": int(exchanges),
        "min_separation_m": _finite_or_none(min_separation_m),
        "failures": [dict(f) for f in failures],
        "alive_end": int(alive_end),
    }
    if extra:
        out.update(extra)
    out["wall_s"] = float(wall_s)
    return out
