"""The links engineer's plug-in for the fleet: camera, radio, fault schedule, runtime control.

:class:`Extensions` builds one camera per vehicle, the radio and the fault
schedule over a fleet's vehicles and links, and is the fleet's extension
(``on_tick(now)``, ``next_due()``).  The fleet gives it four things:

- ``vehicles`` / ``links``: sysid -> Vehicle / Link;
- ``emit(sysid, msg, now) -> int``: pack ``msg`` through that vehicle's link
  and schedule the datagrams to its ground side (returns how many);
- ``kill(sysid, now)``: the fleet's vehicle failure (Vehicle.kill, socket silent);
- ``now()``: the fleet's vehicle time (for the runtime control).

:class:`FleetControl` is the runtime control as a Python API (tests call it
through the fleet); :class:`ControlServer` serves the same over a UDP port as
one JSON object per datagram, answered with one JSON object
(``docs/protocol.md``): ``{"cmd": "cut", "vehicle": 2, "seconds": 30}``,
``{"cmd": "blind", "vehicle": 2, "seconds": 20}`` (its camera takes no frames),
``{"cmd": "counters"}``.  A bad request gets ``{"ok": false, "error": ...}``
and is counted; nothing a client sends can stop the emulator.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, cast

from mavsearch.errors import UsageError
from mavsearch.geo import GridGeo
from mavsearch.scenario import Area, Scenario
from sim_autopilot.camera import Camera
from sim_autopilot.faults import TIME_BASES, FaultSchedule
from sim_autopilot.links import Link, Window
from sim_autopilot.mission_clock import MissionClock
from sim_autopilot.radio import DEFAULT_RANGE_M, Radio
from sim_autopilot.tunnel import Emit

CONTROL_TAG = "control"
#: Without a scenario the camera reports cells of this grid (1 km cells).
DEFAULT_AREA = Area(47.397742, 8.545594, 488.0, 1000.0, 100, 100)


class ControlError(ValueError):
    """A runtime-control request that cannot be done; the message says why."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The emulator CLI's flags for the camera, radio and fault schedule."""
    p.add_argument(
        "--radio-range",
        type=float,
        metavar="M",
        help="inter-vehicle radio range in metres, overriding the scenario's R(t) "
        "(default: the scenario's, else unlimited)",
    )
    p.add_argument(
        "--no-camera",
        action="store_true",
        help="vehicles without the emulated camera: MAV_CMD_IMAGE_START_CAPTURE is "
        "UNSUPPORTED, as on a PX4 SITL without one",
    )
    p.add_argument(
        "--fault-clock",
        choices=TIME_BASES,
        default="mission",
        help="the scenario's fault times count from the first camera start (mission, "
        "default) or from boot",
    )


def extension_options(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments of :class:`Extensions` from parsed CLI flags; UsageError if bad."""
    radio_range = getattr(args, "radio_range", None)
    if radio_range is not None and not radio_range >= 0:
        raise UsageError(f"--radio-range {radio_range:g}: must be >= 0 metres")
    return {
        "radio_range_m": radio_range,
        "fault_time_base": getattr(args, "fault_clock", "mission"),
        "camera": not getattr(args, "no_camera", False),
    }


class Extensions:
    """Camera per vehicle, radio, fault schedule and runtime control over one fleet."""

    def __init__(
        self,
        vehicles: Mapping[int, Any],
        links: Mapping[int, Link],
        emit: Emit,
        kill: Callable[[int, float], None],
        now: Callable[[], float],
        *,
        scenario: Scenario | None = None,
        world: Any | None = None,
        seed: int = 0,
        radio_range_m: float | None = None,
        fault_time_base: str = "mission",
        camera: bool = True,
    ) -> None:
        self.vehicles = dict(vehicles)
        self.links = dict(links)
        self.clock = MissionClock()
        self._fleet_kill = kill
        if world is None and scenario is not None:
            from mavsearch.world import World

            world = World(scenario, seed)
        self.world = world
        area = scenario.area if scenario is not None else DEFAULT_AREA
        geo = GridGeo.from_area(area)
        self.cameras = {
            sysid: Camera(
                sysid,
                vehicle,
                emit,
                geo=geo,
                grid_size=(area.width, area.height),
                footprint_radius=scenario.sensor.footprint_radius if scenario else 0,
                world=world,
                default_interval_s=scenario.step_s if scenario else 1.0,
                mission_clock=self.clock,
            )
            for sysid, vehicle in self.vehicles.items()
            if camera
        }
        for sysid, cam in self.cameras.items():
            cam.others_capturing = functools.partial(self._capturing, sysid)
        range_at: Callable[[float], float]
        if radio_range_m is not None:
            fixed = float(radio_range_m)
            range_at = lambda _t: fixed  # noqa: E731
        elif scenario is not None:
            range_at = scenario.range_at
        else:
            range_at = lambda _t: DEFAULT_RANGE_M  # noqa: E731
        self.radio = Radio(self.vehicles, emit, range_at=range_at, mission_clock=self.clock)
        self.schedule = FaultSchedule(
            scenario.faults if scenario is not None else (),
            self.links,
            self.kill,
            clock=self.clock,
            time_base=fault_time_base,
        )
        self.control = FleetControl(self, self.kill, now)

    def kill(self, sysid: int, now: float) -> None:
        """Vehicle failure: the fleet's kill, and its link closed for good."""
        self._fleet_kill(sysid, now)
        self.links[sysid].close()

    def _capturing(self, but: int) -> bool:
        """Whether a camera other than vehicle ``but``'s is capturing on a live vehicle."""
        return any(c.running and c.vehicle.alive for i, c in self.cameras.items() if i != but)

    def reboot(self, sysid: int, now: float) -> None:
        """A power cycle (``Vehicle.reboot``); its camera stops with it."""
        self.vehicles[sysid].reboot(now)
        if sysid in self.cameras:
            self.cameras[sysid].stop()

    def install(self) -> None:
        for camera in self.cameras.values():
            camera.install()
        self.radio.install()
        for sysid, camera in self.cameras.items():
            camera.take_acks(self.vehicles[sysid])  # CAMERA_ACK to the camera, the rest on
        self.schedule.install()

    def on_tick(self, now: float) -> None:
        self.schedule.on_tick(now)
        for camera in self.cameras.values():
            camera.on_tick(now)

    def next_due(self) -> float | None:
        """The earliest vehicle time something of ours falls due (a frame, a failure)."""
        times = [c.next_due() for c in self.cameras.values()] + [self.schedule.next_due()]
        due = [t for t in times if t is not None]
        return min(due) if due else None


class FleetControl:
    """Runtime faults and counters, by 1-based vehicle id; times are vehicle time."""

    def __init__(
        self, ext: Extensions, kill: Callable[[int, float], None], now: Callable[[], float]
    ) -> None:
        self.ext = ext
        self._kill = kill
        self.now = now
        self.bad_requests = 0

    def _link(self, vehicle: int) -> Link:
        valid = isinstance(vehicle, int) and not isinstance(vehicle, bool)
        if not valid or vehicle not in self.ext.links:
            ids = sorted(self.ext.links)
            raise ControlError(f"no vehicle {vehicle!r} (vehicles are {ids[0]}..{ids[-1]})")
        return self.ext.links[vehicle]

    @staticmethod
    def _rate(rate: float) -> float:
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 0 <= rate <= 1:
            raise ControlError(f"rate must be a number in [0, 1], got {rate!r}")
        return float(rate)

    @staticmethod
    def _seconds(value: Any, name: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not value >= 0:
            raise ControlError(f"{name} must be a number >= 0, got {value!r}")
        if not math.isfinite(value):
            raise ControlError(f"{name} must be finite, got {value!r}")
        return float(value)

    def _set(self, vehicle: int, direction: str, **values: float) -> None:
        try:
            self._link(vehicle).faults.set(direction, **values)
        except ValueError as exc:
            raise ControlError(str(exc)) from None

    def set_loss(self, vehicle: int, rate: float, direction: str = "both") -> None:
        self._set(vehicle, direction, loss=self._rate(rate))

    def set_corruption(self, vehicle: int, rate: float, direction: str = "both") -> None:
        self._set(vehicle, direction, corrupt=self._rate(rate))

    def set_duplication(self, vehicle: int, rate: float, direction: str = "both") -> None:
        self._set(vehicle, direction, duplicate=self._rate(rate))

    def set_latency(
        self, vehicle: int, latency_s: float, jitter_s: float = 0.0, direction: str = "both"
    ) -> None:
        self._set(
            vehicle,
            direction,
            latency_s=self._seconds(latency_s, "latency"),
            jitter_s=self._seconds(jitter_s, "jitter"),
        )

    def cut(
        self,
        vehicle: int,
        seconds: float | None = None,
        direction: str = "both",
        start_s: float | None = None,
    ) -> tuple[float, float | None]:
        """Cut a link from ``start_s`` (default: now) for ``seconds`` (None: until restored)."""
        link = self._link(vehicle)
        start = self.now() if start_s is None else self._seconds(start_s, "start")
        end = None if seconds is None else start + self._seconds(seconds, "seconds")
        try:
            link.faults.add_window(Window(start, end, cut=True, tag=CONTROL_TAG), direction)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return start, end

    def restore(self, vehicle: int) -> None:
        """Undo every runtime fault on a link (the scenario's schedule stays)."""
        link = self._link(vehicle)
        link.faults.remove_windows(CONTROL_TAG)
        link.faults.set("both", loss=0.0, corrupt=0.0, latency_s=0.0, jitter_s=0.0)

    def blind(self, vehicle: int, seconds: Any) -> float:
        """The vehicle's camera takes no frames for ``seconds`` of its time from now while
        the vehicle flies on and talks (a camera fault, not a link fault); the end."""
        self._link(vehicle)
        camera = self.ext.cameras.get(vehicle)
        if camera is None:
            raise ControlError(f"blind: vehicle {vehicle} has no camera")
        camera.blind_until = self.now() + self._seconds(seconds, "seconds")
        return camera.blind_until

    def kill(self, vehicle: int) -> None:
        self._link(vehicle)
        self._kill(vehicle, self.now())

    def reboot(self, vehicle: int) -> None:
        """Power-cycle a live vehicle (it boots disarmed on the ground, clock from 0)."""
        self._link(vehicle)
        if not self.ext.vehicles[vehicle].alive:
            raise ControlError(f"reboot: vehicle {vehicle} is dead")
        self.ext.reboot(vehicle, self.now())

    def counters(self, vehicle: int | None = None) -> dict[str, Any]:
        ext = self.ext
        ids = sorted(ext.links) if vehicle is None else [vehicle]
        for i in ids:
            self._link(i)
        now = self.now()
        return {
            "now_s": now,
            "mission_s": ext.clock.mission_time(now),
            "mission_started": ext.clock.started,
            "range_m": _json_number(ext.radio.range_now(now)),
            "links": {str(i): ext.links[i].counters.as_dict() for i in ids},
            # Without the emulated camera (--no-camera) a vehicle has no camera counters.
            "cameras": {str(i): ext.cameras[i].counters.as_dict() for i in ids
                        if i in ext.cameras},
            "radio": ext.radio.counters.as_dict(),
            "radio_delivered_to": {str(i): ext.radio.delivered_to.get(i, 0) for i in ids},
            "alive": {str(i): bool(ext.vehicles[i].alive) for i in ids},
            "datalink_losses": {str(i): ext.vehicles[i].datalink_losses for i in ids},
            "fpe_traps": {str(i): ext.vehicles[i].fpe_traps for i in ids},
            "control_bad_requests": self.bad_requests,
        }

    # ------------------------------------------------------------------ JSON

    def handle_request(self, request: Any) -> dict[str, Any]:
        """One JSON request (already decoded) -> its JSON answer; never raises."""
        try:
            return {"ok": True, **self._dispatch(request)}
        except ControlError as exc:
            self.bad_requests += 1
            return {"ok": False, "error": str(exc)}

    def _dispatch(self, req: Any) -> dict[str, Any]:
        if not isinstance(req, dict):
            raise ControlError("a request is a JSON object like {\"cmd\": \"counters\"}")
        cmd: Any = req.get("cmd")
        direction: Any = req.get("direction", "both")
        vehicle: Any = req.get("vehicle")
        rate: Any = req.get("rate")
        known = {
            "loss": {"cmd", "vehicle", "rate", "direction"},
            "corrupt": {"cmd", "vehicle", "rate", "direction"},
            "duplicate": {"cmd", "vehicle", "rate", "direction"},
            "latency": {"cmd", "vehicle", "ms", "jitter_ms", "direction"},
            "cut": {"cmd", "vehicle", "seconds", "direction"},
            "restore": {"cmd", "vehicle"},
            "kill": {"cmd", "vehicle"},
            "reboot": {"cmd", "vehicle"},
            "blind": {"cmd", "vehicle", "seconds"},
            "counters": {"cmd", "vehicle"},
        }
        if cmd not in known:
            raise ControlError(f"unknown cmd {cmd!r}; one of {', '.join(known)}")
        extra = sorted(set(req) - known[cmd])
        if extra:
            raise ControlError(f"{cmd}: unknown field {extra[0]!r}")
        if cmd != "counters" and "vehicle" not in req:
            raise ControlError(f"{cmd}: field 'vehicle' is required")
        if cmd == "loss":
            self.set_loss(vehicle, rate, direction)
        elif cmd == "corrupt":
            self.set_corruption(vehicle, rate, direction)
        elif cmd == "duplicate":
            self.set_duplication(vehicle, rate, direction)
        elif cmd == "latency":
            ms = self._seconds(req.get("ms", 0.0), "ms")
            jitter = self._seconds(req.get("jitter_ms", 0.0), "jitter_ms")
            self.set_latency(vehicle, ms / 1000.0, jitter / 1000.0, direction)
        elif cmd == "cut":
            start, end = self.cut(vehicle, req.get("seconds"), direction)
            return {"start_s": start, "end_s": end}
        elif cmd == "restore":
            self.restore(vehicle)
        elif cmd == "kill":
            self.kill(vehicle)
        elif cmd == "reboot":
            self.reboot(vehicle)
        elif cmd == "blind":
            return {"end_s": self.blind(vehicle, req.get("seconds"))}
        else:
            return self.counters(vehicle)
        return {}


def _json_number(x: float) -> float | None:
    return x if math.isfinite(x) else None  # JSON has no infinity: null = unlimited


@dataclass
class ControlServer(asyncio.DatagramProtocol):
    """UDP JSON front of a FleetControl: one request per datagram, one answer back."""

    control: FleetControl
    transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # The selector transport is not a DatagramTransport subclass at runtime.
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            request = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self.control.bad_requests += 1
            answer: dict[str, Any] = {"ok": False, "error": f"not a JSON object: {exc}"}
        else:
            answer = self.control.handle_request(request)
        if self.transport is not None:
            self.transport.sendto(json.dumps(answer).encode("utf-8"), addr)

    @classmethod
    async def start(
        cls, control: FleetControl, port: int, host: str = "127.0.0.1"
    ) -> ControlServer:
        loop = asyncio.get_running_loop()
        _, protocol = await loop.create_datagram_endpoint(
            lambda: cls(control), local_addr=(host, port)
        )
        return protocol

    @property
    def port(self) -> int:
        assert self.transport is not None
        return int(self.transport.get_extra_info("sockname")[1])

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
