"""The search flown over MAVLink: the synchronous step of docs/architecture.md on real links.

Per vehicle: wait for its heartbeat and a position (a clear error naming the
URL if it never comes), check the position against the scenario's start cell
(far away: the grid is re-anchored on vehicle 1 and we say so), arm, take off,
fly to the start-cell centre and hold there.  When every vehicle holds over
its start cell, all cameras start together (MAV_CMD_IMAGE_START_CAPTURE,
interval = step_s), so camera frame n marks decision step n on the vehicles'
own clock.  Then for k = 0, 1, ...: when every live vehicle's frame k is in,
each agent observes its frame (its footprint is negative evidence, detections
positive), shares its snapshot (``--radio mesh``: through its own vehicle's
radio; ``local``: by reported cells and R(k·step_s)), fuses what it got for
step k (waiting a bounded time; late snapshots are fused the next step and
counted), decides with its neighbours' step-k cells, and its next cells go to
the vehicle by rolling mission upload (``--dispatch mission``: the decided
cell plus the rest of the planned sequence, each leg's DO_CHANGE_SPEED set so
that the vehicle reaches the next cell centre at the next step time) or by
DO_REPOSITION.

Before the search, every vehicle gets fly's own mission state (camera stopped,
mission cleared: :func:`mavsearch.fly.recovery.establish`), so flying an
emulator that is still running the last search flies a search of its own.

Links: one rule, in vehicle time (:mod:`mavsearch.fly.loss`): a searching
vehicle whose news is more than ``link_timeout_s`` behind the swarm's (silent,
or heard late: its clock or its link behind) is lost, measured as it happens or,
with every link silent, on its return.  Its agent stops deciding and nobody
waits for it.  Heard again armed and in time, it is re-synchronised (its agent
re-anchored on its reported cell) and rejoins with the next frame; heard again
after a reboot (its boot clock went backwards) or disarmed, it is relaunched
(:func:`mavsearch.fly.recovery.relaunch`) or reported failed.  When no vehicle
is left searching, fly waits ``lost_wait_s`` of vehicle time (at least
``LOST_WAIT_FLOOR_WALL_S`` wall seconds, and for as long as a relaunch is under
way) and then ends the search: ``end_reason`` says why it ended.

Time: mission time is vehicle time (camera frames carry ``time_boot_ms``);
wall clock is used only for protocol timeouts and for bounded waits, each
scaled by the measured speed factor where it stands for mission time.

Take-off and the timed run-in are in :mod:`mavsearch.fly.launch`; turning
decisions into missions or repositions, in :mod:`mavsearch.fly.dispatch`.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from mavsearch.core.grid import UavState
from mavsearch.errors import UsageError
from mavsearch.fly import commands, recovery
from mavsearch.fly.autopilots import FLIGHT, TAKEOFF, dialect_for
from mavsearch.fly.clock import SwarmClock
from mavsearch.fly.craft import (
    DONE,
    FAILED,
    LOST,
    REBOOT_BACKWARDS_S,
    RELAUNCHING,
    SEARCHING,
    Craft,
)
from mavsearch.fly.dispatch import Dispatcher
from mavsearch.fly.flightlog import FlightLog, encode_map, map_every
from mavsearch.fly.handshake import HandshakeTimeout
from mavsearch.fly.launch import (
    FlyError,
    area_anchored_at,
    await_fix,
    launch,
    near_null,
    restore_params,
    run_in,
)
from mavsearch.fly.link import Endpoint, LinkHub, VehicleLink, check_distinct_systems, mavlink
from mavsearch.fly.loss import ALL_SILENT_WALL_S, LATE, LINK_FLOOR_WALL_S, LossRule, Verdict
from mavsearch.fly.radio import EXCHANGES  # registers the mesh exchange
from mavsearch.geo import GridGeo, distance_m, footprint_cells
from mavsearch.protocol import CameraFrame
from mavsearch.report.result import Capture, RunRecord, RunResult
from mavsearch.scenario import Scenario
from mavsearch.swarm.engine import Reading, SwarmEngine, make_agents, warm_decisions
from mavsearch.swarm.exchange import Exchange

EXIT_WAIT_S = 30.0  # wall seconds for each way of loitering/returning at the end (loaded SITL)
REANCHOR_FACTOR = 2.0  # farther than this many area diagonals from its start: re-anchor
NO_CAMERA_STEPS = 3  # no CAMERA_FRAME this many steps after the start: say so
# A vehicle silent this many steps of wall time ends the wait for its frame, and does
# not fly the step without one (heard within it, it does).
SILENT_STEPS = 0.5
LOST_WAIT_FLOOR_WALL_S = 10.0  # all lost: never give up after less wall time than this
WATCH_PERIOD_S = 0.05  # the link watcher's round
LOOP_LATE_S = 0.25  # the link watcher woke this late: our process was starved, judge later
# A mode change this long (vehicle time, at least MODE_OURS_FLOOR_WALL_S) after a mode
# command of ours is ours; any other is someone else's (another ground station, its
# pilot, or the autopilot itself).
MODE_OURS_S = 5.0
MODE_OURS_FLOOR_WALL_S = 2.0
MODE_NOTES = 5  # per vehicle; further changes are events and counted, not notes
# Positions: 5 a vehicle-second, at most POSITION_WALL_HZ a wall second per vehicle in the
# search.  Every one is decoded and logged; at 200x four vehicles at 5 Hz are 4000 a wall
# second, about half of what fly reads, and each mission upload's replies queue behind them.
POSITION_HZ = 5.0
POSITION_WALL_HZ = 250.0

# Why a search ended (FlyResult.end_reason); the exit status follows from it (fly/cli.py).
COMPLETED, INTERRUPTED, ALL_LOST = "completed", "interrupted", "all vehicles lost"
INTERNAL_ERROR = "internal error"  # a task fly needs for the whole flight failed (a bug)

__all__ = ["FlyError", "FlyOptions", "FlyResult", "Runner", "StepRecord"]


@dataclass
class FlyOptions:
    scenario: Scenario
    endpoints: list[Endpoint]
    seed: int = 0
    policy: str = "horizon"
    radio: str = "mesh"
    dispatch: str = "mission"
    signing_key: bytes | None = None
    require_signed: bool = False  # drop unsigned or wrongly signed vehicle messages
    link_timeout_s: float = 3.0  # vehicle time
    lost_wait_s: float = 120.0  # vehicle time: all lost, wait this long for one to come back
    connect_timeout_s: float = 15.0
    prepare_timeout_s: float = 120.0
    steps: int | None = None
    on_exit: str = "loiter"
    lookahead: str = "straight"  # waypoints after the decided cell: "straight" or "plan"
    area_margin_m: float = 200.0  # no waypoint sent farther than this outside the area


@dataclass
class StepRecord:
    k: int
    alive: np.ndarray  # (N,) bool: took part in step k
    cells: np.ndarray  # (N, 2) the agents' step-k cells
    headings: np.ndarray  # (N,)
    exchanges: int
    range_m: float
    wall_s: float


@dataclass
class FlyResult:
    """A flight: the swarm engine's record (the same as simulate's), the flight's own steps
    and counters; :meth:`run_result` is the report's form of it."""

    scenario: Scenario
    options: FlyOptions
    records: list[StepRecord] = field(default_factory=list)
    record: RunRecord | None = None  # the engine's, from the search's start
    decisions: list[tuple[int, int, int]] = field(default_factory=list)  # (k, vehicle, u)
    cell_mismatch: int = 0  # frames whose cell was not the agent's planned cell
    missed_frames: int = 0
    events: list[dict[str, object]] = field(default_factory=list)
    wall_s: float = 0.0
    mission_s: float = 0.0
    speed_factor: float = 0.0
    interrupted: bool = False
    end_reason: str = ""  # COMPLETED, INTERRUPTED, ALL_LOST, INTERNAL_ERROR ("" before)
    notes: list[str] = field(default_factory=list)

    @property
    def observations(self) -> np.ndarray | None:
        return None if self.record is None else self.record.observations

    @property
    def captures(self) -> dict[int, Capture]:
        return {} if self.record is None else self.record.captures

    @property
    def coverage(self) -> list[float]:
        return [] if self.record is None else self.record.coverage

    @property
    def modes(self) -> dict[str, int]:
        return {} if self.record is None else self.record.modes

    def run_result(self, scenario: Scenario) -> RunResult:
        """The flight as the report's RunResult (no true targets: fly knows none)."""
        sc = scenario
        record = self.record or RunRecord.empty(sc.area.width, sc.area.height,
                                                len(sc.vehicles))
        return RunResult.of(record, sc, self.options.seed, self.options.policy,
                            wall_s=self.wall_s)


class Runner:
    """Flies one scenario with one craft per endpoint; see the module docstring."""

    def __init__(self, options: FlyOptions, log: FlightLog | None = None,
                 on_update: Callable[[Runner], None] | None = None,
                 say: Callable[[str], None] | None = None) -> None:
        sc = options.scenario
        if len(options.endpoints) != len(sc.vehicles):
            raise UsageError(f"--vehicles gives {len(options.endpoints)} connection(s) but "
                             f"{sc.source} has {len(sc.vehicles)} vehicles")
        self.opt = options
        self.scenario = sc
        self.geo = GridGeo.from_area(sc.area)
        self.log = log or FlightLog(None)
        self.on_update = on_update
        self.say = say or (lambda _m: None)
        self.steps = sc.steps if options.steps is None else int(options.steps)
        # Map sharing: the exchange strategy registered under --radio's name.
        self.exchange: Exchange = EXCHANGES[options.radio](
            cell_m=sc.area.cell_m, n=len(sc.vehicles), shape=(sc.area.width, sc.area.height),
            step_s=sc.step_s, speed=lambda: self.speed_factor)
        self.engine: SwarmEngine | None = None  # made when the search starts
        self.crafts: list[Craft] = []
        self.result = FlyResult(sc, options)
        self.k = -1
        self.mission_t0: float | None = None  # swarm time of frame 0
        self.swarm = SwarmClock.of(len(sc.vehicles))  # one clock for the whole swarm
        self.loss = LossRule.of(options.link_timeout_s, len(sc.vehicles))  # who is lost
        self._wall0 = time.monotonic()
        self._tasks: list[asyncio.Task[None]] = []
        self.internal_error: str | None = None  # a background task failed (_background)
        self._stop = asyncio.Event()
        self._speed_ref: tuple[float, float] | None = None  # (wall, vehicle) at first fix
        self.launched = False  # armed and sent off by us: on exit, told to loiter/return
        self.aborted = False
        self._last_step: tuple[float, float] | None = None  # (wall, mission_s) of the last step
        # What the step record of flight.jsonl carries (mavsearch/fly/replay.py reads it).
        self._observed: list[list[int]] = []
        self._captured_now: set[int] = set()
        self._mismatch_before = self._missed_before = 0
        self._relaunching: dict[int, asyncio.Task[None]] = {}
        self._dispatcher: Dispatcher | None = None
        self._serving: dict[int, asyncio.Task[None]] = {}  # per craft: its dispatcher task

    # ------------------------------------------------------------------ helpers

    def note(self, text: str) -> None:
        self.result.notes.append(text)
        self.log.write("note", text=text, report=True)  # report: in the summary's notes
        self.say(text)

    def event(self, kind: str, craft: Craft, **fields: object) -> None:
        rec = {"event": kind, "vehicle": craft.number, "step": self.k, **fields}
        self.result.events.append(rec)
        self.log.write("link", **rec, report=True)  # report: in the summary's link_events

    @property
    def radio_mode(self) -> str:
        """What map sharing is flown: "mesh" (the vehicles' radios) or "local"."""
        return self.exchange.name

    @property
    def speed_factor(self) -> float:
        """Vehicle time per wall second, as seen on the first live link."""
        return self.result.speed_factor or 1.0

    def vehicle_now(self, craft: Craft) -> float:
        link = craft.link
        since = time.monotonic() - link._vehicle_time_wall
        return link.vehicle_time_s + since * self.speed_factor

    def swarm_now(self, craft: Craft) -> float:
        """Now on the swarm clock (vehicle 1's), read through ``craft``'s own clock."""
        return self.swarm.to_swarm(craft.index, self.vehicle_now(craft), time.monotonic())

    def to_craft_time(self, craft: Craft, swarm_t: float) -> float:
        return self.swarm.to_vehicle(craft.index, swarm_t, time.monotonic())

    def _listener(self, craft: Craft) -> Callable[[object], None]:
        """What the runner reads of each message on a craft's link, in one listener (at
        200x some 4000 messages a wall second pass it): a position goes to flight.jsonl,
        to the swarm clock and to the loss rule's gaps; mission progress to flight.jsonl.

        The gaps are those in a searching vehicle's positions, for the loss rule to
        judge on its return (:meth:`LossRule.gap`): every link silent at once, no other
        vehicle's clock says time went by, and below ALL_SILENT_WALL_S nothing else does.
        """
        prev: list[tuple[float, float]] = []  # (vehicle time, wall time) of the last position

        def feed(msg: Any) -> None:
            mtype = msg.get_type()
            if mtype == "GLOBAL_POSITION_INT":
                t, wall = msg.time_boot_ms / 1000.0, time.monotonic()
                if self.k >= 0:
                    gx, gy = self.geo.latlon_to_grid(msg.lat / 1e7, msg.lon / 1e7)
                    self.log.write("telemetry", vehicle=craft.number, vehicle_s=t,
                                   grid=[round(gx, 3), round(gy, 3)], hdg=msg.hdg / 100)
                self.swarm.feed(craft.index, wall, t)
                last = prev[0] if prev else None
                if last is not None and last[0] - REBOOT_BACKWARDS_S <= t <= last[0]:
                    return  # reordered or repeated: the newest stays the reference
                prev[:] = [(t, wall)]
                if last is None or t < last[0] or craft.status != SEARCHING or \
                        craft.mission_t0_s is None:
                    return
                self.loss.gap(craft, last, (t, wall))
            elif mtype in ("MISSION_ITEM_REACHED", "MISSION_CURRENT") and self.k >= 0:
                self.log.write(mtype.lower(), vehicle=craft.number, seq=msg.seq)
        return feed

    def vehicle_timeout(self, vehicle_s: float, floor_wall_s: float = LINK_FLOOR_WALL_S) -> float:
        """Wall seconds standing for ``vehicle_s`` of vehicle time, at least the floor."""
        return max(vehicle_s / self.speed_factor, floor_wall_s)

    def mission_now(self) -> float:
        """The swarm clock: mission time now, read off a searching vehicle's own clock,
        else run on from the last step at the measured speed (nobody to read it from)."""
        for c in self.crafts:
            if c.status == SEARCHING and c.mission_t0_s is not None:
                return self.vehicle_now(c) - c.mission_t0_s
        if self._last_step is None:
            return 0.0
        wall, mission_s = self._last_step
        return mission_s + (time.monotonic() - wall) * self.speed_factor

    def stop(self) -> None:
        self._stop.set()

    def abort(self) -> None:
        """End at once: no exit action (the caller cancels the run)."""
        self.aborted = True
        self._stop.set()

    # ------------------------------------------------------------------ run

    async def run(self) -> FlyResult:
        try:
            # stop() (Ctrl-C) ends connecting and launching at once; the search
            # itself checks it between steps.
            if await self._unless_stopped(self._connect()) and \
                    await self._unless_stopped(self._prepare()):
                await self._search()
        except asyncio.CancelledError:
            self.result.interrupted = True
        finally:
            await self._finish()
        return self.result

    def _background(self, work: Coroutine[Any, Any, None], what: str) -> asyncio.Task[None]:
        """A task that runs for the whole flight; should it fail, the flight must not go
        on without it (a dead link watcher would lose no vehicle ever again): it stops as
        on a stop signal (vehicles told to loiter or return, report written), and the
        search ends as INTERNAL_ERROR (its own exit status, fly/cli.py)."""
        task = asyncio.create_task(work)

        def ended(t: asyncio.Task[None]) -> None:
            if t.cancelled() or t.exception() is None:
                return
            self.internal_error = f"{what} failed: {t.exception()!r}"
            self.result.end_reason = INTERNAL_ERROR  # before the search's own reason
            self.note(f"internal error: {self.internal_error}; stopping")
            self._stop.set()

        task.add_done_callback(ended)
        return task

    async def _unless_stopped(self, work: Coroutine[Any, Any, None]) -> bool:
        """Run ``work`` unless stop() comes first (then cancel it): True if it ran."""
        task = asyncio.ensure_future(work)
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({task, stop}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:  # a second Ctrl-C: nothing of it may run on
            task.cancel()
            raise
        finally:
            stop.cancel()
        if task.done():
            task.result()  # its exception, if any
            return True
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        self.result.interrupted = True
        return False

    async def _connect(self) -> None:
        sc = self.scenario
        hub = LinkHub(self.opt.signing_key)  # entries on one connection share its socket
        agents = make_agents(sc, self.opt.policy, self.opt.seed)
        warm_decisions(agents)  # before any vehicle flies for us (a fast clock)
        for i, ep in enumerate(self.opt.endpoints):
            link = VehicleLink(ep, signing_key=self.opt.signing_key,
                               require_signed=self.opt.require_signed)
            craft = Craft(i, link, agents[i], step_s=sc.step_s)
            craft.on_radio = self.exchange.join(i, link)
            craft.on_mode = self._mode_changed
            craft.attach()
            link.listeners.append(self._listener(craft))
            self.crafts.append(craft)
            link.open(hub)
        self._tasks.append(self._background(self._gcs_heartbeat(), "the ground-station heartbeat"))
        t = self.opt.connect_timeout_s
        ok = await asyncio.gather(*(c.link.wait_heartbeat(t) for c in self.crafts))
        missing = [c.link for c, good in zip(self.crafts, ok, strict=True) if not good]
        mismatch = [p for c in self.crafts if (p := c.link.signing_problem)]
        if mismatch:  # its commands would go unanswered: say why now
            raise UsageError("; ".join(mismatch))
        if missing:
            down = [f"{lk.url} ({lk.problem})" for lk in missing if lk.problem]
            if down:
                raise UsageError(f"cannot connect to {', '.join(down)} within {t:g} s")
            raise UsageError(f"no heartbeat from {', '.join(lk.url for lk in missing)} within "
                             f"{t:g} s (is the vehicle running and sending to that address?)")
        self.log.write("begin", vehicles=len(self.crafts))  # a flight starts here in the log
        for c in self.crafts:
            hb = c.link.heartbeat
            assert hb is not None  # wait_heartbeat said so
            c.dialect = dialect_for(hb.autopilot, hb.type)
            c.mode = c.dialect.mode_name(hb.base_mode, hb.custom_mode)
            self.log.write("link", event="connected", vehicle=c.number, url=c.link.url,
                           sysid=c.link.sysid, autopilot=c.dialect.name,
                           mav_autopilot=hb.autopilot, mav_type=hb.type)
        check_distinct_systems([c.link for c in self.crafts])
        await asyncio.gather(*(self._ask_position(c) for c in self.crafts))
        got = await asyncio.gather(*(self._wait_event(c.got_position, t) for c in self.crafts))
        missing = [c.link.url for c, good in zip(self.crafts, got, strict=True) if not good]
        if missing:
            raise UsageError(f"no position (GLOBAL_POSITION_INT) from {', '.join(missing)} "
                             f"within {t:g} s")
        await asyncio.gather(*(await_fix(c, self.opt.connect_timeout_s) for c in self.crafts))
        self._measure_speed_start()
        self._check_start_positions()
        await asyncio.gather(*(recovery.establish(c) for c in self.crafts))

    async def _gcs_heartbeat(self) -> None:
        """GCS HEARTBEAT to every vehicle at 1 Hz of vehicle time, as QGC and MAVSDK
        send in real time: an autopilot that hears no ground station for
        COM_DL_LOSS_T of its own time declares data-link loss, and at 100x one
        heartbeat a wall second would be a gap of 100 s to it."""
        while True:
            for c in self.crafts:
                if c.link.sysid is not None:
                    c.link.send(c.link.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                        mavlink.MAV_STATE_ACTIVE))
            self._update_speed()  # takeoff comes before the first step
            await asyncio.sleep(max(1.0 / self.speed_factor, 0.02))

    async def _ask_position(self, craft: Craft) -> None:
        commands.stop_streams(craft.link, craft.dialect.unread_streams)
        # Third-party autopilots may not stream positions by default; 5 Hz of vehicle time.
        how = await commands.ask_stream(
            craft.link, craft.expectations, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, POSITION_HZ,
            data_stream=mavlink.MAV_DATA_STREAM_POSITION,
            stream_params=craft.dialect.stream_params, arrived=craft.got_position)
        self.log.write("link", event="position stream", vehicle=craft.number, asked=how)

    @staticmethod
    async def _wait_event(ev: asyncio.Event, timeout: float) -> bool:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ev.wait(), timeout)
        return ev.is_set()

    def _measure_speed_start(self, idx: int = 0) -> None:
        c = self.crafts[idx]
        self._speed_ref = (time.monotonic(), c.link.vehicle_time_s, idx, c.boots)

    def _update_speed(self) -> None:
        """Vehicle time per wall second on one reference vehicle's clock; a reference
        lost or rebooted is replaced (the last measurement stands meanwhile)."""
        if self._speed_ref is None:
            return
        wall0, veh0, idx, boots = self._speed_ref
        ref = self.crafts[idx]
        if ref.status in (LOST, FAILED, RELAUNCHING) or ref.boots != boots:
            live = [c.index for c in self.crafts if c.status == SEARCHING]
            if live:
                self._measure_speed_start(live[0])
            return
        dt = time.monotonic() - wall0
        if dt > 0.5:
            dv = ref.link.vehicle_time_s - veh0
            if dv > 0:
                self.result.speed_factor = dv / dt

    def _check_start_positions(self) -> None:
        sc = self.scenario
        area = sc.area
        diag = math.hypot(area.width, area.height) * area.cell_m
        first = self.crafts[0]
        assert first.position is not None
        sx, sy = sc.vehicles[0].start
        lat, lon = self.geo.cell_center_latlon(sx, sy)
        far = distance_m(lat, lon, first.position.lat, first.position.lon)
        if far > REANCHOR_FACTOR * diag and near_null(first.position.lat, first.position.lon):
            raise FlyError(f"vehicle 1 ({first.link.url}) reports {first.position.lat:.6f}, "
                           f"{first.position.lon:.6f}, near 0, 0: not a fix to carry the grid to")
        if far > REANCHOR_FACTOR * diag:
            # A vehicle somewhere else entirely (a SITL at its own default home):
            # carry the grid to it rather than fly tens of kilometres.
            new_area = area_anchored_at(area, (sx, sy), first.position.lat, first.position.lon)
            o_lat, o_lon = new_area.origin_lat, new_area.origin_lon
            self.scenario = replace(sc, area=new_area)
            self.geo = GridGeo.from_area(new_area)
            self.note(f"vehicle 1 is {far / 1000:.1f} km from its start cell {list((sx, sy))}: "
                      f"re-anchored the grid origin to {o_lat:.6f}, {o_lon:.6f}")
        for c in self.crafts:
            assert c.position is not None
            cx, cy = self.geo.latlon_to_cell(c.position.lat, c.position.lon)
            start = sc.vehicles[c.index].start
            if (cx, cy) != tuple(start):
                self.note(f"vehicle {c.number} ({c.link.url}) is at cell {[cx, cy]}, not its start "
                          f"cell {list(start)}: it will fly there before the search")

    # ------------------------------------------------------------------ prepare

    async def _prepare(self) -> None:
        sc, timeout = self.scenario, self.opt.prepare_timeout_s
        self.launched = True  # from here on the vehicles fly for us
        await asyncio.gather(*(launch(c, sc.vehicles[c.index], sc.area.cell_m, self.geo,
                                      self.log, timeout, self.say) for c in self.crafts))
        self.note("all vehicles at their holding points: timed run-in to the start cells")
        await run_in(self.crafts, sc, self.geo, self.swarm_now, self.log, timeout)
        await self._start_cameras()

    async def _search_position_rate(self) -> None:
        """Fewer positions in vehicle time where 5 Hz would exceed POSITION_WALL_HZ on a
        vehicle's clock (its link's measured rate); asked once, answered or not: a
        vehicle that keeps 5 Hz only costs more."""
        rates = {c.index: min(POSITION_HZ, POSITION_WALL_HZ / max(c.link.rate, 1e-6))
                 for c in self.crafts}
        fast = [c for c in self.crafts if rates[c.index] < POSITION_HZ]
        results = await asyncio.gather(
            *(commands.send_command(c.link, c.expectations, commands.message_interval(
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, rates[c.index]),
                retries=1, check=False) for c in fast), return_exceptions=True)
        for c, res in zip(fast, results, strict=True):
            self.log.write("link", event="position stream", vehicle=c.number,
                           hz=round(rates[c.index], 3),
                           accepted=res == mavlink.MAV_RESULT_ACCEPTED)

    async def _start_cameras(self) -> None:
        """All cameras at once, at the end of the run-in (frame 0 = step 0)."""
        step_s = self.scenario.step_s
        await self._search_position_rate()
        for c in self.crafts:  # frames stamped before this are not of our search
            c.camera_since_s = c.link.vehicle_time_s  # its clock when last heard: <= now
            c.mission_t0_s = None
        # Retried in vehicle time; a lost ACK followed by frames is a started camera.
        results = await asyncio.gather(*(recovery.start_camera(c, step_s) for c in self.crafts),
                                       return_exceptions=True)
        self.loss.start(self.crafts, self.swarm, time.monotonic())  # news counts from here
        # fly takes frames only over MAVLink: a vehicle without our camera (a
        # third-party autopilot) gets it as a payload (sim-autopilot --attach).
        refused = [c for c, res in zip(self.crafts, results, strict=True)
                   if isinstance(res, BaseException) or res != mavlink.MAV_RESULT_ACCEPTED]
        if refused:
            raise FlyError(
                f"no camera on {', '.join(f'vehicle {c.number} ({c.link.url})' for c in refused)}: "
                "MAV_CMD_IMAGE_START_CAPTURE refused or unanswered; fly needs camera frames "
                "over MAVLink (attach our camera: sim-autopilot SCENARIO --attach URL)")
        for c in self.crafts:
            c.status = SEARCHING

    # ------------------------------------------------------------------ the search

    async def _search(self) -> None:
        sc = self.scenario
        self.engine = SwarmEngine(sc, [c.agent for c in self.crafts], self.exchange)
        self.result.record = self.engine.record
        self._log_run()
        if self.exchange.note:  # what flying it means, said by the exchange itself
            self.note(self.exchange.note)
        dispatcher = Dispatcher(sc, self.geo, self.log, self.opt.dispatch, self.opt.lookahead,
                                self.opt.area_margin_m)
        self._dispatcher = dispatcher
        for c in self.crafts:
            self.resume_dispatch(c)
        self._tasks.append(self._background(self._watch_links(), "the link watcher"))
        k = 0
        while k < self.steps:
            if self._stop.is_set():
                self.result.interrupted = True
                break
            if not any(c.status == SEARCHING or k in c.frames for c in self.crafts):
                if not await self._wait_for_a_vehicle():
                    break
                continue  # the steps nobody flew meanwhile come out as rows with alive 0
            self.k = k
            self._mismatch_before, self._missed_before = (self.result.cell_mismatch,
                                                         self.result.missed_frames)
            frames = await self._gather_frames(k)
            if self._stop.is_set():  # stopped while gathering: step k is not flown
                self.result.interrupted = True
                break
            t_s = k * sc.step_s
            self._last_step = (time.monotonic(), t_s)
            for c in self.crafts:
                f = frames.get(c.index)
                if f is None:
                    continue
                frame_s = f.time_boot_ms / 1000.0
                if c.status == LOST and c.armed and frame_s > c.lost_vehicle_s and \
                        self._in_time(c):
                    self._resync(c)  # a frame newer than the loss, in time: it is back
                elif c.status == SEARCHING and \
                        (verdict := self.loss.on_return(c, frame_s, sc.step_s)) is not None:
                    self._lose(c, verdict)  # lost while every link was silent, and back
                    self._resync(c, heard_s=verdict.back_s)
            # Who flew step k is who sent frame k: a vehicle given up on since (fly ran
            # behind the vehicles' clock) still flew the steps whose frames are in.  So
            # did a searching vehicle, armed, whose frame k is late or lost but which is
            # heard now (within the half step of wall time that ends the wait for
            # frames) and is still within step k on its clock: it decides without an
            # observation, and its plan stays in step with the vehicle.  A silent one
            # may be dead, and steps caught up after a silence were flown by nobody.
            alive = np.array([c.status in (SEARCHING, LOST) and (
                c.index in frames or self._flying_step(c, k)) for c in self.crafts])
            engine = self.engine
            # 1. Observe: each live craft's frame k (its footprint, its detections).
            self._observed = []
            readings = {}
            reported = engine.cells()  # the cells the vehicles reported (frames), else the plan
            for i, f in frames.items():
                reported[i] = (f.x, f.y)
                if alive[i] and (got := self._reading(self.crafts[i], f, k)) is not None:
                    readings[i] = got
            engine.observe(k, alive, readings)
            # 2. Share, fuse: through the exchange (the mesh waits, bounded, for snapshots).
            engine.share(k, reported)
            await self.exchange.settle(k)
            # 3. Decide, 4. move (dispatch runs in the background).
            out = engine.conclude(k)
            self._captured_now = {cap.target for cap in out.captures}
            self.log.write("exchange", step=k, mode=self.exchange.name, fusions=out.exchanges,
                           **self.exchange.step_log(engine.snaps, out.exchanges))
            for i, dec in out.decisions.items():
                c, heard = self.crafts[i], out.heard[i]
                c.last_decision = dec
                c.neighbours = len(heard)
                self.result.decisions.append((k, c.number, dec.u))
                self.log.write("decision", vehicle=c.number, step=k, mission_s=t_s, u=dec.u,
                               cell=[dec.next_state.x, dec.next_state.y], mode=dec.mode,
                               fallback=dec.fallback, evasive=dec.evasive,
                               neighbours=[j for j, _ in heard], sequence=list(dec.sequence))
                # The mission's start on this craft's own clock: measured from its frames,
                # else the swarm's start read through its clock.
                t0 = c.mission_t0_s
                if t0 is None and self.mission_t0 is not None:
                    t0 = self.to_craft_time(c, self.mission_t0)
                dispatcher.plan(c, k, dec, t0)
            row = engine.record.tracks[-1]
            cells, headings, exchanges, r = row[:, :2], row[:, 2], out.exchanges, out.range_m
            self.result.records.append(StepRecord(k, alive, cells, headings, exchanges, r,
                                                  time.monotonic() - self._wall0))
            self.result.mission_s = t_s
            self._update_speed()
            self._log_telemetry(k)
            self._log_step(self.result.records[-1])
            if self.on_update is not None:
                self.on_update(self)
            k += 1
        # Steps at the end that nobody flew (all lost) are not part of the search.
        while self.result.records and not self.result.records[-1].alive.any():
            self.result.records.pop()
            self.engine.record.drop_last()
            if not self.result.interrupted and not any(c.status == SEARCHING
                                                       for c in self.crafts):
                self.result.end_reason = ALL_LOST
        recs = self.result.records
        self.result.mission_s = recs[-1].k * sc.step_s if recs else 0.0
        self.k = len(recs)
        if not self.result.end_reason:
            self.result.end_reason = INTERRUPTED if self.result.interrupted else COMPLETED

    async def _wait_for_a_vehicle(self) -> bool:
        """No vehicle is searching: wait (``lost_wait_s``, and while a relaunch is under
        way) for one to come back; False when the search ends here."""
        limit = self.vehicle_timeout(self.opt.lost_wait_s, LOST_WAIT_FLOOR_WALL_S)
        self.note(f"no vehicle is searching: waiting up to {limit:.0f} s for one to come back")
        deadline = time.monotonic() + limit
        while not self._stop.is_set():
            if any(c.status == SEARCHING for c in self.crafts):
                return True
            relaunching = any(c.status == RELAUNCHING for c in self.crafts)
            if time.monotonic() > deadline and not relaunching:
                self.result.end_reason = ALL_LOST
                self.note(f"all vehicles lost: none came back within {limit:.0f} s; "
                          "the search ends here")
                return False
            await asyncio.sleep(0.05)
        self.result.interrupted = True
        return False

    async def _gather_frames(self, k: int) -> dict[int, CameraFrame]:
        """Wait until every searching craft has frame k, bounded.

        A craft is waited for until its own clock (the ``time_boot_ms`` of what
        it sent after) is half a step past step k: its frame k, sent before on
        the same link, is then lost, however late we read it (so a starved
        ground station decides as an idle one).  A craft that says nothing at
        all is waited for until a vehicle whose frame k is in has flown on half a
        step on its own clock and the craft has been silent that long in wall
        time (scaled by the speed factor): a silent vehicle must not stall the
        survivors, whose rolling missions hold only a few steps of waypoints, but
        a machine that stalls every vehicle at once (their clocks stand still)
        costs no step.  The overall bound, two steps of wall time, holds once a
        vehicle's clock is two steps past k (else after :data:`ALL_SILENT_WALL_S`).
        """
        step_s = self.scenario.step_s
        step_wall = step_s / self.speed_factor
        start = time.monotonic()
        overall = start + max(2.0 * step_wall, self.vehicle_timeout(self.opt.link_timeout_s))
        first_in: float | None = None

        def past_k(c: Craft, steps: float = 0.5) -> bool:
            t0 = c.mission_t0_s
            return t0 is not None and c.link.vehicle_time_s - t0 > (k + steps) * step_s

        while True:
            searching = [c for c in self.crafts if c.status == SEARCHING]
            waiting = [c for c in searching if k not in c.frames
                       and max(c.frames, default=-1) < k and not past_k(c)]
            now = time.monotonic()
            # The first frame k in (not a vehicle whose frames are already past k).
            if first_in is None and any(k in c.frames for c in searching):
                first_in = now
            # Vehicle time went by: a vehicle whose frame k is in is half a step past it.
            flew_on = any(past_k(c) for c in searching if k in c.frames)
            silent = first_in is not None and flew_on and all(
                c.link.silent_for() > SILENT_STEPS * step_wall for c in waiting)
            stalled = now > overall and (any(past_k(c, 2.0) for c in searching)
                                         or now > start + ALL_SILENT_WALL_S)
            if not waiting or stalled or self._stop.is_set() or silent:
                break
            if k >= NO_CAMERA_STEPS and self.mission_t0 is not None:
                for c in waiting:
                    if not c.camera_frames and not c.no_frames_noted:
                        c.no_frames_noted = True  # its frames are missed steps, counted
                        self.note(f"vehicle {c.number} ({c.link.url}): its camera accepted the "
                                  f"start but sent no frame in {k} steps")
            ev = [asyncio.create_task(c.new_frame.wait()) for c in waiting]
            await asyncio.wait(ev, timeout=min(0.05, step_wall / 4))
            for t in ev:
                t.cancel()
            for c in waiting:
                c.new_frame.clear()
        got = {}
        for c in self.crafts:
            if k in c.frames:
                got[c.index] = c.frames[k]
                if self.mission_t0 is None:
                    own = c.frames[k].time_boot_ms / 1000.0 - k * self.scenario.step_s
                    self.mission_t0 = self.swarm.to_swarm(c.index, own, time.monotonic())
            elif c.status == SEARCHING:
                self.result.missed_frames += 1
        return got

    def _flying_step(self, c: Craft, k: int) -> bool:
        """A searching, armed vehicle heard within half a step of wall time whose clock
        is not yet past step k: it flies step k, whether or not its frame came."""
        step_s = self.scenario.step_s
        t0 = c.mission_t0_s
        if c.status != SEARCHING or not c.armed or t0 is None:
            return False
        if c.link.silent_for() >= SILENT_STEPS * step_s / self.speed_factor:
            return False
        return c.link.vehicle_time_s - t0 <= (k + 1) * step_s

    def _reading(self, c: Craft, frame: CameraFrame, k: int) -> Reading | None:
        """Frame k as its agent's reading: the footprint at the frame's cell, detections
        positive, the rest negative; None for a frame outside the grid (nothing to learn)."""
        sc = self.scenario
        area = sc.area
        planned = (c.agent.state.x, c.agent.state.y)
        x, y = frame.x, frame.y
        if (x, y) != planned:
            # The vehicle was not over the planned cell at the step time: observe what it
            # saw (the truth), keep planning from the plan; counted for the fidelity figures.
            self.result.cell_mismatch += 1
            self.log.write("mismatch", vehicle=c.number, step=k, planned=list(planned),
                           seen=[x, y])
        if not (0 <= x < area.width and 0 <= y < area.height):
            return None
        fp = footprint_cells(x, y, sc.sensor.footprint_radius, area.width, area.height)
        hits = {(d.x, d.y) for d in frame.detections}
        detected = np.array([(int(a), int(b)) in hits for a, b in fp], dtype=bool)
        self._observed.append([c.number, x, y])
        return Reading(fp, detected, tuple((d.target_id, d.x, d.y) for d in frame.detections
                                           if d.target_id >= 0))

    # ------------------------------------------------------------------ links

    async def _watch_links(self) -> None:
        """The loss rule as it happens (:mod:`mavsearch.fly.loss`); heard again in time:
        rejoined if armed and on the same boot, else relaunched."""
        last = time.monotonic()
        while True:
            await asyncio.sleep(WATCH_PERIOD_S)
            now = time.monotonic()
            # Woken late, our own process was starved: the sockets hold messages not
            # yet read, so silence says nothing about the links this round.
            starved = now - last > LOOP_LATE_S
            if starved:  # the time we were not watching is nobody's time behind
                self.loss.unwatched(self.crafts, now - last - WATCH_PERIOD_S)
            last = now
            timeout = self.vehicle_timeout(self.opt.link_timeout_s)
            for c in self.crafts:
                if c.status in (RELAUNCHING, FAILED, DONE):
                    continue
                heard_since_lost = (c.link.last_heard or 0.0) > c.lost_wall
                if c.boots > c.boots_handled or (
                        c.status == LOST and heard_since_lost and not c.armed) or (
                        c.status == SEARCHING and not c.armed and c.link.silent_for() < timeout):
                    # A reboot (its boot clock went backwards) or a vehicle that stopped
                    # flying: relaunch it, never let it "search" from the ground.
                    c.boots_handled = c.boots
                    if c.status == SEARCHING:
                        c.lost_since_step = self.k
                    self._relaunching[c.index] = asyncio.create_task(recovery.relaunch(self, c))
                    continue
                if starved:
                    continue
                in_time, verdict = self.loss.judge(c, self.crafts, now, timeout,
                                                   self.speed_factor, self.k)
                if verdict is not None:
                    self._lose(c, verdict)
                elif in_time and c.status == LOST and heard_since_lost and \
                        c.link.vehicle_time_s > c.lost_vehicle_s:
                    self._resync(c)  # newer than anything before we gave it up: back

    def _in_time(self, c: Craft) -> bool:
        timeout = self.vehicle_timeout(self.opt.link_timeout_s)
        return self.loss.in_time(c, self.crafts, timeout, self.speed_factor)

    def _lose(self, c: Craft, v: Verdict) -> None:
        """Lost by the loss rule (:class:`~mavsearch.fly.loss.Verdict`): said in a link
        event and, for a vehicle heard but late, a note."""
        c.status = LOST
        c.lost_count += 1
        c.lost_since_step = v.since_step
        c.lost_wall = time.monotonic()
        c.lost_vehicle_s = v.last_s
        self.event("lost", c, reason=v.reason, found=v.found,
                   behind_vehicle_s=round(v.behind_s, 1), mission_s=self._mission_s(c, v.last_s),
                   **v.facts)
        if v.reason == LATE:
            self.note(f"vehicle {c.number} ({c.link.url}) is heard, but {v.behind_s:.1f} s of "
                      "vehicle time behind the swarm (its clock or its link is late): "
                      "treated as lost")

    def pause_dispatch(self, c: Craft) -> None:
        """No more plans to this craft, and the upload in flight abandoned (a relaunch
        uploads its own missions)."""
        task = self._serving.pop(c.index, None)
        if task is not None:
            task.cancel()
        c.pending_plan = None
        c.plan_ready.clear()

    def resume_dispatch(self, c: Craft) -> None:
        if self._dispatcher is not None and c.index not in self._serving:
            self._serving[c.index] = asyncio.create_task(self._dispatcher.serve(c))

    def rejoin(self, c: Craft, first_step: int) -> None:
        """A relaunched craft searches again from the step of its first frame.  Its clock
        restarted with its reboot: its news is taken to be in time now, with the swarm's."""
        self.loss.rebase(c, self.crafts, self.mission_now())
        self._resync(c, event=False)
        self.resume_dispatch(c)

    def _resync(self, c: Craft, event: bool = True, heard_s: float | None = None) -> None:
        """Searching again, re-anchored on its reported cell; ``heard_s``: its clock when
        it was first heard again (default: its last message)."""
        c.status = SEARCHING
        self.loss.back(c, time.monotonic())
        c.rejoined_count += 1
        pos = c.position
        if pos is not None:
            x, y = self.geo.latlon_to_cell(pos.lat, pos.lon)
            area = self.scenario.area
            if 0 <= x < area.width and 0 <= y < area.height and math.isfinite(pos.heading_deg):
                c.agent.state = UavState(x, y, heading_index(pos.heading_deg))
        # Frames from before the loss are stale; the next frame re-enters the step loop.
        c.frames = {n: f for n, f in c.frames.items() if n > self.k}
        if event:
            self.event("rejoined", c, cell=[c.agent.state.x, c.agent.state.y],
                       mission_s=self._mission_s(c, c.link.vehicle_time_s
                                                 if heard_s is None else heard_s))

    @staticmethod
    def _mission_s(c: Craft, vehicle_s: float) -> float | None:
        """Its vehicle time ``vehicle_s`` as mission time (None before its camera started)."""
        return None if c.mission_t0_s is None else round(vehicle_s - c.mission_t0_s, 2)

    def _log_run(self) -> None:
        """The search's inputs, enough to rebuild its report from flight.jsonl alone."""
        sc, o = self.scenario, self.opt
        try:
            toml = Path(sc.source).read_text(encoding="utf-8")
        except OSError:
            toml = None
        self.log.write("run", scenario_file=sc.source, scenario_toml=toml,
                       origin=[sc.area.origin_lat, sc.area.origin_lon], seed=o.seed,
                       policy=o.policy, radio=self.radio_mode, dispatch=o.dispatch,
                       steps=self.steps, link_timeout_s=o.link_timeout_s,
                       lost_wait_s=o.lost_wait_s,
                       vehicles=[{"vehicle": c.number, "url": c.link.url, "sysid": c.link.sysid,
                                  "autopilot": c.dialect.name} for c in self.crafts])
        self.log.flush()

    def _log_step(self, rec: StepRecord) -> None:
        """One step as the report needs it; flushed with the step."""
        res = self.result
        fresh = rec.alive.any()
        caps = [res.captures[t] for t in sorted(self._captured_now)] if fresh else []
        self.log.write(
            "step", step=rec.k, mission_s=rec.k * self.scenario.step_s,
            alive=[bool(a) for a in rec.alive], cells=rec.cells.tolist(),
            headings=rec.headings.tolist(), exchanges=rec.exchanges, range_m=rec.range_m,
            coverage=res.coverage[-1] if res.coverage else 0.0,
            observed=self._observed if fresh else [],
            captures=[[c.target, c.target_class, c.vehicle, c.x, c.y] for c in caps],
            mismatch=res.cell_mismatch - self._mismatch_before if fresh else 0,
            missed=res.missed_frames - self._missed_before if fresh else 0,
            status=[c.status for c in self.crafts],
            speed_factor=round(res.speed_factor, 3), step_wall_s=round(rec.wall_s, 3),
            # How late (mission time) the step was decided: a starved ground station
            # shows here, not as a different search.
            lag_s=round(self.mission_now() - rec.k * self.scenario.step_s, 3) if fresh else None,
            # The camera's reports of the step, for the replay: [vehicle, x, y, false alarm].
            detections=[[c.number, d.x, d.y, d.target_id < 0] for c in self.crafts
                        if rec.alive[c.index] and rec.k in c.frames
                        for d in c.frames[rec.k].detections])
        searching = [c.agent for c in self.crafts if c.status == SEARCHING]
        if searching and rec.k % map_every(self.steps) == 0:  # the replay's heat-map
            self.log.write("maps", step=rec.k,
                           p=encode_map(np.max([a.p_map() for a in searching], axis=0)))
        self._observed, self._captured_now = [], set()
        self._mismatch_before, self._missed_before = res.cell_mismatch, res.missed_frames
        self.log.flush()

    def _mode_changed(self, c: Craft, was: str, mode: str) -> None:
        """The vehicle's heartbeat names another mode: during the search it is an event
        (``ours`` when it follows a mode command of ours); someone else's is a note, and
        in mission dispatch a vehicle taken off its mission gets the next plan uploaded
        and started again (the search goes on; docs/reliability.md)."""
        if c.status != SEARCHING:
            return
        link = c.link
        ours = time.monotonic() - link.mode_command_wall <= \
            link.wall_for(MODE_OURS_S, MODE_OURS_FLOOR_WALL_S)
        c.mode_changes += 1
        self.event("mode", c, mode=mode, was=was, ours=ours,
                   vehicle_s=round(link.vehicle_time_s, 2))
        if ours:
            return
        c.foreign_mode_changes += 1
        hb = link.heartbeat
        left = self.opt.dispatch == "mission" and hb is not None and \
            not c.dialect.in_mission(hb.custom_mode)
        if left and self._dispatcher is not None:
            self._dispatcher.forget(c)  # its next plan is uploaded, its mission started
        if c.foreign_mode_changes <= MODE_NOTES:
            self.note(f"vehicle {c.number} ({link.url}): mode {was} -> {mode} at step "
                      f"{self.k}, not on a command of fly's (another ground station, "
                      "its pilot or the autopilot itself)"
                      + ("; its next plan starts its mission again" if left else ""))

    def _log_telemetry(self, k: int) -> None:
        for c in self.crafts:
            p = c.position
            if p is None:
                continue
            self.log.write("telemetry", vehicle=c.number, step=k, status=c.status,
                           lat=round(p.lat, 7), lon=round(p.lon, 7),
                           rel_alt_m=round(p.rel_alt_m, 1),
                           heading_deg=p.heading_deg, vehicle_s=p.time_s, mode=c.mode,
                           armed=c.armed, dropped=c.dropped)

    # ------------------------------------------------------------------ finish

    async def _finish(self) -> None:
        tasks = [*self._tasks, *self._relaunching.values(), *self._serving.values()]
        for t in tasks:
            t.cancel()
        for t in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self.result.wall_s = round(time.monotonic() - self._wall0, 3)  # as flight.jsonl has it
        if self.crafts and self.launched and not self.aborted:
            verbs = {"loiter": "loiter", "rtl": "return"}
            outcomes = await asyncio.gather(*(self._exit_action(c) for c in self.crafts
                                              if c.status not in (LOST, FAILED)),
                                            return_exceptions=True)
            told = sum(1 for o in outcomes if o is True)
            self.log.write("note", text=f"{told} vehicle(s) told to {verbs[self.opt.on_exit]}")
        told_exit = bool(self.crafts and self.launched and not self.aborted)
        for c in self.crafts:
            if c.held_params and (not told_exit or c.status in (LOST, FAILED)):
                held = ", ".join(f"{p.name} (its own value {v:g})" for p, v in c.held_params)
                self.note(f"vehicle {c.number}: {held} not restored")
            if c.status not in (LOST, FAILED):
                c.status = DONE
            c.link.close()
        if not self.result.end_reason and self.result.interrupted:
            self.result.end_reason = INTERRUPTED
        if self.log.records:  # a run that never reached a vehicle leaves no log
            self._log_end()
        self.log.flush()

    def _log_end(self) -> None:
        """How the run ended and each vehicle's counters (the report's ``fly`` part)."""
        res = self.result
        self.log.write("end", end_reason=res.end_reason or "setup failed",
                       interrupted=res.interrupted, wall_s=round(res.wall_s, 3),
                       cell_mismatch=res.cell_mismatch, missed_frames=res.missed_frames,
                       speed_factor=round(res.speed_factor, 3),
                       vehicles=[vehicle_facts(c) for c in self.crafts],
                       **self.exchange.totals())

    async def _exit_action(self, c: Craft) -> bool:
        options = c.dialect.rtl() if self.opt.on_exit == "rtl" else c.dialect.loiter()
        try:
            await asyncio.wait_for(
                commands.perform(c.link, c.expectations, options, retries=2),
                EXIT_WAIT_S * len(options))
            told = True
        except (HandshakeTimeout, commands.CommandFailed, TimeoutError):
            told = False
        # Fly ends: every parameter still held (the flight's, a failed take-off's) goes back.
        for what in await restore_params(c, (TAKEOFF, FLIGHT), EXIT_WAIT_S):
            self.note(f"vehicle {c.number}: {what} not restored")
        return told


def vehicle_facts(c: Craft) -> dict[str, object]:
    """One vehicle's line in the report: its link, its fate and its counters."""
    return {
        "vehicle": c.number, "url": c.link.url, "sysid": c.link.sysid,
        "autopilot": c.dialect.name, "status": c.status, "uploads": c.uploads,
        "upload_retries": c.upload_retries, "upload_failures": c.upload_failures,
        "uploads_skipped": c.uploads_skipped, "plans_superseded": c.plans_superseded,
        "refused_outside": c.refused_outside, "duplicate_frames": c.duplicate_frames,
        "mode_changes": c.mode_changes, "foreign_mode_changes": c.foreign_mode_changes,
        "lost": c.lost_count, "rejoined": c.rejoined_count, "relaunched": c.relaunches,
        "reboots": c.boots, "garbage": c.link.counters.garbage, "dropped": c.dropped,
        "skipped_unused": c.link.counters.skipped, "foreign": c.link.counters.foreign,
        "stale_frames": c.stale_frames,
        "last_heard_vehicle_s": c.last_heard_vehicle_s,
        "last_heard_mission_s": None if c.last_heard_vehicle_s is None or c.mission_t0_s is None
        else round(max(c.last_heard_vehicle_s - c.mission_t0_s, 0.0), 1),
    }


def heading_index(compass_deg: float) -> int:
    """Compass degrees -> the planner's heading index (0 = east, counter-clockwise)."""
    return round(((90.0 - compass_deg) % 360.0) / 45.0) % 8
