"""One swarm clock: each vehicle's clock against the wall, and against vehicle 1's.

Separate autopilot processes (SITL instances, real vehicles) keep separate
clocks: different boot times (offsets) and, under load, different rates.
:class:`VehicleClock` fits vehicle time = offset + rate * wall to recent
``time_boot_ms`` samples: the rate by least squares over a sliding window,
the offset from the least delayed sample (a message is only ever late, never
early, so the upper envelope is the clock and the rest is queueing); the swarm
clock is the first vehicle's, and :meth:`SwarmClock.to_vehicle` /
:meth:`SwarmClock.to_swarm` carry a time between it and any vehicle's own.
(Whether a vehicle is behind the swarm is the loss rule's, in vehicle time:
:mod:`mavsearch.fly.loss`.)
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

WINDOW = 256  # samples per fit
REFIT = 8  # refit every this many samples (positions come at 5 Hz of vehicle time)
# ... and at most this often in wall seconds: at 200x positions come at 1000 Hz a
# vehicle, and a fit per 8 of them was a tenth of fly's CPU; the rate does not change
# within a step (the offset still follows every sample between fits).
REFIT_WALL_S = 0.05
MIN_SPAN_S = 0.2  # wall seconds of samples before a rate is fitted


@dataclass
class VehicleClock:
    samples: deque[tuple[float, float]] = field(default_factory=lambda: deque(maxlen=WINDOW))
    rate: float = 1.0  # vehicle seconds per wall second
    offset: float = 0.0  # vehicle time at wall 0
    _fed: int = 0
    _fitted_wall: float = -float("inf")  # wall time of the last fit

    def feed(self, wall: float, vehicle: float) -> None:
        if self.samples and vehicle < self.samples[-1][1] - 60.0:
            self.samples.clear()  # a reboot resets its clock
            self._fed = 0
        self.samples.append((wall, vehicle))
        self._fed += 1
        if (self._fed % REFIT or wall - self._fitted_wall < REFIT_WALL_S) and \
                len(self.samples) > 1:
            self.offset = max(self.offset, vehicle - self.rate * wall)  # between refits
            return
        self._fitted_wall = wall
        w = np.array([s[0] for s in self.samples])
        v = np.array([s[1] for s in self.samples])
        if w[-1] - w[0] >= MIN_SPAN_S:
            self.rate = float(np.polyfit(w - w[0], v, 1)[0])
        self.offset = float(np.max(v - self.rate * w))

    @property
    def known(self) -> bool:
        return bool(self.samples)

    def at(self, wall: float) -> float:
        """The vehicle's time at monotonic wall time ``wall``."""
        return self.offset + self.rate * wall


@dataclass
class SwarmClock:
    clocks: list[VehicleClock]

    @classmethod
    def of(cls, n: int) -> SwarmClock:
        return cls([VehicleClock() for _ in range(n)])

    def feed(self, i: int, wall: float, vehicle: float) -> None:
        self.clocks[i].feed(wall, vehicle)

    def now(self, wall: float) -> float:
        """Swarm time: the first vehicle's clock."""
        return self.clocks[0].at(wall)

    def to_vehicle(self, i: int, swarm_t: float, wall: float) -> float:
        """Swarm time ``swarm_t`` on vehicle ``i``'s clock (offset measured at ``wall``)."""
        c = self.clocks[i]
        if not c.known or not self.clocks[0].known:
            return swarm_t
        return swarm_t + c.at(wall) - self.now(wall)

    def to_swarm(self, i: int, vehicle_t: float, wall: float) -> float:
        return vehicle_t - self.to_vehicle(i, 0.0, wall)
