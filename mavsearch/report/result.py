"""What a run found, in the one form both drivers fill (simulate and fly)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Capture"]


@dataclass(frozen=True)
class Capture:
    """A target's first true detection (earliest step, then lowest vehicle)."""

    target: int  # 0-based index into scenario.targets
    target_class: int
    step: int
    vehicle: int  # 1-based
    x: float  # grid coordinates where it was seen
    y: float
