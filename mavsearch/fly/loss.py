"""When a vehicle is lost, and when it is back: one rule, in vehicle time.

A searching vehicle whose news is more than ``link_timeout_s`` of vehicle time
behind the swarm's, for more than :data:`LINK_FLOOR_WALL_S` of wall time, is
lost, whether it fell silent (:data:`SILENT`) or is heard but late
(:data:`LATE`: its clock or its link behind); it is back once it is in time
again.  Its *news* is its last message on its own clock, counted from that
clock's reading at one wall instant, the cameras' start (:meth:`LossRule.start`):
boot times cancel out, and so do the cameras' own start offsets, which a base
taken from each vehicle's first frame would keep (a camera started 0.7 s later
would read 0.7 s behind).  The swarm's news is the freshest other searching
vehicle's, so a ground station that reads every link late judges no one.  Wall
time in which no other vehicle was heard (every vehicle stalled at once), or in which
our own process did not run (the ground station starved), is nobody's time behind:
afterwards the links are read one after another, and the first one read must not
make the others late (:meth:`LossRule.judge`, :meth:`LossRule.unwatched`).

With every link silent no other clock says time goes by: then the wall at the
measured speed stands for the swarm's clock once :data:`ALL_SILENT_WALL_S` have
passed (found "while behind"), or, after the fact, the vehicle's own clock when
it speaks again (:meth:`LossRule.gap`, :meth:`LossRule.on_return`): positions
more than ``link_timeout_s`` of its time and a wall second apart, with frames of
steps inside that gap missing, were news that far behind (found "on its
return").  A vehicle process that only stalled sends every frame that fell due,
late, so none is missing and it was not behind in vehicle time.

The runner (:mod:`mavsearch.fly.runner`) acts on the verdicts: status, the
``lost`` link event (``reason``, ``found``, ``behind_vehicle_s``, ``mission_s``),
re-synchronisation.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from mavsearch.fly.clock import SwarmClock
from mavsearch.fly.craft import SEARCHING, Craft

LINK_FLOOR_WALL_S = 1.0  # a vehicle is never lost after less wall time than this behind
# Wall seconds a silence must last before it counts when no other vehicle is heard either:
# then nobody's clock measures it (lockstep SITLs on a starved machine stop their clocks;
# a starved ground station reads every link late), so only a long silence is a loss.
# 10 s: PX4's own data-link loss time (COM_DL_LOSS_T).
ALL_SILENT_WALL_S = 10.0
# Why a vehicle was lost (the ``reason`` of its ``lost`` link event; the rule is one).
SILENT = "silent"  # nothing heard from it for most of the time it was behind
LATE = "late"  # heard, but what it says is old on the swarm's clock (its clock or link late)
# When the rule found it (``found``): while it was behind, or once it spoke again.
FOUND_LIVE, FOUND_ON_RETURN = "while behind", "on its return"


@dataclass(frozen=True)
class Verdict:
    """A vehicle found lost: its news (``last_s``, its own clock) ``behind_s`` vehicle
    seconds behind the swarm's; lost since decision step ``since_step``."""

    reason: str  # SILENT or LATE
    found: str  # FOUND_LIVE or FOUND_ON_RETURN
    behind_s: float
    last_s: float
    since_step: int
    facts: dict[str, object] = field(default_factory=dict)  # more for the link event
    back_s: float | None = None  # found on its return: its clock when heard again


@dataclass
class LossRule:
    link_timeout_s: float  # vehicle time
    base: list[float]  # each vehicle's own clock at the cameras' start

    @classmethod
    def of(cls, link_timeout_s: float, n: int) -> LossRule:
        return cls(link_timeout_s, [0.0] * n)

    def start(self, crafts: Sequence[Craft], swarm: SwarmClock, wall: float) -> None:
        """The cameras started at ``wall``: each clock's reading then is its news' zero."""
        for c in crafts:
            clock = swarm.clocks[c.index]
            self.base[c.index] = clock.at(wall) if clock.known else c.link.vehicle_time_s
            c.in_time_wall = wall  # how long it has been behind runs from the search's start

    def back(self, c: Craft, wall: float) -> None:
        """``c`` searches again from ``wall`` (it was lost and is back, in time): how long
        it has been behind runs from its return."""
        c.in_time_wall = wall

    def rebase(self, c: Craft, crafts: Sequence[Craft], mission_now: float) -> None:
        """A relaunched vehicle's clock restarted with its reboot: its news is taken to be
        in time now, with the swarm's (else the mission time)."""
        others = [self.news_s(o) for o in crafts if o is not c and o.status == SEARCHING]
        self.base[c.index] = c.link.vehicle_time_s - (max(others) if others else mission_now)

    def news_s(self, c: Craft) -> float:
        """Vehicle seconds from the cameras' start to ``c``'s last message, on its clock."""
        return c.link.vehicle_time_s - self.base[c.index]

    def behind_s(self, c: Craft, crafts: Sequence[Craft], timeout_wall: float,
                 speed: float, others: list[Craft] | None = None) -> float:
        """Vehicle seconds ``c``'s news is behind the swarm's: the freshest other searching
        vehicle's heard within ``timeout_wall``; with no one else heard, its wall silence
        at the measured ``speed`` once it has lasted :data:`ALL_SILENT_WALL_S` (before
        that, no clock says time went by); ``others``: those, when the caller has them."""
        if others is None:
            others = self._heard_others(c, crafts, timeout_wall)
        if not others:
            silent = c.link.silent_for()
            return silent * speed if silent >= ALL_SILENT_WALL_S else 0.0
        return max(self.news_s(o) for o in others) - self.news_s(c)

    def unwatched(self, crafts: Sequence[Craft], wall_s: float) -> None:
        """Our own process did not run for ``wall_s`` (the ground station was starved):
        that wall time is no time behind.  Nobody was judged meanwhile and the sockets
        hold what came, read link by link afterwards, so for a moment some links look
        behind the others by the backlog; without this, a stall of more than
        LINK_FLOOR_WALL_S would find every vehicle read last lost at once."""
        for c in crafts:
            c.in_time_wall += wall_s

    @staticmethod
    def _heard_others(c: Craft, crafts: Sequence[Craft], timeout_wall: float) -> list[Craft]:
        return [o for o in crafts if o is not c and o.status == SEARCHING
                and o.link.silent_for() <= timeout_wall]

    def over(self, behind_s: float, behind_wall_s: float) -> bool:
        """The threshold: more than ``link_timeout_s`` of vehicle time behind, for more
        than LINK_FLOOR_WALL_S of wall time (a very fast emulator is not judged on
        scheduling noise)."""
        return behind_s > self.link_timeout_s and behind_wall_s > LINK_FLOOR_WALL_S

    def judge(self, c: Craft, crafts: Sequence[Craft], wall: float, timeout_wall: float,
              speed: float, step: int) -> tuple[bool, Verdict | None]:
        """The rule as it happens: (in time now, a verdict if ``c`` is searching and lost)."""
        silent = c.link.silent_for()
        others = self._heard_others(c, crafts, timeout_wall)
        alone = not others
        if alone and silent < ALL_SILENT_WALL_S:
            # Nobody heard: no clock says time goes by, so it is in time as of now, not
            # only as of its last message.  After a stall of every vehicle at once (the
            # machine starved the emulator) the links come back one after another, and
            # the first one heard must not make the others' shared silence time behind.
            c.in_time_wall = wall
            return True, None
        behind = self.behind_s(c, crafts, timeout_wall, speed, others)
        if behind <= self.link_timeout_s:
            # In time as of its last message: how long it is behind runs from there.
            c.in_time_wall = max(c.in_time_wall, wall - silent)
            return True, None
        # Nobody heard for ALL_SILENT_WALL_S: its silence is the time it has been behind.
        behind_wall = silent if alone else wall - c.in_time_wall
        if c.status != SEARCHING or not self.over(behind, behind_wall):
            return False, None
        # Silent for most of the time it has been behind, or heard but late.
        reason = SILENT if silent > 0.5 * behind_wall else LATE
        return False, Verdict(reason, FOUND_LIVE, behind, c.link.vehicle_time_s, step,
                              {"silent_s": round(silent, 2)})

    def in_time(self, c: Craft, crafts: Sequence[Craft], timeout_wall: float,
                speed: float) -> bool:
        return self.behind_s(c, crafts, timeout_wall, speed) <= self.link_timeout_s

    def gap(self, c: Craft, last: tuple[float, float], now: tuple[float, float]) -> None:
        """Two positions of a searching vehicle, (vehicle time, wall time) each, with
        nothing between: over the threshold, a silence for :meth:`on_return` to judge."""
        if self.over(now[0] - last[0], now[1] - last[1]):
            c.silence = (last[0], now[0])

    def on_return(self, c: Craft, frame_s: float, step_s: float) -> Verdict | None:
        """``c``'s silence, once a frame (its clock: ``frame_s``) is past it: its news
        stopped while its own clock (and so the swarm's) ran on, if frames of steps
        inside it never came; else nothing (a stalled process sends them late)."""
        if c.silence is None or c.mission_t0_s is None:
            return None
        last_s, back_s = c.silence
        if frame_s < back_s:
            return None  # frames from before its return: judged later
        c.silence = None
        t0 = c.mission_t0_s
        inside = range(math.floor((last_s - t0) / step_s) + 1, math.ceil((back_s - t0) / step_s))
        missing = [n for n in inside if n not in c.frames]
        if not missing:
            return None
        return Verdict(SILENT, FOUND_ON_RETURN, back_s - last_s, last_s, missing[0],
                       {"frames_missing": len(missing)}, back_s)
