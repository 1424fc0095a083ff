"""Vehicle time: seconds since boot, running ``speed`` times faster than the wall.

The only place the emulator reads the wall clock (time.monotonic); everything
downstream is handed vehicle time.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class SimClock:
    def __init__(self, speed: float = 1.0, *, wall: Callable[[], float] = time.monotonic) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed = float(speed)
        self._wall = wall
        self._t0 = wall()

    def now(self) -> float:
        """Vehicle time in seconds since boot."""
        return (self._wall() - self._t0) * self.speed

    def wall_delay(self, vehicle_s: float) -> float:
        """Wall seconds until ``vehicle_s`` of vehicle time have passed."""
        return max(0.0, vehicle_s) / self.speed
