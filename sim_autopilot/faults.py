"""The scenario's fault schedule, applied on the fleet's clock.

- ``vehicle_failure`` at ``at_s``: the vehicle is killed (``Vehicle.kill``:
  it falls and never produces or handles anything again) and its link is
  closed, so its socket goes silent for good.
- ``link_cut`` / ``link_loss`` / ``link_corrupt`` / ``link_latency`` from
  ``start_s`` to ``end_s`` (None = forever) on ``direction``: a
  :class:`~sim_autopilot.links.Window` on that vehicle's Link, evaluated at
  each datagram's vehicle time, so the window acts exactly from its start to
  its end whatever the tick rate.

Time base.  Fault times are mission time by default (the clock the scenario's
R(t) and ``mavsearch simulate`` count on: 0 when the first camera starts, see
``mission_clock.py``); the schedule is armed when the mission starts, and
nothing of it happens before.  With ``time_base="boot"`` they are vehicle time
since boot and armed at once (useful without a camera, e.g. for tests of the
links alone).
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

from mavsearch.scenario import FAULT_KINDS, Fault
from sim_autopilot.links import Link, Window
from sim_autopilot.mission_clock import MissionClock

TIME_BASES = ("mission", "boot")
SCHEDULE_TAG = "schedule"


def fault_window(fault: Fault, offset_s: float = 0.0) -> Window:
    """The Link window of a ``link_*`` fault, shifted by ``offset_s`` (the mission start);
    what it does is the fault kind's entry in :data:`mavsearch.scenario.FAULT_KINDS`."""
    kind = FAULT_KINDS.get(fault.kind)
    if kind is None or kind.window is None:
        raise ValueError(f"{fault.kind} is not a link fault")
    end = None if fault.end_s is None else fault.end_s + offset_s
    return Window(fault.start_s + offset_s, end, tag=SCHEDULE_TAG, **kind.window(fault))


@dataclass
class FaultSchedule:
    """Arms a scenario's faults on the links and kills vehicles when their time comes."""

    faults: Sequence[Fault]
    links: Mapping[int, Link]
    kill: Callable[[int, float], None]  # (sysid, vehicle time): the fleet's kill
    clock: MissionClock = field(default_factory=MissionClock)
    time_base: str = "mission"
    armed_at: float | None = None
    killed: list[tuple[int, float]] = field(default_factory=list)  # (sysid, vehicle time)
    _failures: list[tuple[float, int]] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.time_base not in TIME_BASES:
            raise ValueError(f"time base must be mission or boot, got {self.time_base!r}")
        for f in self.faults:
            if f.vehicle not in self.links:
                raise ValueError(f"the fault schedule names vehicle {f.vehicle}, which is not here")

    def install(self) -> None:
        if self.time_base == "boot":
            self._arm(0.0)
        else:
            self.clock.on_start(self._arm)

    def _arm(self, offset_s: float) -> None:
        if self.armed_at is not None:
            return
        self.armed_at = offset_s
        for f in self.faults:
            if FAULT_KINDS[f.kind].window is None:  # a death, not a link window
                heapq.heappush(self._failures, (f.start_s + offset_s, f.vehicle))
            else:
                self.links[f.vehicle].faults.add_window(fault_window(f, offset_s), f.direction)

    def next_due(self) -> float | None:
        return self._failures[0][0] if self._failures else None

    def on_tick(self, now: float) -> None:
        while self._failures and self._failures[0][0] <= now:
            _, sysid = heapq.heappop(self._failures)
            # The vehicle's clock only moves forward: it dies at this tick,
            # at most one tick after its time (fleets tick up to next_due()).
            self.kill(sysid, now)
            self.killed.append((sysid, now))
