"""Mission time: vehicle time since the search began.

The scenario's R(t) schedule and fault schedule are written in mission time,
the same clock ``mavsearch simulate`` counts decision steps on (step k at
``k * step_s``).  On the emulator the search begins when the first camera
starts capturing (frame 0 is decision step 0), which happens after connecting,
uploading and taking off; until then mission time is 0.  A camera that starts
while no other camera of the fleet is capturing starts a new mission (the
clock restarts): a ground station that stops every camera and starts them
again flies a search of its own.  The fault schedule is armed once, at the
first start.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field


@dataclass
class MissionClock:
    start_s: float | None = None  # vehicle time of the first camera start
    _listeners: list[Callable[[float], None]] = field(default_factory=list, repr=False)

    @property
    def started(self) -> bool:
        return self.start_s is not None

    def start(self, now: float, others_capturing: bool = False) -> None:
        """Start the mission at vehicle time ``now``; once started, it starts again
        only when no other camera is capturing (``others_capturing`` False)."""
        if self.start_s is not None and others_capturing:
            return
        self.start_s = now
        for listener in self._listeners:
            listener(now)

    def on_start(self, listener: Callable[[float], None]) -> None:
        """Call ``listener(start_s)`` when the mission starts (at once if it has)."""
        self._listeners.append(listener)
        if self.start_s is not None:
            listener(self.start_s)

    def mission_time(self, now: float) -> float:
        return 0.0 if self.start_s is None else max(0.0, now - self.start_s)

    def vehicle_time(self, mission_s: float) -> float | None:
        """The vehicle time of mission time ``mission_s``, None before the start."""
        return None if self.start_s is None else self.start_s + mission_s
