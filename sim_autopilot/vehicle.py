"""One emulated vehicle (PX4, or ArduPilot by its personality), sans-IO: parsed messages in,
messages out.

The fleet hands :meth:`Vehicle.handle` every message its :class:`Link` admitted
and calls :meth:`Vehicle.tick` with the vehicle time; what they return goes
back through the link.  Nothing here reads a clock or a socket: every rate,
timeout and timestamp is vehicle time (``now``, seconds since boot), so a fast
clock runs everything faster.

On the wire it behaves like PX4 SITL (see ``docs/emulator.md``), or ArduPilot's
(:mod:`sim_autopilot.dialects` says which): PX4 heartbeat and modes
(:mod:`sim_autopilot.modes`), PX4's default stream rates
(:mod:`sim_autopilot.telemetry`), commands answered with COMMAND_ACK
(:mod:`sim_autopilot.commands`), the mission protocol
(:mod:`sim_autopilot.mission_server`), a small parameter set
(:mod:`sim_autopilot.params`), and a point-mass flight model
(:mod:`sim_autopilot.kinematics`).  This module keeps the vehicle's state,
what it does with a message or a tick, mission guidance and data-link loss.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from mavsearch.geo import GridGeo
from sim_autopilot import commands, dialects, ftp, modes, wire
from sim_autopilot import kinematics as K
from sim_autopilot import params as P
from sim_autopilot import telemetry as T
from sim_autopilot.commands import MAX_SPEED_MPS
from sim_autopilot.mission_server import RELATIVE_FRAMES, MissionItem, MissionServer

log = logging.getLogger("sim_autopilot.vehicle")

FIXED_WING = "fixed-wing"
MULTICOPTER = "multicopter"
VEHICLE_TYPES = (FIXED_WING, MULTICOPTER)
MAX_ALT_M = 20_000.0  # above home: what a command or item may ask for
BATTERY_DRAIN_PER_S = 0.5 / 60.0  # percent per second armed
OFFBOARD_LOSS_S = 1.0  # PX4 COM_OF_LOSS_T: setpoints older than this are no signal
OFFBOARD_SETPOINTS = frozenset(
    {"SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET"}
)

DO_COMMANDS = frozenset(
    {M.MAV_CMD_DO_CHANGE_SPEED, M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_IMAGE_STOP_CAPTURE}
)
# A vehicle is advanced when a stream, a timer or a queued message is due, and at
# least this often (vehicle time, the flight model's sub-step), so that the fleet
# does not run every vehicle's guidance and flight model on every tick.
MAX_IDLE_S = 0.1
REBROADCASTS = 4  # PX4 sends an unacknowledged forwarded command with confirmation 0..3
REBROADCAST_S = 0.5

CommandHook = Callable[[M.MAVLink_message, float], int]
TunnelHook = Callable[[M.MAVLink_message, float], None]


@dataclass
class VehicleConfig:
    sysid: int
    home_lat: float
    home_lon: float
    home_alt_m: float  # AMSL of the ground
    heading_deg: float = 0.0  # compass (0 = north, clockwise) at start
    vehicle_type: str = FIXED_WING
    cruise_speed_mps: float | None = None  # the airframe's cruise speed; None: the autopilot's
    altitude_m: float | None = None  # default take-off altitude above home; None: likewise
    compid: int = 1
    signing: bool = False  # the link signs; noted in AUTOPILOT_VERSION's custom version
    geo: GridGeo | None = None  # shared local plane; None: one centred on home
    unix_epoch_s: float = 1_800_000_000.0  # SYSTEM_TIME.time_unix_usec at boot
    mission_retry_s: float = 0.25  # PX4's mission protocol timeouts
    mission_timeout_s: float = 5.0
    autopilot: str = dialects.PX4  # the personality (sim_autopilot.dialects)
    strict: bool = False  # PX4: also the behaviours some clients cannot take yet

    def __post_init__(self) -> None:
        if self.autopilot not in dialects.AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {', '.join(dialects.AUTOPILOTS)}")
        if self.vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"vehicle_type must be one of {', '.join(VEHICLE_TYPES)}")
        if not 1 <= self.sysid <= 250:
            raise ValueError(f"sysid must be 1..250, got {self.sysid}")


class Vehicle:
    """See the module docstring; the read-only facts below feed the radio and camera."""

    def __init__(self, config: VehicleConfig, now: float) -> None:
        self.config = config
        self.sysid = config.sysid
        self.compid = config.compid
        self.fixed_wing = config.vehicle_type == FIXED_WING
        self.geo = config.geo or GridGeo(config.home_lat, config.home_lon, 1.0)
        self.dialect = d = dialects.make(config.autopilot, config.vehicle_type, config.strict)
        self.params = P.ParamStore(
            d.default_params(config.cruise_speed_mps, config.altitude_m),
            bytewise=d.name == dialects.PX4,
        )
        self.params.set(d.sysid_param, config.sysid)
        self._tune = (self.params.version, d.tuning(self.params))
        self.command_hooks: dict[int, CommandHook] = {}
        self.tunnel_hook: TunnelHook | None = None
        self.alive = True
        self.armed = False
        self.mode = d.boot_mode
        self.home_lat, self.home_lon, self.home_alt = (
            config.home_lat,
            config.home_lon,
            config.home_alt_m,
        )
        self.home_e, self.home_n = self.geo.latlon_to_metres(config.home_lat, config.home_lon)
        self.speed_cmd: float | None = None  # DO_CHANGE_SPEED; None = the parameter
        self.kin = K.Kinematics(
            self._limits(), self.home_e, self.home_n, math.radians(config.heading_deg)
        )
        self.guidance = K.Guidance()
        self.hold = (self.home_e, self.home_n, 0.0)  # loiter/hold point: east, north, alt
        self.takeoff_alt = self.tune.takeoff_alt_m
        self.battery = 100.0
        self.failsafe = False
        self.link_lost = False
        self.datalink_losses = 0  # onsets of data-link loss while flying
        self.fpe_traps = 0  # commands that would have killed the autopilot process (ArduPilot)
        self.last_gcs_heartbeat: float | None = None
        self.last_setpoint: float | None = None  # SET_POSITION/ATTITUDE_TARGET (offboard)
        self.boot = now
        self.last_tick = now
        self._wake = now  # advance() is due from here (see due())
        self.mission = MissionServer(
            config.sysid,
            config.compid,
            retry_s=config.mission_retry_s,
            timeout_s=config.mission_timeout_s,
            on_new_mission=self._new_mission,
            on_set_current=self._set_current,
            int_mode=d.int_mode_at_boot,
            legacy_only=d.legacy_requests_only,
            int_frames_need_int_mode=d.int_frames_need_int_mode,
            legacy_warning=d.legacy_item_warning,
            home_item=self._home_item if d.item0_is_home else None,
            cancel_ack=d.transfer_timeout_acks,
        )
        self.mission_ready_at = now  # PX4 (strict): a new mission is startable from here
        self.uploaded = False  # any mission accepted since boot (PX4's MISSION_CURRENT.total)
        self.mission_done = False
        self._item_started: float | None = None  # when the current item's loiter began
        self._item_target: tuple[float, float, float] | None = None
        self._mc_climb_out = False
        self._outbox: list[M.MAVLink_message] = []  # events between ticks (ITEM_REACHED ...)
        self._streams = T.StreamSchedule(now, d.default_rates())
        self._later: list[tuple[float, M.MAVLink_message]] = []  # (due, message): re-sends
        self._pos_cache: tuple[float, float, float, float] | None = None
        # Streams and requested messages; the telemetry as (type, fields) pairs (wire.py).
        self._builders: dict[int, Callable[[float], wire.Outgoing]] = {
            M.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            M.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            M.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            M.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            M.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            M.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            M.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            M.MAVLINK_MSG_ID_MISSION_CURRENT: self._mission_current,
            M.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
            **d.extra_builders(self),  # type: ignore[dict-item]
        }
        d.stream_params_changed(self, now)

    # ================================================================ facts

    def _position(self) -> tuple[float, float, float, float]:
        """(lat, lon, east, north), cached until the kinematics move (pyproj is not free)."""
        kin = self.kin
        c = self._pos_cache
        if c is None or c[2] != kin.east or c[3] != kin.north:
            lat, lon = self.geo.metres_to_latlon(kin.east, kin.north)
            c = self._pos_cache = (lat, lon, kin.east, kin.north)
        return c

    @property
    def lat(self) -> float:
        return self._position()[0]

    @property
    def lon(self) -> float:
        return self._position()[1]

    @property
    def alt_amsl_m(self) -> float:
        return self.home_alt + self.kin.alt

    @property
    def alt_rel_m(self) -> float:
        return self.kin.alt

    @property
    def heading_deg(self) -> float:
        return math.degrees(self.kin.yaw) % 360.0

    @property
    def custom_mode(self) -> int:
        return self.dialect.custom_mode(self.mode)

    @property
    def airborne(self) -> bool:
        return self.kin.airborne

    # ================================================================ inputs

    def handle(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        """One message from the ground side -> the replies."""
        self._wake = -math.inf  # whatever it changed, the next tick looks at it
        if not self.alive:
            return []
        kind = msg.get_type()
        target = getattr(msg, "target_system", None)
        if target not in (None, 0, self.sysid):
            return []  # addressed to another system
        if kind == "HEARTBEAT":
            if msg.type == M.MAV_TYPE_GCS:
                self.last_gcs_heartbeat = now
            return []
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            if getattr(msg, "target_component", 0) not in (0, self.compid):
                return []
            return commands.answer(self, msg, now)
        if kind.startswith("MISSION_"):
            return self.mission.handle(msg, now) + self._drain()
        if kind.startswith("PARAM_"):
            replies, changed = P.answer(self.params, msg)
            if changed:
                self._params_changed()
                if P.name_of(msg).startswith("MAV1_"):
                    self.dialect.stream_params_changed(self, now)
            return replies
        if kind == "REQUEST_DATA_STREAM":
            self.dialect.request_data_stream(self, msg, now)
            return []
        if kind == "TUNNEL":
            if self.tunnel_hook is not None:
                self.tunnel_hook(msg, now)
            return []
        if kind == "FILE_TRANSFER_PROTOCOL":
            if msg.target_component not in (0, self.compid):
                return []
            return ftp.answer(msg)
        if kind == "PING":
            if msg.target_system == 0:  # a request, not an answer
                return [
                    M.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                ]
            return []
        if kind == "SET_MODE":
            return commands.answer_set_mode(self, msg, now)
        if kind in OFFBOARD_SETPOINTS:
            self.last_setpoint = now  # counted as a signal only; the vehicle holds
            return []
        return []

    def tick(self, now: float) -> list[M.MAVLink_message]:
        """Advance to vehicle time ``now``; telemetry and protocol retries that are due."""
        return [wire.message(out) for out in self.advance(now)]

    def advance(self, now: float) -> list[wire.Outgoing]:
        """:meth:`tick` for the fleet: streamed telemetry stays (type, fields) pairs
        that the link packs without a message object."""
        dt = now - self.last_tick
        if dt < 0:
            return []
        self.last_tick = now
        self._wake = now + MAX_IDLE_S
        if not self.alive:
            self.kin.step(dt, self.guidance)  # it falls, silently
            return []
        if self.armed:
            self.battery = max(5.0, self.battery - BATTERY_DRAIN_PER_S * dt)
        self.dialect.tick(self, now)
        self._update_guidance(now)
        self.kin.step(dt, self.guidance)
        self._after_step(now)
        self._check_link_loss(now)
        out = self.mission.tick(now)
        out.extend(self._drain())
        if self._later and now >= self._later[0][0]:
            out.extend(m for due, m in self._later if due <= now)
            self._later = [(due, m) for due, m in self._later if due > now]
        if now >= self._streams.next_due:
            out.extend(self._builders[mid](now) for mid in self._streams.due(now))
        if self._later:
            self._wake = min(self._wake, self._later[0][0])
        mission_due = self.mission.next_due()
        if mission_due is not None:
            self._wake = min(self._wake, mission_due)
        return out

    def due(self, now: float) -> bool:
        """Whether :meth:`advance` has work at ``now``: a stream, a mission-protocol
        timer, a re-send or a queued message is due, a message was handled since, or
        MAX_IDLE_S passed.  Between, the vehicle's state is that of its last advance
        (at most MAX_IDLE_S old; the fleet advances all of them for a camera frame)."""
        return now >= self._wake or now >= self._streams.next_due or bool(self._outbox)

    def trap(self, why: str, now: float) -> None:
        """The autopilot process dies (ArduPilot SITL traps floating-point
        exceptions): from here the vehicle is as silent as a killed one."""
        log.warning("vehicle %d: %s at %.1f s: the autopilot stops", self.sysid, why, now)
        self.fpe_traps += 1
        self.kill(now)

    def statustext(self, severity: int, text: str) -> None:
        """A STATUSTEXT in the next reply or tick."""
        self._outbox.append(M.MAVLink_statustext_message(severity, text.encode()[:50]))

    def reboot(self, now: float) -> None:
        """Power cycle: it boots again at home, disarmed on the ground, its clock
        (``time_boot_ms``) from 0 and its mission gone.  Parameters survive (PX4 keeps
        them in flash) and so do the installed payload hooks (camera)."""
        params, hooks, tunnel = self.params, self.command_hooks, self.tunnel_hook
        log.info("vehicle %d: rebooted at %.1f s", self.sysid, now)
        self.__init__(self.config, now)  # type: ignore[misc]
        self.params, self.command_hooks, self.tunnel_hook = params, hooks, tunnel
        self.kin.limits = self._limits()

    def kill(self, now: float) -> None:
        """Vehicle failure: motors off, it falls, and it never talks again."""
        if not self.alive:
            return
        log.info("vehicle %d: killed at %.1f s", self.sysid, now)
        self.alive = False
        self.armed = False
        self.guidance = K.Guidance(K.FALL)

    # ================================================================ telemetry

    def set_interval(self, msg_id: int, interval_s: float, now: float) -> None:
        """<= 0 disables; the next one is sent at once."""
        self._streams.set_interval(msg_id, interval_s, now)

    def build(self, msg_id: int, now: float) -> M.MAVLink_message:
        """One message of a stream or a requested one (REQUEST_MESSAGE), as an object."""
        return wire.message(self._builders[msg_id](now))

    def _drain(self) -> list[M.MAVLink_message]:
        out, self._outbox = self._outbox, []
        return out

    # The builders get their facts here (sim_autopilot.telemetry has the wire formats).

    def _ms(self, now: float) -> int:
        return T.time_boot_ms(now, self.boot)

    def _usec(self, now: float) -> int:
        return int((now - self.boot) * 1e6)

    def _heartbeat(self, now: float) -> wire.Fields:
        d = self.dialect
        return T.heartbeat(
            self.fixed_wing,
            d.autopilot,
            d.base_mode(self.mode, self.armed),
            d.custom_mode(self.mode),
            self.armed,
            self.kin.airborne,
            self.failsafe,
        )

    def _global_position_int(self, now: float) -> wire.Fields:
        lat, lon, _, _ = self._position()
        if not self.dialect.position_valid(self, now):
            lat = lon = 0.0  # ArduPilot: 0,0 until the EKF has a position
        return T.global_position_int(
            self._ms(now), lat, lon, self.alt_amsl_m, self.heading_deg, self.kin
        )

    def _attitude(self, now: float) -> wire.Fields:
        return T.attitude(self._ms(now), self.kin)

    def _sys_status(self, now: float) -> wire.Fields:
        return T.sys_status(self.armed, self.battery)

    def _vfr_hud(self, now: float) -> wire.Fields:
        return T.vfr_hud(self.armed, self.alt_amsl_m, self.heading_deg, self.kin)

    def _battery_status(self, now: float) -> wire.Fields:
        return T.battery_status(self.armed, self.battery)

    def _extended_sys_state(self, now: float) -> wire.Fields:
        return T.extended_sys_state(self.kin.airborne, self.guidance.kind)

    def _home_position(self, now: float) -> wire.Fields:
        return T.home_position(self.home_lat, self.home_lon, self.home_alt, self._usec(now))

    def _system_time(self, now: float) -> wire.Fields:
        return T.system_time(int((self.config.unix_epoch_s + now) * 1e6), self._ms(now))

    def _mission_current(self, now: float) -> wire.Fields:
        m = self.mission
        total = self.dialect.mission_current_total(len(m.items), self.uploaded)
        active = self.mode == modes.AUTO_MISSION
        return T.mission_current(m.current, total, len(m.items) > self.dialect.first_item,
                                 self.mission_done, active, self.armed)

    def _gps_raw_int(self, now: float) -> wire.Fields:
        lat, lon, _, _ = self._position()
        fix = self.dialect.position_valid(self, now)
        return T.gps_raw_int(
            self._usec(now), lat, lon, self.alt_amsl_m, self.kin.speed, self.heading_deg, fix
        )

    def _autopilot_version(self, now: float) -> M.MAVLink_message:
        return T.autopilot_version(
            self.sysid, self.config.signing, self.dialect.name == dialects.ARDUPILOT
        )

    def _home_item(self) -> MissionItem:
        """ArduPilot's item 0: home, AMSL."""
        return MissionItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_WAYPOINT, 1, 0.0, 0.0, 0.0, 0.0,
                           round(self.home_lat * 1e7), round(self.home_lon * 1e7), self.home_alt)

    # ================================================================ commands' helpers

    def _alt_rel(self, alt: float, frame: int, default: float) -> float:
        """A command/item altitude in its frame -> metres above home (clamped to a sane band)."""
        if not math.isfinite(alt):
            return default
        if frame not in RELATIVE_FRAMES and frame not in (
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
            M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT,
        ):
            alt -= self.home_alt
        return min(max(alt, 0.0), MAX_ALT_M)

    def _change_speed(self, speed: float) -> bool:
        """DO_CHANGE_SPEED's speed (command or mission item), as the autopilot reads it."""
        ok = self.dialect.change_speed(self, speed)
        if self.speed_cmd is not None:
            self.speed_cmd = min(self.speed_cmd, MAX_SPEED_MPS)
        self.kin.limits = self._limits()
        return ok

    # ================================================================ params

    @property
    def tune(self) -> dialects.Tuning:
        """What the parameters tune, recomputed when one changes."""
        version, tune = self._tune
        if version != self.params.version:
            tune = self.dialect.tuning(self.params)
            self._tune = (self.params.version, tune)
        return tune

    def _params_changed(self) -> None:
        self.kin.limits = self._limits()

    def _limits(self) -> K.Limits:
        t = self.tune
        if self.fixed_wing:
            return K.Limits(
                True, t.bank_rad, t.climb_mps, t.sink_mps, accel_mps2=max(3.0, 0.1 * self._cruise())
            )
        return K.Limits(
            False,
            climb_mps=t.climb_mps,
            sink_mps=t.sink_mps,
            accel_mps2=max(2.0, 0.2 * self._cruise()),
        )

    def _cruise(self) -> float:
        """The speed flown: a commanded one (within the ceilings) or the cruise parameter."""
        t = self.tune
        speed = self.speed_cmd
        if speed is None or (
            self.mode == modes.AUTO_MISSION and not self.dialect.follows_mission_speed()
        ):
            return t.cruise_mps
        if self.fixed_wing:
            return min(max(speed, t.min_mps), t.max_mps)
        return min(speed, t.max_mps)

    # ================================================================ modes and guidance

    def _set_mode(self, mode: modes.Px4Mode, now: float) -> None:
        if mode != self.mode:
            log.info(
                "vehicle %d: mode %s -> %s at %.1f s", self.sysid, self.mode.name, mode.name, now
            )
        kin = self.kin
        if mode != modes.AUTO_MISSION or self.mode != modes.AUTO_MISSION:
            # Hold where we are (PX4's Hold/Loiter starts at the current position).
            self.hold = (kin.east, kin.north, kin.alt if kin.airborne else self.takeoff_alt)
        if mode == modes.AUTO_MISSION and self.mode != modes.AUTO_MISSION:
            self._item_started = None
            self._item_target = None
            if self.mission_done:  # starting a finished mission flies it again
                self.mission_done = False
                self.mission.current = self.dialect.restart_index(self)
        self.mode = mode
        self._announce(now)

    def _announce(self, now: float) -> None:
        """A mode or arming change goes out in the next tick's heartbeat, not a second later."""
        self._streams.send_now(M.MAVLINK_MSG_ID_HEARTBEAT, now)

    def _new_mission(self, items: list[MissionItem], partial: bool = False) -> None:
        # PX4: in flight the vehicle flies on to the new current item (seq 0): no stall.
        self._item_started = None
        self._item_target = None
        if not partial:
            self.uploaded = True
            self.dialect.on_new_mission(self, self.last_tick)
        self._streams.send_now(M.MAVLINK_MSG_ID_MISSION_CURRENT, self.last_tick)

    def restart_item(self) -> None:
        """The current item starts afresh (its target and timers)."""
        self._item_started = None
        self._item_target = None

    def _set_current(self, seq: int) -> list[M.MAVLink_message]:
        self.restart_item()
        if not self.dialect.on_set_current(self, self.last_tick):
            return [wire.message(self._mission_current(self.last_tick))]
        # PX4: a DO item made current runs at once; MISSION_CURRENT names the next.
        items = self.mission.items
        while items[self.mission.current].command in DO_COMMANDS:
            self._do_item(items[self.mission.current], self.last_tick)
            if self._advance():
                break
        return self._drain()

    def _item_point(self, item: MissionItem) -> tuple[float, float, float]:
        kin = self.kin
        default_alt = kin.alt if kin.airborne else self.takeoff_alt
        alt = self._alt_rel(item.z, item.frame, default_alt)
        if item.has_position:
            e, n = self.geo.latlon_to_metres(item.lat, item.lon)
        else:
            e, n = kin.east, kin.north
        return e, n, alt

    def _update_guidance(self, now: float) -> None:
        g = self.guidance
        kin = self.kin
        if not self.armed:
            g.kind = K.FALL if kin.airborne else K.GROUND
            return
        g.speed = self._cruise()
        g.radius = self.tune.loiter_radius_m
        g.clockwise = True
        g.takeoff_climb = 0.0 if self.fixed_wing else self.tune.takeoff_climb_mps
        mode = self.mode
        if mode == modes.AUTO_MISSION and self.mission.items and not self.mission_done:
            self._mission_guidance(now)
        elif mode == modes.AUTO_TAKEOFF:
            g.kind, g.east, g.north, g.alt = K.TAKEOFF, kin.east, kin.north, self.takeoff_alt
        elif mode == modes.AUTO_RTL:
            alt = max(kin.alt, self.tune.rtl_alt_m)
            g.kind, g.east, g.north, g.alt = K.GOTO, self.home_e, self.home_n, alt
            if kin.airborne and kin.reached(self.home_e, self.home_n, self.tune.acceptance_m):
                g.kind = K.LOITER if self.fixed_wing else K.LAND
        elif mode == modes.AUTO_LAND:
            g.kind, g.east, g.north, g.alt = K.LAND, self.hold[0], self.hold[1], 0.0
        else:
            # Hold / loiter at the hold point (also the manual modes: no sticks here).
            # (A finished mission: the hold point is its last item, see _advance.)
            g.kind, g.east, g.north, g.alt = K.LOITER, *self.hold
        if (
            not kin.airborne
            and g.kind not in (K.TAKEOFF, K.GOTO)
            and not (mode == modes.AUTO_MISSION and not self.mission_done)
        ):
            g.kind = K.GROUND  # Hold on the ground stays on the ground
        if (
            not kin.airborne
            and mode == modes.AUTO_MISSION
            and g.kind != K.GROUND
            and not self.dialect.may_leave_ground(self, self._current_item())
        ):
            g.kind = K.GROUND  # ArduPlane: only a NAV_TAKEOFF item leaves the ground
        self._multicopter_climb_out(g)

    def _current_item(self) -> MissionItem | None:
        items = self.mission.items
        return items[self.mission.current] if 0 <= self.mission.current < len(items) else None

    def _multicopter_climb_out(self, g: K.Guidance) -> None:
        """A multicopter leaving the ground climbs vertically before it goes anywhere."""
        if self.fixed_wing:
            return
        kin = self.kin
        if not kin.airborne and g.kind in (K.GOTO, K.LOITER) and g.alt > 0.5:
            self._mc_climb_out = True
        if self._mc_climb_out:
            target = min(g.alt, max(self.tune.takeoff_alt_m, 1.0))
            if kin.alt >= target - 0.5 or g.kind not in (K.GOTO, K.LOITER):
                self._mc_climb_out = False
            else:
                g.kind, g.east, g.north, g.alt = K.TAKEOFF, kin.east, kin.north, target

    def _last_nav_point(self) -> tuple[float, float, float] | None:
        items = self.mission.items
        for item in reversed(items[: self.mission.current + 1]):
            if item.has_position:
                return self._item_point(item)
        return None

    def _mission_guidance(self, now: float) -> None:
        """Execute do-items at once; set guidance for the current nav item."""
        server = self.mission
        items = server.items
        g = self.guidance
        for _ in range(len(items) + 1):
            item = items[server.current]
            if item.command in DO_COMMANDS:
                self._do_item(item, now)
                if self._advance():
                    return
                continue
            if item.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
                self._reached(item)
                self.mission_done = True
                self._set_mode(modes.AUTO_RTL, now)
                self._update_guidance(now)
                return
            break
        if self._item_target is None:
            self._item_target = self._item_point(item)
        e, n, alt = self._item_target
        g.east, g.north, g.alt = e, n, alt
        cmd = item.command
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            g.kind = K.TAKEOFF
            g.east, g.north = self.kin.east, self.kin.north
        elif cmd == M.MAV_CMD_NAV_LAND:
            g.kind = (
                K.LAND
                if self.kin.reached(e, n, self._acceptance(item)) or not self.kin.airborne
                else K.GOTO
            )
            g.alt = max(self.kin.alt, 0.0) if g.kind == K.GOTO else 0.0
        elif cmd == M.MAV_CMD_NAV_WAYPOINT:
            g.kind = K.GOTO
        else:  # loiter items
            g.kind = K.LOITER
            if math.isfinite(item.param3) and item.param3 != 0:  # signed radius: > 0 clockwise
                g.radius = abs(item.param3)
                g.clockwise = item.param3 > 0

    def _acceptance(self, item: MissionItem) -> float:
        if (
            item.command == M.MAV_CMD_NAV_WAYPOINT
            and math.isfinite(item.param2)
            and item.param2 > 0
        ):
            return item.param2
        return self.tune.acceptance_m

    def _after_step(self, now: float) -> None:
        """Progress that depends on where the step took us."""
        kin = self.kin
        if self.mode == modes.AUTO_TAKEOFF and kin.airborne and kin.alt >= self.takeoff_alt - 1.0:
            self._set_mode(modes.AUTO_LOITER, now)  # PX4: takeoff ends in Hold ...
            self.hold = (kin.east, kin.north, self.takeoff_alt)  # ... at the take-off altitude
        if (
            self.armed
            and not kin.airborne
            and self.guidance.kind == K.LAND
            and kin.alt <= 0.0
            and (self._was_airborne)
        ):
            log.info("vehicle %d: landed at %.1f s", self.sysid, now)
            self.armed = False  # PX4 disarms after landing
            if self.mode == modes.AUTO_MISSION and self.mission.items:
                item = self.mission.items[self.mission.current]
                if item.command == M.MAV_CMD_NAV_LAND:
                    self._reached(item)
                    self.mission_done = True
        self._was_airborne = kin.airborne
        if (
            self.mode == modes.AUTO_MISSION
            and self.armed
            and self.mission.items
            and not self.mission_done
        ):
            self._check_item(now)

    _was_airborne = False

    def _check_item(self, now: float) -> None:
        server = self.mission
        item = server.items[server.current]
        if self._item_target is None:
            return
        kin = self.kin
        e, n, alt = self._item_target
        cmd = item.command
        if cmd == M.MAV_CMD_NAV_TAKEOFF:
            if kin.airborne and kin.alt >= alt - 1.0:
                self._reached(item)
                self._advance()
            return
        if cmd == M.MAV_CMD_NAV_LAND or not kin.airborne:
            return
        if cmd == M.MAV_CMD_NAV_WAYPOINT:
            if kin.reached(e, n, self._acceptance(item)):
                hold = item.param1 if math.isfinite(item.param1) and not self.fixed_wing else 0.0
                if hold <= 0 or self._waited(now, hold):
                    self._reached(item)
                    self._advance()
            return
        # Loiter items: "reached" once on the circle (or over the point), then wait.
        radius = self.guidance.radius if self.fixed_wing else 0.0
        on_station = kin.distance_to(e, n) <= max(radius * 1.2, self.tune.acceptance_m + radius)
        if not on_station:
            return
        if cmd == M.MAV_CMD_NAV_LOITER_UNLIM:
            if self._item_started is None:
                self._item_started = now
                self._reached(item)
            return
        if cmd == M.MAV_CMD_NAV_LOITER_TIME:
            wait = item.param1 if math.isfinite(item.param1) else 0.0
        elif cmd == M.MAV_CMD_NAV_LOITER_TURNS:
            turns = abs(item.param1) if math.isfinite(item.param1) else 1.0
            wait = (
                turns * 2 * math.pi * max(radius, 1.0) / max(kin.speed, 1.0)
                if self.fixed_wing
                else turns * 10.0
            )
        else:  # LOITER_TO_ALT
            wait = 0.0 if abs(kin.alt - alt) < 2.0 else math.inf
        if self._waited(now, wait):
            self._reached(item)
            self._advance()

    def _waited(self, now: float, seconds: float) -> bool:
        if self._item_started is None:
            self._item_started = now
        return now - self._item_started >= seconds

    def _do_item(self, item: MissionItem, now: float) -> None:
        if item.command == M.MAV_CMD_DO_CHANGE_SPEED:
            self._change_speed(item.param2)
            if self.dialect.rebroadcast_do_items:
                self._rebroadcast(item, now)
        else:
            hook = self.command_hooks.get(item.command)
            if hook is not None:
                hook(
                    M.MAVLink_command_long_message(
                        self.sysid,
                        self.compid,
                        item.command,
                        0,
                        item.param1,
                        item.param2,
                        item.param3,
                        item.param4,
                        float(item.x),
                        float(item.y),
                        item.z,
                    ),
                    now,
                )
        self._reached(item)

    def _rebroadcast(self, item: MissionItem, now: float) -> None:
        """PX4 forwards a mission DO command to every component (target component
        0) as COMMAND_LONG and, as nobody ACKs it, repeats it (confirmation 1..3)."""
        for n in range(REBROADCASTS):
            msg = M.MAVLink_command_long_message(
                self.sysid, 0, item.command, n, item.param1, item.param2, item.param3,
                item.param4, float(item.x), float(item.y), item.z,
            )
            if n == 0:
                self._outbox.append(msg)
            else:
                self._later.append((now + n * REBROADCAST_S, msg))

    def _reached(self, item: MissionItem) -> None:
        self._outbox.append(M.MAVLink_mission_item_reached_message(item.seq))

    def _advance(self) -> bool:
        """Next item; True when the mission is finished (stay on the last item)."""
        server = self.mission
        self._item_started = None
        self._item_target = None
        if server.current + 1 >= len(server.items):
            self.mission_done = True
            log.info("vehicle %d: mission complete", self.sysid)
        else:
            server.current += 1
        self._outbox.append(wire.message(self._mission_current(self.last_tick)))
        if self.mission_done:
            last = self._last_nav_point()
            if last is not None:
                self.hold = last  # loiter at the last item
            self.dialect.on_mission_complete(self, self.last_tick)
        return self.mission_done

    def offboard_signal(self, now: float) -> bool:
        """Setpoints within PX4's COM_OF_LOSS_T (1 s): OFFBOARD may be entered."""
        return self.last_setpoint is not None and now - self.last_setpoint <= OFFBOARD_LOSS_S

    # ================================================================ data-link loss

    def _check_link_loss(self, now: float) -> None:
        """PX4's data-link-loss failsafe (COM_DL_LOSS_T, NAV_DLL_ACT)."""
        last = self.last_gcs_heartbeat
        if last is None:
            return  # never had a link: no failsafe (PX4 too)
        lost = now - last > self.tune.dl_loss_s
        if not lost:
            self.link_lost = self.failsafe = False
            return
        if self.link_lost or not (self.armed and self.kin.airborne):
            return
        self.link_lost = True
        self.datalink_losses += 1
        action = self.tune.dll_action
        log.info("vehicle %d: data link lost at %.1f s, action %d", self.sysid, now, action)
        if action == P.DLL_DISABLED:
            return  # carry on (the default)
        self.failsafe = True
        mode = {P.DLL_HOLD: modes.AUTO_LOITER, P.DLL_RETURN: modes.AUTO_RTL}.get(
            action, modes.AUTO_LAND
        )
        self._set_mode(mode, now)
