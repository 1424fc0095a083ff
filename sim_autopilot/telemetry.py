"""What a vehicle streams, and when: PX4's telemetry messages and their rates.

The builders are plain functions of the facts each message carries (the
:class:`~sim_autopilot.vehicle.Vehicle` gathers them); :class:`StreamSchedule`
decides which streams are due at a vehicle time.  A streamed message is built
as its type and constructor arguments (:data:`sim_autopilot.wire.Fields`), so
the link packs it from precompiled structs without a pymavlink object;
``wire.message`` makes the object where one is wanted.  Times are vehicle time:
``time_boot_ms`` and ``time_usec`` are counted from boot.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as M

from sim_autopilot import kinematics as K
from sim_autopilot import wire
from sim_autopilot.wire import Fields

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
_AP_VERSION = (4 << 24) | (7 << 16) | (0 << 8) | 0  # 4.7.0-dev (FIRMWARE_VERSION_TYPE_DEV = 0)


# ================================================================ schedule


# At most this many messages of one stream per tick.  The fleet's tick is at
# most 0.5 s of vehicle time up to 250x (fleet.MAX_VEHICLE_STEP_S), so every
# default rate (15 Hz the fastest) is kept up to there while the loop keeps up;
# beyond, the fastest streams are thinned rather than flooding the ground side.
MAX_BURST = 8


@dataclass
class _Stream:
    interval_s: float  # <= 0: off
    next_due: float


class StreamSchedule:
    """Message id -> interval; which are due.  ``next_due`` lets a tick skip the scan.

    The streams wait in a heap of (due, message id), so a tick looks only at those
    due (one or two of eleven at real time); an entry whose stream was rescheduled
    since (``send_now``, ``set_interval``) is stale and dropped when it comes up."""

    def __init__(self, now: float, rates_hz: dict[int, float] | None = None) -> None:
        rates = DEFAULT_RATES_HZ if rates_hz is None else rates_hz
        self._streams = {mid: _Stream(1.0 / hz, now) for mid, hz in rates.items()}
        self._order = {mid: i for i, mid in enumerate(self._streams)}  # output order
        self._heap = [(now, self._order[mid], mid) for mid in self._streams]
        heapq.heapify(self._heap)
        self.next_due = now

    def due(self, now: float) -> list[int]:
        """The streams due at ``now``, each rescheduled; a stream appears once per
        interval that has passed, up to MAX_BURST, so that a tick longer than the
        interval (a fast clock) keeps the rate in vehicle time.  In the order the
        streams were set up, as a scan of all of them gives."""
        heap = self._heap
        streams = self._streams
        due: list[tuple[int, int, int]] = []  # (order, message id, count)
        while heap and heap[0][0] <= now:
            t, order, mid = heapq.heappop(heap)
            s = streams[mid]
            if t != s.next_due or s.interval_s <= 0:
                continue  # stale: rescheduled or switched off since
            n = min(MAX_BURST, 1 + int((now - s.next_due) / s.interval_s))
            due.append((order, mid, n))
            s.next_due += n * s.interval_s
            if s.next_due <= now:  # beyond the burst the backlog is dropped
                s.next_due = now + s.interval_s
            heapq.heappush(heap, (s.next_due, order, mid))
        self._settle()
        if len(due) > 1:
            due.sort()
        out: list[int] = []
        for _, mid, n in due:
            if n == 1:
                out.append(mid)
            else:
                out.extend([mid] * n)
        return out

    def _settle(self) -> None:
        """Drop stale entries on top (they would only wake the vehicle for nothing)."""
        heap, streams = self._heap, self._streams
        while heap:
            t, _, mid = heap[0]
            s = streams[mid]
            if t == s.next_due and s.interval_s > 0:
                break
            heapq.heappop(heap)
        self.next_due = heap[0][0] if heap else math.inf

    def set_interval(self, msg_id: int, interval_s: float, now: float) -> None:
        """<= 0 disables; the next one is sent at once."""
        s = self._streams.get(msg_id)
        if s is None:
            s = self._streams[msg_id] = _Stream(interval_s, now)
            self._order[msg_id] = len(self._order)
        s.interval_s = interval_s
        if interval_s <= 0:
            self._settle()
        self.send_now(msg_id, now)

    def send_now(self, msg_id: int, now: float) -> None:
        """The stream's next message goes out at ``now`` (e.g. a mode change's heartbeat)."""
        s = self._streams.get(msg_id)
        if s is None or s.interval_s <= 0:
            return  # an autopilot that does not stream it
        s.next_due = now
        heapq.heappush(self._heap, (now, self._order[msg_id], msg_id))
        self.next_due = min(self.next_due, now)

    def interval_s(self, msg_id: int) -> float | None:
        """None for a stream that was never set up; <= 0 when off."""
        s = self._streams.get(msg_id)
        return None if s is None else s.interval_s


# ================================================================ messages

_HEARTBEAT = wire.message_type(M.MAVLink_heartbeat_message)
_GLOBAL_POSITION_INT = wire.message_type(M.MAVLink_global_position_int_message)
_ATTITUDE = wire.message_type(M.MAVLink_attitude_message)
_SYS_STATUS = wire.message_type(M.MAVLink_sys_status_message)
_VFR_HUD = wire.message_type(M.MAVLink_vfr_hud_message)
_BATTERY_STATUS = wire.message_type(M.MAVLink_battery_status_message)
_EXTENDED_SYS_STATE = wire.message_type(M.MAVLink_extended_sys_state_message)
_HOME_POSITION = wire.message_type(M.MAVLink_home_position_message)
_SYSTEM_TIME = wire.message_type(M.MAVLink_system_time_message)
_MISSION_CURRENT = wire.message_type(M.MAVLink_mission_current_message)
_GPS_RAW_INT = wire.message_type(M.MAVLink_gps_raw_int_message)


def time_boot_ms(now: float, boot: float) -> int:
    return int((now - boot) * 1000) & 0xFFFFFFFF


def heartbeat(
    fixed_wing: bool,
    autopilot: int,
    base_mode: int,
    custom_mode: int,
    armed: bool,
    airborne: bool,
    failsafe: bool,
) -> Fields:
    mav_type = M.MAV_TYPE_FIXED_WING if fixed_wing else M.MAV_TYPE_QUADROTOR
    if failsafe or (not armed and airborne):
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if armed else M.MAV_STATE_STANDBY
    return _HEARTBEAT, (
        mav_type,
        autopilot,
        base_mode,
        custom_mode,
        status,
        3,
    )


def global_position_int(
    ms: int, lat: float, lon: float, alt_amsl_m: float, heading_deg: float, kin: K.Kinematics
) -> Fields:
    vn, ve, vd = kin.speed * math.cos(kin.yaw), kin.speed * math.sin(kin.yaw), -kin.climb  # NED
    return _GLOBAL_POSITION_INT, (
        ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt_amsl_m * 1000),
        round(kin.alt * 1000),
        clamp_i16(vn * 100),
        clamp_i16(ve * 100),
        clamp_i16(vd * 100),
        round(heading_deg * 100) % 36000,
    )


def attitude(ms: int, kin: K.Kinematics) -> Fields:
    yaw = K.wrap_pi(kin.yaw)
    return _ATTITUDE, (ms, kin.roll, kin.pitch, yaw, 0.0, 0.0, kin.yaw_rate)


def sys_status(armed: bool, battery_pct: float) -> Fields:
    return _SYS_STATUS, (
        _SENSORS,
        _SENSORS,
        _SENSORS,
        200,
        _voltage_mv(battery_pct),
        1000 if armed else 100,
        round(battery_pct),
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


def _voltage_mv(battery_pct: float) -> int:
    return round(4 * (3.5 + 0.7 * battery_pct / 100.0) * 1000)  # 4S pack


def vfr_hud(
    armed: bool, alt_amsl_m: float, heading_deg: float, kin: K.Kinematics
) -> Fields:
    throttle = 0 if not armed else (60 if kin.airborne else 10)
    return _VFR_HUD, (
        kin.speed,
        kin.speed,
        round(heading_deg) % 360,
        throttle,
        alt_amsl_m,
        kin.climb,
    )


def battery_status(armed: bool, battery_pct: float) -> Fields:
    cell = _voltage_mv(battery_pct) // 4
    voltages = [cell] * 4 + [65535] * 6
    return _BATTERY_STATUS, (
        0,
        M.MAV_BATTERY_FUNCTION_ALL,
        M.MAV_BATTERY_TYPE_LIPO,
        32767,
        voltages,
        1000 if armed else 100,
        -1,
        -1,
        round(battery_pct),
        0,
        M.MAV_BATTERY_CHARGE_STATE_OK,
        [0, 0, 0, 0],
        0,
        0,
    )


def extended_sys_state(airborne: bool, guidance_kind: str) -> Fields:
    if not airborne:
        landed = M.MAV_LANDED_STATE_ON_GROUND
    elif guidance_kind == K.TAKEOFF:
        landed = M.MAV_LANDED_STATE_TAKEOFF
    elif guidance_kind == K.LAND:
        landed = M.MAV_LANDED_STATE_LANDING
    else:
        landed = M.MAV_LANDED_STATE_IN_AIR
    return _EXTENDED_SYS_STATE, (M.MAV_VTOL_STATE_UNDEFINED, landed)


def home_position(lat: float, lon: float, alt_amsl_m: float, usec: int) -> Fields:
    """Home in the local frame is the origin (x = y = z = 0)."""
    return _HOME_POSITION, (
        round(lat * 1e7),
        round(lon * 1e7),
        round(alt_amsl_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        usec,
    )


def system_time(unix_usec: int, ms: int) -> Fields:
    return _SYSTEM_TIME, (unix_usec, ms)


def mission_current(
    current: int, total: int, has_mission: bool, done: bool, in_mission_mode: bool, armed: bool
) -> Fields:
    if not has_mission:
        state = M.MISSION_STATE_NO_MISSION
    elif done:
        state = M.MISSION_STATE_COMPLETE
    elif in_mission_mode and armed:
        state = M.MISSION_STATE_ACTIVE
    else:
        state = M.MISSION_STATE_NOT_STARTED
    return _MISSION_CURRENT, (current, total, state, int(in_mission_mode))


def gps_raw_int(
    usec: int,
    lat: float,
    lon: float,
    alt_amsl_m: float,
    speed_mps: float,
    heading_deg: float,
    fix: bool = True,
) -> Fields:
    alt = round(alt_amsl_m * 1000)
    return _GPS_RAW_INT, (
        usec,
        M.GPS_FIX_TYPE_3D_FIX if fix else M.GPS_FIX_TYPE_NO_FIX,
        round(lat * 1e7),
        round(lon * 1e7),
        alt,
        70,
        100,
        min(round(speed_mps * 100), 65535),
        round(heading_deg * 100) % 36000,
        12,
        alt,
        500,
        800,
        100,
        0,
        0,
    )


def autopilot_version(sysid: int, signing: bool, ardupilot: bool = False) -> M.MAVLink_message:
    """``flight_custom_version`` says "signed" when the link signs.  ArduPilot
    casts integer parameters to float instead of sending them bytewise."""
    custom = b"signed\0\0" if signing else b"\0" * 8
    caps, version = _CAPABILITIES, _PX4_VERSION
    if ardupilot:
        caps = (caps & ~M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE) | (
            M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
        )
        version = _AP_VERSION
    return M.MAVLink_autopilot_version_message(
        caps,
        version,
        version,
        0,
        0,
        list(custom),
        [0] * 8,
        [0] * 8,
        0x26AC,
        0x0011,
        0x5000 + sysid,
        [0] * 18,
    )


def clamp_i16(v: float) -> int:
    """Clamp to an int16 wire field (cm/s fields overflow above 327 m/s)."""
    return max(-32768, min(32767, round(v)))
