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

Links: a vehicle silent for ``link_timeout_s`` (wall) is lost; its agent stops
deciding and nobody waits for it.  When it is heard again it is re-synchronised
(its agent re-anchored on its reported cell) and rejoins with the next frame;
one that never comes back counts as a failure.  Nothing of this stops the run.

Time: mission time is vehicle time (camera frames carry ``time_boot_ms``);
wall clock is used only for protocol timeouts, for link loss and for bounded
waits, each scaled by the measured speed factor where it stands for mission time.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from mavsearch.core.agent import Agent, SharedState
from mavsearch.core.comm import comm_matrix
from mavsearch.core.grid import UavState
from mavsearch.errors import UsageError
from mavsearch.fly import commands, mission_protocol
from mavsearch.fly.autopilots import ROTORCRAFT, dialect_for
from mavsearch.fly.craft import DONE, LOST, READY, SEARCHING, Craft
from mavsearch.fly.flightlog import FlightLog
from mavsearch.fly.handshake import HandshakeTimeout
from mavsearch.fly.link import Endpoint, VehicleLink, mavlink
from mavsearch.fly.mission_protocol import MissionItem, MissionRejected, change_speed, waypoint
from mavsearch.fly.radio import MeshRadio
from mavsearch.geo import GridGeo, distance_m
from mavsearch.protocol import CameraFrame, Detection
from mavsearch.scenario import Scenario
from sim_autopilot.world import Capture, World, footprint_cells

MAV_CMD_IMAGE_START_CAPTURE = 2000
REANCHOR_FACTOR = 2.0  # farther than this many area diagonals from its start: re-anchor
RUN_IN_CELLS = 3.0  # the holding point is this many cells behind the start cell
ACCEPT_CELLS = 0.2  # waypoint acceptance radius (0.05 measured no better on the demo)
SPEED_TRIM = 0.25  # the first leg's speed may differ this much from nominal to catch up
NO_CAMERA_STEPS = 3  # no CAMERA_FRAME this many steps after the start: simulate the camera


@dataclass
class FlyOptions:
    scenario: Scenario
    endpoints: list[Endpoint]
    seed: int = 0
    policy: str = "horizon"
    radio: str = "mesh"
    dispatch: str = "mission"
    signing_key: bytes | None = None
    link_timeout_s: float = 3.0
    connect_timeout_s: float = 15.0
    prepare_timeout_s: float = 120.0
    steps: int | None = None
    on_exit: str = "loiter"
    lookahead: str = "straight"  # waypoints after the decided cell: "straight" or "plan"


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
    scenario: Scenario
    options: FlyOptions
    records: list[StepRecord] = field(default_factory=list)
    observations: np.ndarray | None = None
    captures: dict[int, Capture] = field(default_factory=dict)
    coverage: list[float] = field(default_factory=list)
    modes: dict[str, int] = field(default_factory=dict)
    decisions: list[tuple[int, int, int]] = field(default_factory=list)  # (k, vehicle, u)
    cell_mismatch: int = 0  # frames whose cell was not the agent's planned cell
    missed_frames: int = 0
    events: list[dict[str, object]] = field(default_factory=list)
    wall_s: float = 0.0
    mission_s: float = 0.0
    speed_factor: float = 0.0
    interrupted: bool = False
    notes: list[str] = field(default_factory=list)


class FlyError(RuntimeError):
    """The flight could not start (no takeoff, no start position...)."""


@dataclass
class _Plan:
    k: int
    cells: list[tuple[int, int]]
    due_s: float  # vehicle time at which the vehicle should be over cells[0]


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
        self.radio = MeshRadio(len(sc.vehicles)) if options.radio == "mesh" else None
        self.crafts: list[Craft] = []
        self.result = FlyResult(sc, options)
        self.k = -1
        self.mission_t0: float | None = None  # vehicle time of frame 0
        self.world: World | None = None  # the simulated camera, only without a real one
        self._wall0 = time.monotonic()
        self._tasks: list[asyncio.Task[None]] = []
        self._stop = asyncio.Event()

    # ------------------------------------------------------------------ helpers

    def note(self, text: str) -> None:
        self.result.notes.append(text)
        self.log.write("note", text=text)
        self.say(text)

    def event(self, kind: str, craft: Craft, **fields: object) -> None:
        rec = {"event": kind, "vehicle": craft.number, "step": self.k, **fields}
        self.result.events.append(rec)
        self.log.write("link", **rec)

    @property
    def speed_factor(self) -> float:
        """Vehicle time per wall second, as seen on the first live link."""
        return self.result.speed_factor or 1.0

    def vehicle_now(self, craft: Craft) -> float:
        link = craft.link
        since = time.monotonic() - link._vehicle_time_wall
        return link.vehicle_time_s + since * self.speed_factor

    def stop(self) -> None:
        self._stop.set()

    # ------------------------------------------------------------------ run

    async def run(self) -> FlyResult:
        try:
            await self._connect()
            await self._prepare()
            await self._search()
        except asyncio.CancelledError:
            self.result.interrupted = True
        finally:
            await self._finish()
        return self.result

    async def _connect(self) -> None:
        sc = self.scenario
        for i, ep in enumerate(self.opt.endpoints):
            link = VehicleLink(ep, signing_key=self.opt.signing_key)
            craft = Craft(i, link, Agent(i, sc, policy=self.opt.policy, seed=self.opt.seed))
            if self.radio is not None:
                craft.on_radio = self.radio.on_tunnel
            craft.attach()
            link.listeners.append(self._telemetry_logger(craft))
            self.crafts.append(craft)
            link.open()
        self._tasks.append(asyncio.create_task(self._gcs_heartbeat()))
        t = self.opt.connect_timeout_s
        ok = await asyncio.gather(*(c.link.wait_heartbeat(t) for c in self.crafts))
        missing = [c.link.url for c, good in zip(self.crafts, ok, strict=True) if not good]
        if missing:
            raise UsageError(f"no heartbeat from {', '.join(missing)} within {t:g} s "
                             "(is the vehicle running and sending to that address?)")
        for c in self.crafts:
            hb = c.link.heartbeat
            assert hb is not None  # wait_heartbeat said so
            c.dialect = dialect_for(hb.autopilot, hb.type)
            c.mode = c.dialect.mode_name(hb.base_mode, hb.custom_mode)
            self.log.write("link", event="connected", vehicle=c.number, url=c.link.url,
                           sysid=c.link.sysid, autopilot=c.dialect.name)
        sysids = [c.link.sysid for c in self.crafts]
        if len(set(sysids)) != len(sysids):
            raise UsageError(f"--vehicles: two connections reach the same system id ({sysids})")
        await asyncio.gather(*(self._ask_position(c) for c in self.crafts))
        got = await asyncio.gather(*(self._wait_event(c.got_position, t) for c in self.crafts))
        missing = [c.link.url for c, good in zip(self.crafts, got, strict=True) if not good]
        if missing:
            raise UsageError(f"no position (GLOBAL_POSITION_INT) from {', '.join(missing)} "
                             f"within {t:g} s")
        self._measure_speed_start()
        self._check_start_positions()

    async def _gcs_heartbeat(self) -> None:
        """1 Hz GCS HEARTBEAT to every vehicle, as QGC and MAVSDK send: an autopilot
        that hears no ground station for COM_DL_LOSS_T declares data-link loss."""
        while True:
            for c in self.crafts:
                if c.link.sysid is not None:
                    c.link.send(c.link.mav.heartbeat_encode(
                        mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                        mavlink.MAV_STATE_ACTIVE))
            await asyncio.sleep(1.0)

    async def _ask_position(self, craft: Craft) -> None:
        # Third-party autopilots may not stream positions by default; 5 Hz of vehicle time.
        with contextlib.suppress(HandshakeTimeout, commands.CommandFailed):
            await commands.command_long(
                craft.link, craft.expectations, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 200_000), retries=1, check=False)

    @staticmethod
    async def _wait_event(ev: asyncio.Event, timeout: float) -> bool:
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(ev.wait(), timeout)
        return ev.is_set()

    def _measure_speed_start(self) -> None:
        self._speed_ref = (time.monotonic(), self.crafts[0].link.vehicle_time_s)

    def _update_speed(self) -> None:
        wall0, veh0 = self._speed_ref
        live = [c for c in self.crafts if c.status != LOST] or self.crafts
        dt = time.monotonic() - wall0
        if dt > 0.5:
            dv = max(c.link.vehicle_time_s for c in live) - veh0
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
        if far > REANCHOR_FACTOR * diag:
            # A vehicle somewhere else entirely (a SITL at its own default home):
            # carry the grid to it rather than fly tens of kilometres.
            here = GridGeo(first.position.lat, first.position.lon, area.cell_m)
            o_lat, o_lon = here.grid_to_latlon(-(sx + 0.5), -(sy + 0.5))
            new_area = replace(area, origin_lat=o_lat, origin_lon=o_lon)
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
        await asyncio.gather(*(self._launch(c) for c in self.crafts))
        self.note("all vehicles at their holding points: timed run-in to the start cells")
        await self._start_cameras()

    async def _launch(self, craft: Craft) -> None:
        """Arm, take off and hold over the start-cell centre."""
        sc = self.scenario
        spec = sc.vehicles[craft.index]
        link, exp, d = craft.link, craft.expectations, craft.dialect
        pos = craft.position
        assert pos is not None
        try:
            with contextlib.suppress(HandshakeTimeout):
                # A tight holding circle (PX4 fixed-wing loiter radius), best effort.
                await commands.param_set(link, exp, "NAV_LOITER_RAD",
                                         max(10.0, 0.3 * sc.area.cell_m), retries=1)
            if pos.rel_alt_m < 0.5 * spec.altitude_m:
                for cmd, params in d.before_arm():
                    await commands.command_long(link, exp, cmd, params)
                await commands.command_long(link, exp, *d.arm())
                cmd, params = d.takeoff(pos.alt_amsl_m - pos.rel_alt_m + spec.altitude_m)
                await commands.command_long(link, exp, cmd, params)
                await self._until(lambda: craft.position is not None
                                  and craft.position.rel_alt_m >= 0.8 * spec.altitude_m,
                                  f"vehicle {craft.number} did not reach its altitude")
            # Hold a few cells behind the start cell, on the start heading's line.
            # Far enough back to line up on the start heading after turning in.
            r = self._turn_radius(craft)
            run_in = max(RUN_IN_CELLS, 2.5 * r / sc.area.cell_m)
            hold = self._run_in_point(craft.index, run_in)
            items = [change_speed(spec.speed_mps), waypoint(*hold, spec.altitude_m, 0.0)]
            await self._upload(craft, items)
            await self._start_mission(craft)
            reach = 0.5 * sc.area.cell_m + 1.5 * r
            await self._until(lambda: self._distance_to(craft, hold) <= reach,
                              f"vehicle {craft.number} did not reach its holding point")
            craft.status = READY
            self.log.write("link", event="ready", vehicle=craft.number)
        except (HandshakeTimeout, commands.CommandFailed, MissionRejected) as exc:
            raise FlyError(f"vehicle {craft.number} ({link.url}): {exc}") from None

    def _run_in_point(self, index: int, cells: float) -> tuple[float, float]:
        """lat/lon ``cells`` behind (negative: ahead of) the start-cell centre, on its heading."""
        v = self.scenario.vehicles[index]
        hd = math.radians(v.heading_deg)
        gx = v.start[0] + 0.5 - cells * math.cos(hd)
        gy = v.start[1] + 0.5 - cells * math.sin(hd)
        return self.geo.grid_to_latlon(gx, gy)

    def _path_to(self, craft: Craft, point: tuple[float, float]) -> float:
        """Flight path to ``point``: the straight line plus the arc to turn onto it."""
        p = craft.position
        if p is None:
            return math.inf
        east, north = self.geo.latlon_to_metres(p.lat, p.lon)
        e2, n2 = self.geo.latlon_to_metres(*point)
        bearing = math.degrees(math.atan2(e2 - east, n2 - north))
        turn = abs((bearing - p.heading_deg + 180.0) % 360.0 - 180.0) if math.isfinite(
            p.heading_deg) else 180.0
        r = self._turn_radius(craft)
        return math.hypot(e2 - east, n2 - north) + math.radians(turn) * r

    def _distance_to(self, craft: Craft, point: tuple[float, float]) -> float:
        p = craft.position
        return math.inf if p is None else distance_m(p.lat, p.lon, *point)

    def _turn_radius(self, craft: Craft) -> float:
        """Turn radius at cruise: 0 for a rotorcraft (it turns on the spot), else a
        45-degree-bank coordinated turn, what a fixed-wing autopilot typically allows."""
        hb = craft.link.heartbeat
        if hb is not None and hb.type in ROTORCRAFT:
            return 0.0
        speed = self.scenario.vehicles[craft.index].speed_mps
        return speed * speed / 9.81

    async def _until(self, cond: Callable[[], bool], what: str) -> None:
        deadline = time.monotonic() + self.opt.prepare_timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise FlyError(f"{what} within {self.opt.prepare_timeout_s:g} s")
            await asyncio.sleep(0.01)

    async def _start_mission(self, craft: Craft) -> None:
        last: Exception | None = None
        for cmd, params in craft.dialect.start_mission():
            try:
                await commands.command_long(craft.link, craft.expectations, cmd, params)
                return
            except (HandshakeTimeout, commands.CommandFailed) as exc:
                last = exc
        assert last is not None
        raise last

    async def _start_cameras(self) -> None:
        """The timed run-in: every vehicle crosses its start-cell centre at the same T0.

        From their holding points each vehicle flies through its start-cell
        centre along its start heading; a closed loop on DO_CHANGE_SPEED sets
        speed = distance left / time left so that all arrive at one vehicle
        time T0, when all cameras start at once (frame 0 = step 0).  The
        vehicles share one clock (one emulator, or GPS time), so their frames
        then tick together.
        """
        sc = self.scenario
        n = len(self.crafts)
        starts = [self.geo.cell_center_latlon(*sc.vehicles[c.index].start) for c in self.crafts]
        t0 = max(self.vehicle_now(c) for c in self.crafts) + max(
            self._path_to(c, starts[c.index]) / (0.9 * sc.vehicles[c.index].speed_mps)
            for c in self.crafts) + 0.5 * sc.step_s
        self.log.write("note", text=f"run-in: all vehicles over their start cells at vehicle "
                                    f"time {t0:.1f} s")
        released = [False] * n
        last = [0.0] * n
        deadline = time.monotonic() + self.opt.prepare_timeout_s
        while self.vehicle_now(self.crafts[0]) < t0 - 0.02 * sc.step_s:
            if time.monotonic() > deadline:
                raise FlyError("the run-in to the start cells did not finish")
            for c in self.crafts:
                i = c.index
                spec = sc.vehicles[i]
                left = t0 - self.vehicle_now(c)
                if not released[i]:
                    # Leave the holding circle when flying in at cruise takes what is left.
                    if self._path_to(c, starts[i]) >= 0.95 * left * spec.speed_mps:
                        released[i] = True
                        ahead = [self._run_in_point(i, -j) for j in (1, 2, 3)]
                        items = [change_speed(spec.speed_mps),
                                 waypoint(*starts[i], spec.altitude_m, 0.0)]
                        items += [waypoint(*p, spec.altitude_m, 0.0) for p in ahead]
                        await self._upload(c, items)
                        await mission_protocol.set_current(c.link, c.expectations,
                                                           c.dialect.first_waypoint_seq(),
                                                           retries=2)
                    continue
                if left <= 0.05 * sc.step_s or c.mission_current > 1:
                    continue  # passed the start-cell centre (item 1): nothing left to trim
                want = self._distance_to(c, starts[i]) / left
                want = min(max(want, 0.5 * spec.speed_mps), 1.5 * spec.speed_mps)
                if abs(want - last[i]) > 0.02 * spec.speed_mps:
                    last[i] = want
                    with contextlib.suppress(HandshakeTimeout, commands.CommandFailed):
                        await commands.command_long(
                            c.link, c.expectations, mavlink.MAV_CMD_DO_CHANGE_SPEED,
                            (1.0, want, -1.0), retries=1)
            await asyncio.sleep(0.005)
        step_s = sc.step_s
        results = await asyncio.gather(
            *(commands.command_long(c.link, c.expectations, MAV_CMD_IMAGE_START_CAPTURE,
                                    (0.0, step_s, 0.0), check=False) for c in self.crafts),
            return_exceptions=True)
        self.camera_start_s = [self.vehicle_now(c) for c in self.crafts]
        for c, res in zip(self.crafts, results, strict=True):
            c.status = SEARCHING
            if isinstance(res, BaseException) or res != mavlink.MAV_RESULT_ACCEPTED:
                self._simulate_camera(c, "camera start refused or unanswered")

    # ------------------------------------------------------------------ simulated camera

    def _simulate_camera(self, craft: Craft, why: str) -> None:
        if craft.simulated_camera:
            return
        craft.simulated_camera = True
        if self.world is None:
            self.world = World(self.scenario, self.opt.seed)
        self.note(f"vehicle {craft.number}: {why}; simulating its camera from its reported "
                  "positions and the world model")

    def _synthesise_frames(self) -> None:
        """Frames for crafts without a camera, from reported positions at the step times."""
        sc = self.scenario
        for idx, c in enumerate(self.crafts):
            if not c.simulated_camera or c.position is None or self.world is None:
                continue
            n = int((c.position.time_s - self.camera_start_s[idx]) // sc.step_s + 1e-9)
            if n < 0 or n in c.frames or n >= self.steps:
                continue
            x, y = self.geo.latlon_to_cell(c.position.lat, c.position.lon)
            fp = footprint_cells(x, y, sc.sensor.footprint_radius, sc.area.width, sc.area.height)
            obs = self.world.observe(c.number, n, fp)
            dets = tuple(Detection(*d) for d in obs.detections())
            c.add_frame(CameraFrame(n, int(c.position.time_s * 1000), x, y, dets))

    # ------------------------------------------------------------------ the search

    async def _search(self) -> None:
        sc = self.scenario
        area = sc.area
        self.result.observations = np.zeros((area.width, area.height), dtype=np.int64)
        if self.radio is None:
            self.note("radio local: map sharing is gated inside the planner by the vehicles' "
                      "reported cells and the scenario's R(t), not by a real radio")
        for c in self.crafts:
            self._tasks.append(asyncio.create_task(self._dispatcher(c)))
        self._tasks.append(asyncio.create_task(self._watch_links()))
        for k in range(self.steps):
            if self._stop.is_set():
                self.result.interrupted = True
                break
            self.k = k
            frames = await self._gather_frames(k)
            t_s = k * sc.step_s
            alive = np.array([c.status == SEARCHING and c.index in frames for c in self.crafts])
            cells = np.array([[c.agent.state.x, c.agent.state.y] for c in self.crafts])
            headings = np.array([c.agent.state.heading for c in self.crafts])

            # 1. Observe.
            for c in self.crafts:
                if alive[c.index]:
                    self._observe(c, frames[c.index], k)
            counts = self.result.observations
            self.result.coverage.append(float(np.count_nonzero(counts)) / counts.size)

            # 2. Share, fuse.
            r = sc.range_at(t_s)
            # The cells the vehicles reported for step k (their frames), else the plan.
            reported = cells.copy()
            for i, f in frames.items():
                reported[i] = (f.x, f.y)
            neighbours, exchanges = await self._share(k, alive, cells, reported, r)

            # 3. Decide, 4. move (dispatch runs in the background).
            for c in self.crafts:
                if not alive[c.index]:
                    continue
                heard = neighbours[c.index]
                nb = np.array([cell for _, cell in heard], dtype=np.int64).reshape(-1, 2)
                dec = c.agent.decide(k, nb)
                c.agent.advance(dec)
                c.last_decision = dec
                c.neighbours = len(heard)
                self.result.modes[dec.mode] = self.result.modes.get(dec.mode, 0) + 1
                self.result.decisions.append((k, c.number, dec.u))
                self.log.write("decision", vehicle=c.number, step=k, mission_s=t_s, u=dec.u,
                               cell=[dec.next_state.x, dec.next_state.y], mode=dec.mode,
                               neighbours=[j for j, _ in heard], sequence=list(dec.sequence))
                self._plan(c, k, dec)
            self.result.records.append(StepRecord(k, alive, cells, headings, exchanges, r,
                                                  time.monotonic() - self._wall0))
            self.result.mission_s = t_s
            self._update_speed()
            self._log_telemetry(k)
            self.log.flush()
            if self.on_update is not None:
                self.on_update(self)
        self.k = len(self.result.records)

    async def _gather_frames(self, k: int) -> dict[int, CameraFrame]:
        """Wait until every searching craft has frame k, bounded.

        Once the first frame k is in, the others get half a step (wall time
        scaled by the speed factor): a silent vehicle must not stall the
        survivors, whose rolling missions hold only a few steps of waypoints.
        """
        step_wall = self.scenario.step_s / self.speed_factor
        start = time.monotonic()
        overall = start + max(2.0 * step_wall, self.opt.link_timeout_s)
        first_in: float | None = None
        while True:
            self._synthesise_frames()
            searching = [c for c in self.crafts if c.status == SEARCHING]
            waiting = [c for c in searching if k not in c.frames and max(c.frames, default=-1) < k]
            now = time.monotonic()
            if first_in is None and len(waiting) < len(searching):
                first_in = now
            if (not waiting or now > overall or self._stop.is_set()
                    or (first_in is not None and now > first_in + 0.5 * step_wall)):
                break
            if k >= NO_CAMERA_STEPS and self.mission_t0 is not None:
                for c in waiting:
                    if not c.frames and not c.simulated_camera:
                        self._simulate_camera(c, f"no camera frame after {k} steps")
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
                    self.mission_t0 = c.frames[k].time_boot_ms / 1000.0 - k * self.scenario.step_s
            elif c.status == SEARCHING:
                self.result.missed_frames += 1
        return got

    def _observe(self, c: Craft, frame: CameraFrame, k: int) -> None:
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
            return  # outside the grid: nothing to learn
        fp = footprint_cells(x, y, sc.sensor.footprint_radius, area.width, area.height)
        hits = {(d.x, d.y) for d in frame.detections}
        detected = np.array([(int(a), int(b)) in hits for a, b in fp], dtype=bool)
        c.agent.observe(k, fp, detected)
        counts = self.result.observations
        assert counts is not None
        counts[fp[:, 0], fp[:, 1]] += 1
        for d in frame.detections:
            if d.target_id < 0 or d.target_id >= len(sc.targets):
                continue
            old = self.result.captures.get(d.target_id)
            if old is None or (k, c.number) < (old.step, old.vehicle):
                cls = sc.targets[d.target_id].target_class
                self.result.captures[d.target_id] = Capture(d.target_id, cls, k, c.number,
                                                            d.x + 0.5, d.y + 0.5)

    async def _share(self, k: int, alive: np.ndarray, cells: np.ndarray, reported: np.ndarray,
                     r: float) -> tuple[list[list[tuple[int, tuple[int, int]]]], int]:
        """Step 2; returns, per agent, who it heard at step k (0-based index, step-k cell)
        and the number of fusions."""
        sc = self.scenario
        n = len(self.crafts)
        snaps: dict[int, SharedState] = {c.index: c.agent.share() for c in self.crafts
                                         if alive[c.index]}
        heard: list[list[tuple[int, tuple[int, int]]]] = [[] for _ in range(n)]
        fused = 0
        if self.radio is None:
            # --radio local: the planner decides who hears whom from the reported cells
            # (Eq. 26-27), as simulate does from its cells.
            links = comm_matrix(reported, r, sc.area.cell_m, alive)
            for i in np.flatnonzero(alive):
                for j in np.flatnonzero(links[i]):
                    self.crafts[i].agent.fuse(snaps[int(j)])
                    heard[i].append((int(j), snaps[int(j)].cell))
                    fused += 1
            self.log.write("exchange", step=k, mode="local", fusions=fused,
                           bytes=sum(len(s.to_bytes()) for s in snaps.values()) if fused else 0)
            return heard, fused
        sent = {i: self.radio.broadcast(self.crafts[i].link, s) for i, s in snaps.items()}
        # Who we expect to hear, from the cells and R: a bounded wait, never more.
        expect = comm_matrix(cells, r, sc.area.cell_m, alive)
        budget = min(max(0.25 * sc.step_s / self.speed_factor, 0.02), 1.0)
        deadline = time.monotonic() + budget
        while time.monotonic() < deadline:
            if all(set(np.flatnonzero(expect[i]).tolist()) <= self.radio.senders_of(int(i), k)
                   for i in np.flatnonzero(alive)):
                break
            await asyncio.sleep(0.002)
        for c in self.crafts:
            now, late = self.radio.take(c.index, k)
            if not alive[c.index]:
                continue
            for s in late:
                # Fused now (fusion commutes), counted under radio_late, not as a step-k
                # exchange: simulate's exchanges are the fusions of step-k snapshots.
                c.agent.fuse(s)
            for s in now:
                c.agent.fuse(s)
                heard[c.index].append((s.index, s.cell))  # its step-k cell, from its message
                fused += 1
        self.log.write("exchange", step=k, mode="mesh", fusions=fused,
                       bytes_sent=sum(sent.values()),
                       bytes_per_message=round(self.radio.counters.bytes_per_message, 1))
        return heard, fused

    # ------------------------------------------------------------------ dispatch

    def _plan(self, c: Craft, k: int, dec: object) -> None:
        sc = self.scenario
        area = sc.area
        state: UavState = c.agent.state
        cells = [(state.x, state.y)]
        # Beyond the decided cell: straight on (default) or the rest of the planned sequence.
        # Straight on measured better: a vehicle given the plan turns onto it at the next
        # centre, before the next decision arrives, and the receding horizon often changes
        # that plan; straight on, it turns only once told (demo: 100 % vs ~99 % of the
        # frames on plan, and every decision equal to simulate's instead of ~65 %).
        rest = list(getattr(dec, "sequence", ()))[1:] if self.opt.lookahead == "plan" else []
        for u in rest:
            state = state.step(int(u))
            if not (0 <= state.x < area.width and 0 <= state.y < area.height):
                break
            cells.append((state.x, state.y))
        while len(cells) < 3:
            # A buffer straight ahead, so the vehicle never slows or loiters; it may lie
            # outside the grid (the next decision always comes before the vehicle does).
            state = state.step(0)
            cells.append((state.x, state.y))
        t0 = self.mission_t0 if self.mission_t0 is not None else 0.0
        c.pending_plan = _Plan(k, cells, t0 + (k + 1) * sc.step_s)
        c.plan_ready.set()

    async def _dispatcher(self, c: Craft) -> None:
        while True:
            await c.plan_ready.wait()
            c.plan_ready.clear()
            plan = c.pending_plan
            if not isinstance(plan, _Plan) or c.status != SEARCHING:
                continue
            try:
                if self.opt.dispatch == "reposition":
                    await self._reposition(c, plan)
                else:
                    items = self._mission_items(c, plan)
                    res = await self._upload(c, items)
                    self.log.write("upload", vehicle=c.number, step=plan.k, items=len(items),
                                   attempts=res.attempts, resent=res.resent,
                                   cells=[list(x) for x in plan.cells],
                                   speeds=[round(i.param2, 2) for i in items[::2]])
                    # Fly the new mission from its first item, whatever the autopilot keeps.
                    first = c.dialect.first_waypoint_seq()
                    await mission_protocol.set_current(c.link, c.expectations, first, retries=2)
                    if plan.k == 0 and not c.mode.endswith("MISSION"):
                        await self._start_mission(c)
            except (HandshakeTimeout, MissionRejected, commands.CommandFailed) as exc:
                c.upload_failures += 1
                self.log.write("upload", vehicle=c.number, step=plan.k, failed=str(exc))

    def _leg_speeds(self, c: Craft, plan: _Plan) -> list[float]:
        """Commanded speed per leg so that each cell centre is reached at its step time.

        Each leg's nominal speed is its length / step_s (one cell straight or
        sqrt 2 cells diagonal per step).  The first leg is corrected for where
        the vehicle really is: distance / time left, but kept within
        ``SPEED_TRIM`` of nominal.  Large corrections overshoot: a vehicle that
        sprints to catch up a cell arrives too fast and is a cell early next
        step (measured on the emulator), so small steady trims win.
        """
        sc = self.scenario
        spec = sc.vehicles[c.index]
        lo_abs, hi_abs = 0.5 * spec.speed_mps, 1.5 * spec.speed_mps
        pts = [self.geo.cell_center_latlon(*cell) for cell in plan.cells]
        pos = c.position
        legs = []
        start = (pos.lat, pos.lon) if pos is not None else pts[0]
        state = c.agent.state
        prev = self.geo.cell_center_latlon(*self._cell_before(state))
        for a, b in itertools.pairwise([prev, *pts]):
            legs.append(distance_m(*a, *b) / sc.step_s)
        speeds = list(legs)
        if pos is not None:
            left = plan.due_s - pos.time_s  # distance and time both from the sample
            if left > 0.1 * sc.step_s:
                want = distance_m(*start, *pts[0]) / left
                speeds[0] = min(max(want, (1 - SPEED_TRIM) * legs[0]), (1 + SPEED_TRIM) * legs[0])
        return [min(max(v, lo_abs), hi_abs) for v in speeds]

    @staticmethod
    def _cell_before(state: UavState) -> tuple[int, int]:
        """The cell a UAV in ``state`` came from (one cell back along its heading)."""
        back = state.step(4)  # turning 180 degrees then one move = one cell behind
        return back.x, back.y

    def _mission_items(self, c: Craft, plan: _Plan) -> list[MissionItem]:
        spec = self.scenario.vehicles[c.index]
        acc = ACCEPT_CELLS * self.scenario.area.cell_m
        items: list[MissionItem] = []
        for cell, speed in zip(plan.cells, self._leg_speeds(c, plan), strict=True):
            lat, lon = self.geo.cell_center_latlon(*cell)
            items.append(change_speed(speed))
            items.append(waypoint(lat, lon, spec.altitude_m, acc))
        return items

    async def _reposition(self, c: Craft, plan: _Plan) -> None:
        spec = self.scenario.vehicles[c.index]
        lat, lon = self.geo.cell_center_latlon(*plan.cells[0])
        speed = self._leg_speeds(c, plan)[0]
        await commands.command_int(c.link, c.expectations, mavlink.MAV_CMD_DO_REPOSITION,
                                   (speed, float(mavlink.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE),
                                    0.0, math.nan), lat, lon, spec.altitude_m)
        c.uploads += 1
        self.log.write("upload", vehicle=c.number, step=plan.k, reposition=list(plan.cells[0]),
                       speed=round(speed, 2))

    async def _upload(self, c: Craft, items: list[MissionItem]) -> mission_protocol.UploadResult:
        if c.dialect.mission_item0_is_home:
            pos = c.position
            home = waypoint(pos.lat, pos.lon, 0.0) if pos else waypoint(0.0, 0.0, 0.0)
            items = [home, *items]
        res = await mission_protocol.upload_mission(c.link, c.expectations, items)
        c.uploads += 1
        c.upload_retries += res.attempts - 1 + res.resent
        return res

    # ------------------------------------------------------------------ links

    async def _watch_links(self) -> None:
        """Lost after link_timeout_s of silence; back when heard again (re-synchronised)."""
        while True:
            for c in self.crafts:
                silent = c.link.silent_for()
                if c.status == SEARCHING and silent > self.opt.link_timeout_s:
                    c.status = LOST
                    c.lost_count += 1
                    c.lost_since_step = self.k
                    c.lost_wall = time.monotonic()
                    self.event("lost", c, silent_s=round(silent, 2))
                elif c.status == LOST and (c.link.last_heard or 0.0) > c.lost_wall:
                    self._resync(c)  # a heartbeat since we gave it up: it is back
            await asyncio.sleep(0.05)

    def _resync(self, c: Craft) -> None:
        c.status = SEARCHING
        c.rejoined_count += 1
        pos = c.position
        if pos is not None:
            x, y = self.geo.latlon_to_cell(pos.lat, pos.lon)
            area = self.scenario.area
            if 0 <= x < area.width and 0 <= y < area.height and math.isfinite(pos.heading_deg):
                # Compass degrees -> heading index (0 = east, counter-clockwise).
                psi = round(((90.0 - pos.heading_deg) % 360.0) / 45.0) % 8
                c.agent.state = UavState(x, y, psi)
        # Frames from before the loss are stale; the next frame re-enters the step loop.
        c.frames = {n: f for n, f in c.frames.items() if n > self.k}
        self.event("rejoined", c, cell=[c.agent.state.x, c.agent.state.y])

    def _telemetry_logger(self, craft: Craft) -> Callable[[object], None]:
        """Every position sample and mission progress message goes to flight.jsonl."""
        geo = self

        def log(msg: object) -> None:
            mtype = msg.get_type()  # type: ignore[attr-defined]
            if mtype == "GLOBAL_POSITION_INT" and self.k >= 0:
                gx, gy = geo.geo.latlon_to_grid(msg.lat / 1e7, msg.lon / 1e7)  # type: ignore[attr-defined]
                self.log.write("telemetry", vehicle=craft.number, vehicle_s=msg.time_boot_ms / 1000,  # type: ignore[attr-defined]
                               grid=[round(gx, 3), round(gy, 3)], hdg=msg.hdg / 100)  # type: ignore[attr-defined]
            elif mtype in ("MISSION_ITEM_REACHED", "MISSION_CURRENT") and self.k >= 0:
                self.log.write(mtype.lower(), vehicle=craft.number, seq=msg.seq)  # type: ignore[attr-defined]

        return log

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
        for t in self._tasks:
            t.cancel()
        for t in self._tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await t
        self.result.wall_s = time.monotonic() - self._wall0
        if self.crafts and self.mission_t0 is not None:
            verbs = {"loiter": "loiter", "rtl": "return"}
            outcomes = await asyncio.gather(*(self._exit_action(c) for c in self.crafts
                                              if c.status != LOST), return_exceptions=True)
            told = sum(1 for o in outcomes if o is True)
            self.log.write("note", text=f"{told} vehicle(s) told to {verbs[self.opt.on_exit]}")
        for c in self.crafts:
            if c.status != LOST:
                c.status = DONE
            c.link.close()
        self.log.flush()

    async def _exit_action(self, c: Craft) -> bool:
        options = c.dialect.rtl() if self.opt.on_exit == "rtl" else c.dialect.loiter()
        for cmd, params in options:
            try:
                await asyncio.wait_for(
                    commands.command_long(c.link, c.expectations, cmd, params, retries=2), 2.0)
                return True
            except (HandshakeTimeout, commands.CommandFailed, TimeoutError):
                continue
        return False
