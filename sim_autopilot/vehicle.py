"""One emulated PX4 vehicle, sans-IO: parsed messages in, messages out.

The fleet hands :meth:`Vehicle.handle` every message its :class:`Link` admitted
and calls :meth:`Vehicle.tick` with the vehicle time; what they return goes
back through the link.  Nothing here reads a clock or a socket: every rate,
timeout and timestamp is vehicle time (``now``, seconds since boot), so a fast
clock runs everything faster.

On the wire it behaves like PX4 SITL (see ``docs/architecture.md`` and
``/work/shared/notes/clients.md``): PX4 heartbeat and modes
(:mod:`sim_autopilot.modes`), PX4's default stream rates, commands answered
with COMMAND_ACK, the mission protocol (:mod:`sim_autopilot.mission_server`),
a small parameter set (:mod:`sim_autopilot.params`), and a point-mass flight
model (:mod:`sim_autopilot.kinematics`).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from mavsearch.geo import GridGeo
from sim_autopilot import kinematics as K
from sim_autopilot import modes
from sim_autopilot import params as P
from sim_autopilot.mission_server import GLOBAL_FRAMES, RELATIVE_FRAMES, MissionItem, MissionServer

log = logging.getLogger("sim_autopilot.vehicle")

FIXED_WING = "fixed-wing"
MULTICOPTER = "multicopter"
VEHICLE_TYPES = (FIXED_WING, MULTICOPTER)
FORCE_DISARM = 21196.0
MAX_ALT_M = 20_000.0  # above home: what a command may ask for
MAX_SPEED_MPS = 1_000.0  # MAV_CMD_COMPONENT_ARM_DISARM param2 magic (PX4)
BATTERY_DRAIN_PER_S = 0.5 / 60.0  # percent per second armed

# PX4's "normal" MAVLink mode stream rates (Hz), mavlink_main.cpp.
DEFAULT_RATES_HZ: dict[int, float] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
}

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)
_PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255  # v1.15.0 release, PX4's encoding
_OK = M.MAV_RESULT_ACCEPTED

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
    cruise_speed_mps: float = 20.0
    altitude_m: float = 100.0  # default takeoff altitude above home
    compid: int = 1
    signing: bool = False  # the link signs; noted in AUTOPILOT_VERSION's custom version
    geo: GridGeo | None = None  # shared local plane; None: one centred on home
    unix_epoch_s: float = 1_800_000_000.0  # SYSTEM_TIME.time_unix_usec at boot
    mission_retry_s: float = 0.25  # PX4's mission protocol timeouts
    mission_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        if self.vehicle_type not in VEHICLE_TYPES:
            raise ValueError(f"vehicle_type must be one of {', '.join(VEHICLE_TYPES)}")
        if not 1 <= self.sysid <= 250:
            raise ValueError(f"sysid must be 1..250, got {self.sysid}")


@dataclass
class _Stream:
    interval_s: float  # <= 0: off
    next_due: float


@dataclass
class _Cmd:
    """A command normalised from COMMAND_LONG or COMMAND_INT."""

    command: int
    p: tuple[float, float, float, float, float, float, float]
    frame: int  # COMMAND_LONG: MAV_FRAME_GLOBAL (altitudes AMSL)
    sender: tuple[int, int]
    msg: M.MAVLink_message


class Vehicle:
    """See the module docstring; the read-only facts below feed the radio and camera."""

    def __init__(self, config: VehicleConfig, now: float) -> None:
        self.config = config
        self.sysid = config.sysid
        self.compid = config.compid
        self.fixed_wing = config.vehicle_type == FIXED_WING
        self.geo = config.geo or GridGeo(config.home_lat, config.home_lon, 1.0)
        self.params = P.ParamStore(
            P.default_params(config.vehicle_type, config.cruise_speed_mps, config.altitude_m)
        )
        self.params.set("MAV_SYS_ID", config.sysid)
        self.command_hooks: dict[int, CommandHook] = {}
        self.tunnel_hook: TunnelHook | None = None
        self.alive = True
        self.armed = False
        self.mode = modes.AUTO_LOITER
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
        self.takeoff_alt = config.altitude_m
        self.battery = 100.0
        self.failsafe = False
        self.last_gcs_heartbeat: float | None = None
        self.boot = now
        self.last_tick = now
        self.mission = MissionServer(
            config.sysid,
            config.compid,
            retry_s=config.mission_retry_s,
            timeout_s=config.mission_timeout_s,
            on_new_mission=self._new_mission,
            on_set_current=self._set_current,
        )
        self.mission_done = False
        self._item_started: float | None = None  # when the current item's loiter began
        self._item_target: tuple[float, float, float] | None = None
        self._mc_climb_out = False
        self._outbox: list[M.MAVLink_message] = []  # events between ticks (ITEM_REACHED ...)
        self._streams = {mid: _Stream(1.0 / hz, now) for mid, hz in DEFAULT_RATES_HZ.items()}
        self._next_due = now
        self._pos_cache: tuple[float, float, float, float] | None = None
        self._builders: dict[int, Callable[[float], M.MAVLink_message]] = {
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
        }
        self._commands: dict[int, Callable[[_Cmd, float], int]] = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: self._cmd_land,
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            M.MAV_CMD_MISSION_START: self._cmd_mission_start,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            M.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
        }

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
        return self.mode.custom_mode

    @property
    def airborne(self) -> bool:
        return self.kin.airborne

    # ================================================================ inputs

    def handle(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        """One message from the ground side -> the replies."""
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
            return self._command(msg, now)
        if kind.startswith("MISSION_"):
            return self.mission.handle(msg, now) + self._drain()
        if kind.startswith("PARAM_"):
            return self._param(msg, kind)
        if kind == "TUNNEL":
            if self.tunnel_hook is not None:
                self.tunnel_hook(msg, now)
            return []
        if kind == "PING":
            if msg.target_system == 0:  # a request, not an answer
                return [
                    M.MAVLink_ping_message(
                        msg.time_usec, msg.seq, msg.get_srcSystem(), msg.get_srcComponent()
                    )
                ]
            return []
        if kind == "SET_MODE":
            mode = modes.decode_custom_mode(int(msg.custom_mode))
            if mode in modes.MODE_NAMES:
                self._set_mode(mode, now)
            return []
        return []

    def tick(self, now: float) -> list[M.MAVLink_message]:
        """Advance to vehicle time ``now``; telemetry and protocol retries that are due."""
        dt = now - self.last_tick
        if dt < 0:
            return []
        self.last_tick = now
        if not self.alive:
            self.kin.step(dt, self.guidance)  # it falls, silently
            return []
        if self.armed:
            self.battery = max(5.0, self.battery - BATTERY_DRAIN_PER_S * dt)
        self._update_guidance(now)
        self.kin.step(dt, self.guidance)
        self._after_step(now)
        self._check_link_loss(now)
        out = self.mission.tick(now)
        out.extend(self._drain())
        if now >= self._next_due:
            out.extend(self._due_streams(now))
        return out

    def kill(self, now: float) -> None:
        """Vehicle failure: motors off, it falls, and it never talks again."""
        if not self.alive:
            return
        log.info("vehicle %d: killed at %.1f s", self.sysid, now)
        self.alive = False
        self.armed = False
        self.guidance = K.Guidance(K.FALL)

    # ================================================================ streams

    def _due_streams(self, now: float) -> list[M.MAVLink_message]:
        out = []
        next_due = math.inf
        for mid, s in self._streams.items():
            if s.interval_s <= 0:
                continue
            if now >= s.next_due:
                out.append(self._builders[mid](now))
                s.next_due += s.interval_s
                if s.next_due <= now:  # at most one per tick: a fast clock drops the backlog
                    s.next_due = now + s.interval_s
            next_due = min(next_due, s.next_due)
        self._next_due = next_due
        return out

    def set_interval(self, msg_id: int, interval_s: float, now: float) -> None:
        """<= 0 disables; the next one is sent at once."""
        s = self._streams.get(msg_id)
        if s is None:
            s = self._streams[msg_id] = _Stream(interval_s, now)
        s.interval_s = interval_s
        s.next_due = now
        self._next_due = now

    def _drain(self) -> list[M.MAVLink_message]:
        out, self._outbox = self._outbox, []
        return out

    # ================================================================ messages

    def _ms(self, now: float) -> int:
        return int((now - self.boot) * 1000) & 0xFFFFFFFF

    def _heartbeat(self, now: float) -> M.MAVLink_message:
        mav_type = M.MAV_TYPE_FIXED_WING if self.fixed_wing else M.MAV_TYPE_QUADROTOR
        if self.failsafe or (not self.armed and self.kin.airborne):
            status = M.MAV_STATE_CRITICAL
        else:
            status = M.MAV_STATE_ACTIVE if self.armed else M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(
            mav_type,
            M.MAV_AUTOPILOT_PX4,
            modes.base_mode(self.mode, self.armed),
            self.mode.custom_mode,
            status,
            3,
        )

    def _velocity(self) -> tuple[float, float, float]:
        kin = self.kin
        return kin.speed * math.cos(kin.yaw), kin.speed * math.sin(kin.yaw), -kin.climb  # NED

    def _global_position_int(self, now: float) -> M.MAVLink_message:
        lat, lon, _, _ = self._position()
        vn, ve, vd = self._velocity()
        return M.MAVLink_global_position_int_message(
            self._ms(now),
            round(lat * 1e7),
            round(lon * 1e7),
            round(self.alt_amsl_m * 1000),
            round(self.kin.alt * 1000),
            _i16(vn * 100),
            _i16(ve * 100),
            _i16(vd * 100),
            round(self.heading_deg * 100) % 36000,
        )

    def _attitude(self, now: float) -> M.MAVLink_message:
        kin = self.kin
        yaw = K.wrap_pi(kin.yaw)
        return M.MAVLink_attitude_message(
            self._ms(now), kin.roll, kin.pitch, yaw, 0.0, 0.0, kin.yaw_rate
        )

    def _sys_status(self, now: float) -> M.MAVLink_message:
        return M.MAVLink_sys_status_message(
            _SENSORS,
            _SENSORS,
            _SENSORS,
            200,
            self._voltage_mv(),
            1000 if self.armed else 100,
            round(self.battery),
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def _voltage_mv(self) -> int:
        return round(4 * (3.5 + 0.7 * self.battery / 100.0) * 1000)  # 4S pack

    def _vfr_hud(self, now: float) -> M.MAVLink_message:
        kin = self.kin
        throttle = 0 if not self.armed else (60 if kin.airborne else 10)
        return M.MAVLink_vfr_hud_message(
            kin.speed,
            kin.speed,
            round(self.heading_deg) % 360,
            throttle,
            self.alt_amsl_m,
            kin.climb,
        )

    def _battery_status(self, now: float) -> M.MAVLink_message:
        cell = self._voltage_mv() // 4
        voltages = [cell] * 4 + [65535] * 6
        return M.MAVLink_battery_status_message(
            0,
            M.MAV_BATTERY_FUNCTION_ALL,
            M.MAV_BATTERY_TYPE_LIPO,
            32767,
            voltages,
            1000 if self.armed else 100,
            -1,
            -1,
            round(self.battery),
            0,
            M.MAV_BATTERY_CHARGE_STATE_OK,
            [0, 0, 0, 0],
            0,
            0,
        )

    def _landed_state(self) -> int:
        if not self.kin.airborne:
            return M.MAV_LANDED_STATE_ON_GROUND
        if self.guidance.kind == K.TAKEOFF:
            return M.MAV_LANDED_STATE_TAKEOFF
        if self.guidance.kind == K.LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _extended_sys_state(self, now: float) -> M.MAVLink_message:
        return M.MAVLink_extended_sys_state_message(
            M.MAV_VTOL_STATE_UNDEFINED, self._landed_state()
        )

    def _home_position(self, now: float) -> M.MAVLink_message:
        x, y = self.home_e - self.home_e, self.home_n - self.home_n
        return M.MAVLink_home_position_message(
            round(self.home_lat * 1e7),
            round(self.home_lon * 1e7),
            round(self.home_alt * 1000),
            x,
            y,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int((now - self.boot) * 1e6),
        )

    def _system_time(self, now: float) -> M.MAVLink_message:
        return M.MAVLink_system_time_message(
            int((self.config.unix_epoch_s + now) * 1e6), self._ms(now)
        )

    def _mission_current(self, now: float) -> M.MAVLink_message:
        items = self.mission.items
        if not items:
            state = M.MISSION_STATE_NO_MISSION
        elif self.mission_done:
            state = M.MISSION_STATE_COMPLETE
        elif self.mode == modes.AUTO_MISSION and self.armed:
            state = M.MISSION_STATE_ACTIVE
        else:
            state = M.MISSION_STATE_NOT_STARTED
        return M.MAVLink_mission_current_message(
            self.mission.current, len(items), state, 1 if self.mode == modes.AUTO_MISSION else 0
        )

    def _gps_raw_int(self, now: float) -> M.MAVLink_message:
        lat, lon, _, _ = self._position()
        alt = round(self.alt_amsl_m * 1000)
        return M.MAVLink_gps_raw_int_message(
            int((now - self.boot) * 1e6),
            M.GPS_FIX_TYPE_3D_FIX,
            round(lat * 1e7),
            round(lon * 1e7),
            alt,
            70,
            100,
            min(round(self.kin.speed * 100), 65535),
            round(self.heading_deg * 100) % 36000,
            12,
            alt,
            500,
            800,
            100,
            0,
            0,
        )

    def _autopilot_version(self, now: float) -> M.MAVLink_message:
        custom = b"signed\0\0" if self.config.signing else b"\0" * 8
        return M.MAVLink_autopilot_version_message(
            _CAPABILITIES,
            _PX4_VERSION,
            _PX4_VERSION,
            0,
            0,
            list(custom),
            [0] * 8,
            [0] * 8,
            0x26AC,
            0x0011,
            0x5000 + self.sysid,
            [0] * 18,
        )

    # ================================================================ commands

    def _command(self, msg: M.MAVLink_message, now: float) -> list[M.MAVLink_message]:
        sender = (msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_type() == "COMMAND_INT":
            glob = msg.frame in GLOBAL_FRAMES
            x = msg.x / 1e7 if glob else float(msg.x)
            y = msg.y / 1e7 if glob else float(msg.y)
            cmd = _Cmd(
                msg.command,
                (msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z),
                msg.frame,
                sender,
                msg,
            )
        else:
            cmd = _Cmd(
                msg.command,
                (
                    msg.param1,
                    msg.param2,
                    msg.param3,
                    msg.param4,
                    msg.param5,
                    msg.param6,
                    msg.param7,
                ),
                M.MAV_FRAME_GLOBAL,
                sender,
                msg,
            )
        hook = self.command_hooks.get(cmd.command)
        extra: list[M.MAVLink_message] = []
        if hook is not None:
            result = hook(msg, now)
        elif cmd.command in self._commands:
            try:
                result = self._commands[cmd.command](cmd, now)
            except _Reply as reply:  # a command that answers with a message after its ACK
                result, extra = reply.result, reply.messages
        else:
            result = M.MAV_RESULT_UNSUPPORTED
        log.debug("vehicle %d: command %d -> %d", self.sysid, cmd.command, result)
        ack = M.MAVLink_command_ack_message(cmd.command, result, 0, 0, sender[0], sender[1])
        return [ack, *extra, *self._drain()]

    def _cmd_arm(self, c: _Cmd, now: float) -> int:
        if c.p[0] == 1.0:
            if not self.armed:
                self.armed = True
                self.mission_done = False
                self._announce(now)
                log.info("vehicle %d: armed at %.1f s", self.sysid, now)
            return _OK
        if c.p[0] == 0.0:
            if self.kin.airborne and c.p[1] != FORCE_DISARM:
                return M.MAV_RESULT_DENIED  # PX4 refuses to disarm in flight
            self.armed = False
            self._announce(now)
            return _OK
        return M.MAV_RESULT_DENIED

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

    def _cmd_takeoff(self, c: _Cmd, now: float) -> int:
        if not self.armed:
            return M.MAV_RESULT_DENIED
        self.takeoff_alt = self._alt_rel(c.p[6], c.frame, self.params["MIS_TAKEOFF_ALT"])
        self._set_mode(modes.AUTO_TAKEOFF, now)
        return _OK

    def _cmd_land(self, c: _Cmd, now: float) -> int:
        self._set_mode(modes.AUTO_LAND, now)
        lat, lon = c.p[4], c.p[5]
        if _valid_latlon(lat, lon) and not (lat == 0 and lon == 0):
            e, n = self.geo.latlon_to_metres(lat, lon)
            self.hold = (e, n, 0.0)
        return _OK

    def _cmd_rtl(self, c: _Cmd, now: float) -> int:
        self._set_mode(modes.AUTO_RTL, now)
        return _OK

    def _cmd_mission_start(self, c: _Cmd, now: float) -> int:
        items = self.mission.items
        if not items:
            return M.MAV_RESULT_DENIED
        first = c.p[0]
        if math.isfinite(first) and 0 < first < len(items):
            self.mission.set_current(int(first))
        self._set_mode(modes.AUTO_MISSION, now)
        return _OK

    def _cmd_set_mode(self, c: _Cmd, now: float) -> int:
        base = c.p[0]
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED  # PX4 modes only exist as custom modes
        mode = modes.from_set_mode(c.p[1], c.p[2])
        if mode is None:
            return M.MAV_RESULT_DENIED
        if mode == modes.AUTO_MISSION and not self.mission.items:
            return M.MAV_RESULT_DENIED
        self._set_mode(mode, now)
        return _OK

    def _cmd_reposition(self, c: _Cmd, now: float) -> int:
        lat, lon = c.p[4], c.p[5]
        kin = self.kin
        if math.isfinite(lat) and math.isfinite(lon):
            if not _valid_latlon(lat, lon):
                return M.MAV_RESULT_DENIED
            e, n = self.geo.latlon_to_metres(lat, lon)
        else:
            e, n = kin.east, kin.north
        alt = self._alt_rel(c.p[6], c.frame, kin.alt if kin.airborne else self.takeoff_alt)
        speed = c.p[0]
        if math.isfinite(speed) and speed > 0:
            self.speed_cmd = min(speed, MAX_SPEED_MPS)
        self._set_mode(modes.AUTO_LOITER, now)
        self.hold = (e, n, alt)
        return _OK

    def _cmd_change_speed(self, c: _Cmd, now: float) -> int:
        return _OK if self._change_speed(c.p[1]) else M.MAV_RESULT_DENIED

    def _change_speed(self, speed: float) -> bool:
        if not math.isfinite(speed) or speed == -1.0:
            return True  # "no change"
        if speed == -2.0:
            self.speed_cmd = None  # back to the parameter
            return True
        if speed <= 0:
            return False
        self.speed_cmd = min(speed, MAX_SPEED_MPS)
        return True

    def _cmd_set_mission_current(self, c: _Cmd, now: float) -> int:
        seq = c.p[0]
        if not math.isfinite(seq) or not 0 <= seq < len(self.mission.items):
            return M.MAV_RESULT_DENIED
        self._outbox.extend(self.mission.set_current(int(seq)))
        return _OK

    def _cmd_set_home(self, c: _Cmd, now: float) -> int:
        if c.p[0] == 1.0:
            self.home_lat, self.home_lon = self.lat, self.lon
            self.home_alt = self.alt_amsl_m
        else:
            lat, lon, alt = c.p[4], c.p[5], c.p[6]
            if not _valid_latlon(lat, lon) or not -1000.0 <= alt <= 20_000.0:
                return M.MAV_RESULT_DENIED
            self.home_lat, self.home_lon, self.home_alt = lat, lon, alt
        self.home_e, self.home_n = self.geo.latlon_to_metres(self.home_lat, self.home_lon)
        self._outbox.append(self._home_position(now))
        return _OK

    def _cmd_set_interval(self, c: _Cmd, now: float) -> int:
        msg_id, interval_us = c.p[0], c.p[1]
        if not math.isfinite(msg_id) or int(msg_id) not in self._builders:
            return M.MAV_RESULT_DENIED
        mid = int(msg_id)
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_DENIED  # on request only
        if not math.isfinite(interval_us) or interval_us == 0:
            hz = DEFAULT_RATES_HZ.get(mid, 0.0)
            interval = 1.0 / hz if hz else -1.0
        elif interval_us < 0:
            interval = -1.0
        else:
            interval = min(interval_us, 2**31 - 1) / 1e6  # MESSAGE_INTERVAL's int32
        self.set_interval(mid, interval, now)
        return _OK

    def _cmd_get_interval(self, c: _Cmd, now: float) -> int:
        msg_id = c.p[0]
        if not math.isfinite(msg_id) or int(msg_id) not in self._builders:
            return M.MAV_RESULT_DENIED
        s = self._streams.get(int(msg_id))
        us = -1 if s is None or s.interval_s <= 0 else round(s.interval_s * 1e6)
        raise _Reply(_OK, [M.MAVLink_message_interval_message(int(msg_id), us)])

    def _cmd_request_message(self, c: _Cmd, now: float) -> int:
        msg_id = c.p[0]
        if not math.isfinite(msg_id) or int(msg_id) not in self._builders:
            return M.MAV_RESULT_DENIED
        raise _Reply(_OK, [self._builders[int(msg_id)](now)])

    def _cmd_capabilities(self, c: _Cmd, now: float) -> int:
        raise _Reply(_OK, [self._autopilot_version(now)])

    def _cmd_get_home(self, c: _Cmd, now: float) -> int:
        raise _Reply(_OK, [self._home_position(now)])

    # ================================================================ params

    def _param(self, msg: M.MAVLink_message, kind: str) -> list[M.MAVLink_message]:
        store = self.params
        if kind == "PARAM_REQUEST_LIST":
            return store.all_messages()
        if kind == "PARAM_REQUEST_READ":
            name = (
                store.name_at(msg.param_index)
                if msg.param_index >= 0
                else _param_name(msg.param_id)
            )
            if name is None or store.type_of(name) is None:
                return []
            return [store.value_message(name)]
        if kind == "PARAM_SET":
            name = _param_name(msg.param_id)
            ptype = store.type_of(name)
            if ptype is None:
                return []  # PX4 ignores unknown names
            # The type is ours, not the sender's: PX4 decodes by its own type.
            if not store.set(name, P.decode(msg.param_value, ptype)):
                return [store.value_message(name)]
            self._params_changed()
            return [store.value_message(name)]
        return []

    def _params_changed(self) -> None:
        self.kin.limits = self._limits()

    def _limits(self) -> K.Limits:
        if self.fixed_wing:
            return K.Limits(
                True,
                math.radians(self.params["FW_R_LIM"]),
                self.params["FW_T_CLMB_MAX"],
                self.params["FW_T_SINK_MAX"],
                accel_mps2=max(3.0, 0.1 * self._cruise()),
            )
        return K.Limits(
            False,
            climb_mps=self.params["MPC_Z_VEL_MAX_UP"],
            sink_mps=self.params["MPC_Z_VEL_MAX_DN"],
            accel_mps2=max(2.0, 0.2 * self._cruise()),
        )

    def _cruise(self) -> float:
        if self.speed_cmd is not None:
            speed = self.speed_cmd
            if self.fixed_wing:
                speed = min(max(speed, self.params["FW_AIRSPD_MIN"]), self.params["FW_AIRSPD_MAX"])
            return speed
        return self.params["FW_AIRSPD_TRIM"] if self.fixed_wing else self.params["MPC_XY_CRUISE"]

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
            if self.mission_done:  # starting a finished mission flies it again
                self.mission_done = False
                self.mission.current = 0
        self.mode = mode
        self._announce(now)

    def _announce(self, now: float) -> None:
        """A mode or arming change goes out in the next tick's heartbeat, not a second later."""
        self._streams[M.MAVLINK_MSG_ID_HEARTBEAT].next_due = now
        self._next_due = now

    def _new_mission(self, items: list[MissionItem]) -> None:
        # In flight the vehicle flies on to the new current item (seq 0): no stall.
        self.mission_done = False
        self._item_started = None
        self._item_target = None
        s = self._streams[M.MAVLINK_MSG_ID_MISSION_CURRENT]
        s.next_due = self._next_due = self.last_tick

    def _set_current(self, seq: int) -> list[M.MAVLink_message]:
        self.mission_done = False
        self._item_started = None
        self._item_target = None
        return [self._mission_current(self.last_tick)]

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
        g.radius = self.params["NAV_LOITER_RAD"]
        g.clockwise = True
        mode = self.mode
        if mode == modes.AUTO_MISSION and self.mission.items and not self.mission_done:
            self._mission_guidance(now)
        elif mode == modes.AUTO_TAKEOFF:
            g.kind, g.east, g.north, g.alt = K.TAKEOFF, kin.east, kin.north, self.takeoff_alt
        elif mode == modes.AUTO_RTL:
            alt = max(kin.alt, self.params["RTL_RETURN_ALT"])
            g.kind, g.east, g.north, g.alt = K.GOTO, self.home_e, self.home_n, alt
            if kin.airborne and kin.reached(self.home_e, self.home_n, self.params["NAV_ACC_RAD"]):
                g.kind = K.LOITER if self.fixed_wing else K.LAND
        elif mode == modes.AUTO_LAND:
            g.kind, g.east, g.north, g.alt = K.LAND, self.hold[0], self.hold[1], 0.0
        else:
            # Hold / loiter at the hold point (also the manual modes: no sticks here).
            g.kind, g.east, g.north, g.alt = K.LOITER, *self.hold
            if mode == modes.AUTO_MISSION:  # finished or empty: loiter at the last item
                last = self._last_nav_point()
                if last is not None:
                    g.east, g.north, g.alt = last
        if (
            not kin.airborne
            and g.kind not in (K.TAKEOFF, K.GOTO)
            and not (mode == modes.AUTO_MISSION and not self.mission_done)
        ):
            g.kind = K.GROUND  # Hold on the ground stays on the ground
        self._multicopter_climb_out(g)

    def _multicopter_climb_out(self, g: K.Guidance) -> None:
        """A multicopter leaving the ground climbs vertically before it goes anywhere."""
        if self.fixed_wing:
            return
        kin = self.kin
        if not kin.airborne and g.kind in (K.GOTO, K.LOITER) and g.alt > 0.5:
            self._mc_climb_out = True
        if self._mc_climb_out:
            target = min(g.alt, max(self.params["MIS_TAKEOFF_ALT"], 1.0))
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
            if item.command in (
                M.MAV_CMD_DO_CHANGE_SPEED,
                M.MAV_CMD_IMAGE_START_CAPTURE,
                M.MAV_CMD_IMAGE_STOP_CAPTURE,
            ):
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
        return self.params["NAV_ACC_RAD"]

    def _after_step(self, now: float) -> None:
        """Progress that depends on where the step took us."""
        kin = self.kin
        if self.mode == modes.AUTO_TAKEOFF and kin.airborne and kin.alt >= self.takeoff_alt - 1.0:
            self._set_mode(modes.AUTO_LOITER, now)  # PX4: takeoff ends in Hold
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
        on_station = kin.distance_to(e, n) <= max(radius * 1.2, self.params["NAV_ACC_RAD"] + radius)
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
        self._outbox.append(self._mission_current(self.last_tick))
        return self.mission_done

    # ================================================================ data-link loss

    def _check_link_loss(self, now: float) -> None:
        """PX4's data-link-loss failsafe (COM_DL_LOSS_T, NAV_DLL_ACT)."""
        last = self.last_gcs_heartbeat
        if last is None:
            return  # never had a link: no failsafe (PX4 too)
        lost = now - last > self.params["COM_DL_LOSS_T"]
        if not lost:
            self.failsafe = False
            return
        if self.failsafe or not (self.armed and self.kin.airborne):
            return
        action = int(self.params["NAV_DLL_ACT"])
        if action == P.DLL_DISABLED:
            return  # carry on (the default)
        self.failsafe = True
        log.info("vehicle %d: data link lost at %.1f s, action %d", self.sysid, now, action)
        mode = {P.DLL_HOLD: modes.AUTO_LOITER, P.DLL_RETURN: modes.AUTO_RTL}.get(
            action, modes.AUTO_LAND
        )
        self._set_mode(mode, now)


class _Reply(Exception):  # control flow: a command that answers with a message
    def __init__(self, result: int, messages: list[M.MAVLink_message]) -> None:
        self.result = result
        self.messages = messages


def _i16(v: float) -> int:
    """Clamp to an int16 wire field (cm/s fields overflow above 327 m/s)."""
    return max(-32768, min(32767, round(v)))


def _valid_latlon(lat: float, lon: float) -> bool:
    return -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0  # False for NaN too


def _param_name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
