"""Autopilot personalities: what PX4 and ArduPilot do differently on the wire.

The vehicle (:mod:`sim_autopilot.vehicle`) flies one behaviour model, in PX4's
mode terms (:mod:`sim_autopilot.modes`); a :class:`Personality` says how that
looks and answers as a given autopilot: HEARTBEAT (autopilot id, mode numbers),
parameters and what they tune, the mission protocol's flavour, mission start
and end, command rules (pre-arm, take-off, NaN) and streams.  One object per
vehicle; it keeps the little state that is the autopilot's own (the ArduPilot
mode number asked for, EKF readiness).  See ``docs/emulator.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import ardupilotmega as APM
from pymavlink.dialects.v20 import common as M

from sim_autopilot import modes
from sim_autopilot import params as P
from sim_autopilot import telemetry as T

if TYPE_CHECKING:
    from sim_autopilot.commands import Command
    from sim_autopilot.mission_server import MissionItem
    from sim_autopilot.vehicle import Vehicle

PX4 = "px4"
ARDUPILOT = "ardupilot"
AUTOPILOTS = (PX4, ARDUPILOT)

MISSION_READY_S = 1.0  # PX4: the navigator validates a new mission for about a second
EKF_READY_S = 6.0  # ArduPilot SITL: vehicle seconds from boot to a position estimate
NO_MISSION_TOTAL = 65535  # PX4's MISSION_CURRENT.total before any mission


@dataclass
class Tuning:
    """What the flight model needs from the parameters (m, m/s, s, rad)."""

    cruise_mps: float
    min_mps: float  # fixed-wing airspeed floor (0 for multicopters)
    max_mps: float  # airspeed or horizontal speed ceiling
    climb_mps: float
    sink_mps: float
    bank_rad: float
    takeoff_alt_m: float
    takeoff_climb_mps: float  # multicopter take-off climb rate
    acceptance_m: float
    loiter_radius_m: float
    rtl_alt_m: float
    dl_loss_s: float
    dll_action: int


class Personality:
    """PX4 (the default).  ``strict`` adds the PX4 behaviours some clients cannot
    take yet: legacy MISSION_REQUEST until the client sends MISSION_ITEM_INT, a
    mission not startable for MISSION_READY_S after its ACK, and SET_CURRENT onto
    a DO item running it at once."""

    name = PX4
    autopilot = M.MAV_AUTOPILOT_PX4
    item0_is_home = False
    first_item = 0
    sysid_param = "MAV_SYS_ID"

    def __init__(self, vehicle_type: str, strict: bool = False) -> None:
        self.fixed_wing = vehicle_type == "fixed-wing"
        self.strict = strict
        self.armed_at: float | None = None  # vehicle time of the last arming
        self.flew_since_arming = False

    # ------------------------------------------------------------ parameters

    def default_params(self, cruise: float | None, altitude: float | None) -> list[P.Param]:
        """PX4's defaults; a scenario's speed and altitude (the airframe it
        describes) replace the cruise speed and take-off altitude and widen the
        ceilings to admit them."""
        return P.px4_params(self.fixed_wing, cruise, altitude)

    def tuning(self, p: P.ParamStore) -> Tuning:
        fw = self.fixed_wing
        return Tuning(
            cruise_mps=p["FW_AIRSPD_TRIM"] if fw else p["MPC_XY_CRUISE"],
            min_mps=p["FW_AIRSPD_MIN"] if fw else 0.0,
            max_mps=p["FW_AIRSPD_MAX"] if fw else p["MPC_XY_VEL_MAX"],
            climb_mps=p["FW_T_CLMB_MAX"] if fw else p["MPC_Z_VEL_MAX_UP"],
            sink_mps=p["FW_T_SINK_MAX"] if fw else p["MPC_Z_VEL_MAX_DN"],
            bank_rad=math.radians(p["FW_R_LIM"]),
            takeoff_alt_m=p["MIS_TAKEOFF_ALT"],
            takeoff_climb_mps=p["MPC_TKO_SPEED"],
            acceptance_m=p["NAV_ACC_RAD"],
            loiter_radius_m=p["NAV_LOITER_RAD"],
            rtl_alt_m=p["RTL_RETURN_ALT"],
            dl_loss_s=p["COM_DL_LOSS_T"],
            dll_action=int(p["NAV_DLL_ACT"]),
        )

    # ------------------------------------------------------------ modes

    boot_mode = modes.AUTO_LOITER

    def custom_mode(self, mode: modes.Px4Mode) -> int:
        return mode.custom_mode

    def base_mode(self, mode: modes.Px4Mode, armed: bool) -> int:
        return modes.base_mode(mode, armed)

    def requested_mode(self, base: float, main: float, sub: float) -> modes.Px4Mode | None:
        """DO_SET_MODE's params -> the mode, None if there is no such mode."""
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None  # PX4 modes only exist as custom modes
        return modes.from_set_mode(main, sub)

    def set_mode_params(self, base_mode: int, custom_mode: int) -> tuple[float, float, float]:
        """SET_MODE (11) -> DO_SET_MODE params."""
        mode = modes.decode_custom_mode(custom_mode)
        return float(base_mode), float(mode.main), float(mode.sub)

    # ------------------------------------------------------------ mission

    @property
    def int_mode_at_boot(self) -> bool:
        """PX4 starts with ``_int_mode`` false (asks with the legacy request)."""
        return not self.strict

    legacy_requests_only = False  # ArduPilot: always MISSION_REQUEST
    int_frames_need_int_mode = True  # PX4: frames 5/6 only in int mode
    legacy_item_warning: str | None = None
    # A transfer that times out: ArduPilot ACKs OPERATION_CANCELLED, PX4 goes idle with
    # only "Operation timeout" (mavlink_mission.cpp), so the client hears of it from the
    # MAV_MISSION_ERROR its next item draws.
    transfer_timeout_acks = False

    def mission_current_total(self, count: int, uploaded: bool) -> int:
        return count if uploaded else NO_MISSION_TOTAL

    def on_new_mission(self, v: Vehicle, now: float) -> None:
        """A mission accepted: PX4 flies on to its first item at once (in AUTO.MISSION)."""
        v.mission_done = False
        v.mission_ready_at = now + MISSION_READY_S if self.strict else now

    def on_set_current(self, v: Vehicle, now: float) -> bool:
        """MISSION_SET_CURRENT; True when the vehicle should run DO items at once."""
        v.mission_done = False
        return self.strict and v.mode == modes.AUTO_MISSION

    def restart_index(self, v: Vehicle) -> int:
        return self.first_item

    def on_mission_complete(self, v: Vehicle, now: float) -> None:
        """PX4 loiters at the last item."""

    def may_leave_ground(self, v: Vehicle, item: MissionItem | None) -> bool:
        return True

    rebroadcast_do_items = True  # PX4 forwards a mission's DO_CHANGE_SPEED as COMMAND_LONG

    def follows_mission_speed(self) -> bool:
        return True

    # ------------------------------------------------------------ commands

    def screen(self, v: Vehicle, cmd: Command, now: float) -> int | None:
        """A result that overrides the common handler, or None to run it."""
        starting = cmd.command == M.MAV_CMD_MISSION_START or (
            cmd.command == M.MAV_CMD_DO_SET_MODE
            and self.requested_mode(*cmd.p[:3]) == modes.AUTO_MISSION
        )
        if self.strict and starting and v.mission.items and now < v.mission_ready_at:
            if cmd.command == M.MAV_CMD_DO_SET_MODE:
                v.statustext(M.MAV_SEVERITY_CRITICAL,
                             "Switching to Mission is currently not available")
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            v.statustext(M.MAV_SEVERITY_CRITICAL, "No valid mission")
            return M.MAV_RESULT_DENIED
        # Strict only: the default emulator flies a fixed-wing by default, and clients
        # that do not know PX4's rule (MAVSDK's examples) would never start a mission.
        if self.strict and starting and v.mission.items and self.fixed_wing:
            why = takeoff_landing_missing(int(v.params["MIS_TKO_LAND_REQ"]),
                                          [it.command for it in v.mission.items])
            if why is not None:  # PX4's feasibility check: the mission is not valid
                v.statustext(M.MAV_SEVERITY_CRITICAL, f"Mission rejected: {why} required.")
                v.statustext(M.MAV_SEVERITY_CRITICAL, "No valid mission")
                return M.MAV_RESULT_DENIED
        return None

    def change_speed(self, v: Vehicle, speed: float) -> bool:
        """DO_CHANGE_SPEED's param2, PX4: > 0 sets it, <= 0 (or unset) back to cruise."""
        if math.isfinite(speed) and speed > 0:
            v.speed_cmd = speed
        else:
            v.speed_cmd = None
        return True

    def reposition_speed(self, v: Vehicle, speed: float) -> None:
        """DO_REPOSITION's param1: > 0 sets it, <= 0 or NaN the default cruise."""
        self.change_speed(v, speed)

    def set_interval_allowed(self, cmd: Command) -> bool:
        return True

    def pre_arm_failure(self, v: Vehicle, now: float) -> str | None:
        return None

    def position_valid(self, v: Vehicle, now: float) -> bool:
        return True

    # ------------------------------------------------------------ streams

    def default_rates(self) -> dict[int, float]:
        return dict(T.DEFAULT_RATES_HZ)

    def extra_builders(self, v: Vehicle) -> dict[int, object]:
        return {}

    def stream_params_changed(self, v: Vehicle, now: float) -> None:
        """ArduPilot's MAV1_* rates; PX4 has none."""

    def request_data_stream(self, v: Vehicle, msg: M.MAVLink_message, now: float) -> None:
        """REQUEST_DATA_STREAM: PX4 ignores it."""

    def tick(self, v: Vehicle, now: float) -> None:
        """Time-driven autopilot state: strict PX4's preflight auto-disarm (Commander:
        armed and not taken off for COM_SPOOLUP_TIME + COM_DISARM_PRFLT of its time,
        it disarms, "Disarmed by auto preflight disarming")."""
        if not v.armed:
            self.armed_at = None
            return
        if self.armed_at is None:
            self.armed_at, self.flew_since_arming = now, False
        self.flew_since_arming = self.flew_since_arming or v.kin.airborne
        limit = v.params["COM_DISARM_PRFLT"]
        if self.strict and limit > 0 and not self.flew_since_arming and \
                now - self.armed_at > v.params["COM_SPOOLUP_TIME"] + limit:
            v.armed = False
            self.armed_at = None
            v.statustext(M.MAV_SEVERITY_INFO, "Disarmed by auto preflight disarming")
            v._announce(now)


# ================================================================ ArduPilot

# ArduCopter / ArduPlane mode numbers (HEARTBEAT.custom_mode) -> the behaviour.
COPTER_MODES: dict[int, tuple[str, modes.Px4Mode]] = {
    0: ("STABILIZE", modes.MANUAL),
    3: ("AUTO", modes.AUTO_MISSION),
    4: ("GUIDED", modes.AUTO_LOITER),
    5: ("LOITER", modes.AUTO_LOITER),
    6: ("RTL", modes.AUTO_RTL),
    9: ("LAND", modes.AUTO_LAND),
}
PLANE_MODES: dict[int, tuple[str, modes.Px4Mode]] = {
    0: ("MANUAL", modes.MANUAL),
    10: ("AUTO", modes.AUTO_MISSION),
    11: ("RTL", modes.AUTO_RTL),
    12: ("LOITER", modes.AUTO_LOITER),
    13: ("TAKEOFF", modes.AUTO_TAKEOFF),
    15: ("GUIDED", modes.AUTO_LOITER),
}
# A behaviour the vehicle entered by itself (take-off done, failsafe) -> its number.
COPTER_DEFAULT = {
    modes.MANUAL: 0,
    modes.AUTO_MISSION: 3,
    modes.AUTO_TAKEOFF: 4,  # ArduCopter takes off in GUIDED
    modes.AUTO_LOITER: 5,
    modes.AUTO_RTL: 6,
    modes.AUTO_LAND: 9,
}
PLANE_DEFAULT = {
    modes.MANUAL: 0,
    modes.AUTO_MISSION: 10,
    modes.AUTO_RTL: 11,
    modes.AUTO_LAND: 11,  # no LAND mode on a plane: it returns
    modes.AUTO_LOITER: 12,
    modes.AUTO_TAKEOFF: 13,
}

# MAV1_* stream groups: parameter -> (MAV_DATA_STREAM id, the messages in it).
STREAM_GROUPS: dict[str, tuple[int, tuple[int, ...]]] = {
    "MAV1_EXT_STAT": (
        M.MAV_DATA_STREAM_EXTENDED_STATUS,
        (
            M.MAVLINK_MSG_ID_SYS_STATUS,
            M.MAVLINK_MSG_ID_MISSION_CURRENT,
            M.MAVLINK_MSG_ID_GPS_RAW_INT,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE,
        ),
    ),
    "MAV1_POSITION": (M.MAV_DATA_STREAM_POSITION, (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,)),
    "MAV1_EXTRA1": (M.MAV_DATA_STREAM_EXTRA1, (M.MAVLINK_MSG_ID_ATTITUDE,)),
    "MAV1_EXTRA2": (M.MAV_DATA_STREAM_EXTRA2, (M.MAVLINK_MSG_ID_VFR_HUD,)),
    "MAV1_EXTRA3": (
        M.MAV_DATA_STREAM_EXTRA3,
        (
            M.MAVLINK_MSG_ID_SYSTEM_TIME,
            M.MAVLINK_MSG_ID_BATTERY_STATUS,
            APM.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        ),
    ),
}
# EKF_STATUS_REPORT flags: attitude, velocities, positions (rel, abs, vertical), predicted.
EKF_GOOD = 0x1 | 0x2 | 0x4 | 0x8 | 0x10 | 0x20 | 0x100 | 0x200
EKF_NO_POSITION = 0x1 | 0x4 | 0x20 | 0x80  # attitude, vertical, const-position mode

_TAKEOFFS = (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_VTOL_TAKEOFF)
_LANDINGS = (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_VTOL_LAND, M.MAV_CMD_DO_LAND_START)


def takeoff_landing_missing(requirement: int, commands: list[int]) -> str | None:
    """What PX4's MIS_TKO_LAND_REQ (0 none, 1 take-off, 2 landing, 3 both, 4 both or
    neither, 5 a landing if there is a take-off; fixed-wing default 2) finds missing in
    a mission of these commands, None if it is valid."""
    takeoff = any(c in _TAKEOFFS for c in commands)
    landing = any(c in _LANDINGS for c in commands)
    if requirement in (1, 3) and not takeoff:
        return "Takeoff waypoint"
    if requirement in (2, 3) and not landing:
        return "Landing waypoint/pattern"
    if requirement == 4 and takeoff != landing:
        return "Takeoff and landing waypoint" if not takeoff else "Landing waypoint/pattern"
    if requirement == 5 and takeoff and not landing:
        return "Landing waypoint/pattern"
    return None


_AP_BASE = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED


class ArduPilot(Personality):
    """ArduCopter (multicopter) or ArduPlane (fixed-wing), as their SITL behaves."""

    name = ARDUPILOT
    autopilot = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    item0_is_home = True
    first_item = 1
    sysid_param = "MAV_SYSID"
    int_mode_at_boot = False
    legacy_requests_only = True
    int_frames_need_int_mode = False
    legacy_item_warning = "got MISSION_ITEM; GCS should send MISSION_ITEM_INT"
    transfer_timeout_acks = True
    rebroadcast_do_items = False

    def __init__(self, vehicle_type: str, strict: bool = False) -> None:
        super().__init__(vehicle_type, strict)
        self.table = PLANE_MODES if self.fixed_wing else COPTER_MODES
        self.defaults = PLANE_DEFAULT if self.fixed_wing else COPTER_DEFAULT
        self.asked: int | None = None  # the mode number last asked for
        self.ekf_ready = False
        self.resume_at_current = False  # SET_CURRENT on a stopped mission: resume there

    def default_params(self, cruise: float | None, altitude: float | None) -> list[P.Param]:
        return P.ardupilot_params(self.fixed_wing, cruise, altitude)

    def tuning(self, p: P.ParamStore) -> Tuning:
        if self.fixed_wing:
            return Tuning(
                cruise_mps=p["AIRSPEED_CRUISE"],
                min_mps=p["AIRSPEED_MIN"],
                max_mps=p["AIRSPEED_MAX"],
                climb_mps=p["TECS_CLMB_MAX"],
                sink_mps=p["TECS_SINK_MAX"],
                bank_rad=math.radians(p["ROLL_LIMIT_DEG"]),
                takeoff_alt_m=p["TKOFF_ALT"],
                takeoff_climb_mps=0.0,
                acceptance_m=p["WP_RADIUS"],
                loiter_radius_m=p["WP_LOITER_RAD"],
                rtl_alt_m=p["RTL_ALTITUDE"],
                dl_loss_s=p["FS_GCS_TIMEOUT"],
                dll_action=P.DLL_RETURN if p["FS_GCS_ENABL"] else P.DLL_DISABLED,
            )
        return Tuning(
            cruise_mps=p["WPNAV_SPEED"] / 100.0,
            min_mps=0.0,
            max_mps=1_000.0,  # GUIDED flies what DO_CHANGE_SPEED asks
            climb_mps=p["WPNAV_SPEED_UP"] / 100.0,
            sink_mps=p["WPNAV_SPEED_DN"] / 100.0,
            bank_rad=math.radians(45.0),
            takeoff_alt_m=p["PILOT_TKOFF_ALT"] / 100.0 or 10.0,
            takeoff_climb_mps=p["WPNAV_SPEED_UP"] / 100.0,
            acceptance_m=p["WPNAV_RADIUS"] / 100.0,
            loiter_radius_m=max(p["CIRCLE_RADIUS"] / 100.0, 5.0),
            rtl_alt_m=p["RTL_ALT"] / 100.0,
            dl_loss_s=p["FS_GCS_TIMEOUT"],
            dll_action=P.DLL_RETURN if p["FS_GCS_ENABLE"] else P.DLL_DISABLED,
        )

    # ------------------------------------------------------------ modes

    boot_mode = modes.MANUAL  # STABILIZE / MANUAL

    def custom_mode(self, mode: modes.Px4Mode) -> int:
        asked = self.asked
        if asked is not None and self.table[asked][1] == mode:
            return asked
        if asked is not None and mode == modes.AUTO_TAKEOFF and not self.fixed_wing:
            return 4  # GUIDED while it climbs
        return self.defaults.get(mode, 0)

    def base_mode(self, mode: modes.Px4Mode, armed: bool) -> int:
        flags = _AP_BASE
        if mode != modes.MANUAL:
            flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if mode == modes.AUTO_MISSION:
            flags |= M.MAV_MODE_FLAG_AUTO_ENABLED
        if mode == modes.MANUAL:
            flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if armed:
            flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def requested_mode(self, base: float, main: float, sub: float) -> modes.Px4Mode | None:
        """DO_SET_MODE p1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, p2 = the mode number."""
        if not math.isfinite(base) or not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        if not math.isfinite(main) or int(main) not in self.table:
            return None
        self.asked = int(main)
        return self.table[int(main)][1]

    def set_mode_params(self, base_mode: int, custom_mode: int) -> tuple[float, float, float]:
        return float(base_mode | M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(custom_mode), 0.0

    # ------------------------------------------------------------ mission

    def mission_current_total(self, count: int, uploaded: bool) -> int:
        return max(count - 1, 0)  # home is not counted

    def on_new_mission(self, v: Vehicle, now: float) -> None:
        """'Flight plan received'; a completed mission stays complete (the
        vehicle holds) until the mode is entered again or MISSION_START."""
        v.mission_ready_at = now
        v.mission.current = min(self.first_item, max(len(v.mission.items) - 1, 0))
        self.resume_at_current = False

    def on_set_current(self, v: Vehicle, now: float) -> bool:
        """AP_Mission::set_current_cmd: running -> jump there; stopped or
        complete -> only the index moves (a later start resumes there)."""
        if v.mission.current < self.first_item and len(v.mission.items) > self.first_item:
            v.mission.current = self.first_item
        if v.mission_done:
            self.resume_at_current = True
        return False

    def restart_index(self, v: Vehicle) -> int:
        if self.resume_at_current:
            self.resume_at_current = False
            return v.mission.current
        return min(self.first_item, max(len(v.mission.items) - 1, 0))

    def on_mission_complete(self, v: Vehicle, now: float) -> None:
        """ArduPlane returns home at the end of a mission; ArduCopter holds there."""
        if self.fixed_wing:
            self.asked = None
            v._set_mode(modes.AUTO_RTL, now)

    def may_leave_ground(self, v: Vehicle, item: MissionItem | None) -> bool:
        """A plane leaves the ground only for a NAV_TAKEOFF item (or TAKEOFF mode)."""
        if not self.fixed_wing:
            return True
        return item is not None and item.command == M.MAV_CMD_NAV_TAKEOFF

    def follows_mission_speed(self) -> bool:
        """ArduCopter flies WPNAV_SPEED in AUTO whatever DO_CHANGE_SPEED says."""
        return self.fixed_wing

    # ------------------------------------------------------------ commands

    def screen(self, v: Vehicle, cmd: Command, now: float) -> int | None:
        if any(math.isnan(x) for x in cmd.p):
            v.trap(f"floating point exception: NaN in command {cmd.command}'s parameters", now)
            return -1  # no answer: the process is gone
        c = cmd.command
        if c == M.MAV_CMD_COMPONENT_ARM_DISARM and cmd.p[0] == 1.0 and not v.armed:
            why = self.pre_arm_failure(v, now)
            if why is None and not self.fixed_wing and v.mode == modes.AUTO_MISSION:
                why = "Arm: Mode not armable"
            if why is not None:
                v.statustext(M.MAV_SEVERITY_CRITICAL, why)
                return M.MAV_RESULT_FAILED
        if c == M.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(v, cmd, now)
        if c == M.MAV_CMD_MISSION_START:
            return self._mission_start(v, now)
        if c == M.MAV_CMD_DO_REPOSITION:
            if not int(cmd.p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE and not self._guided(v):
                return M.MAV_RESULT_DENIED
            self.asked = 15 if self.fixed_wing else 4
        if (
            c == M.MAV_CMD_DO_SET_MODE
            and v.mode == modes.AUTO_MISSION
            and self.requested_mode(*cmd.p[:3]) == modes.AUTO_MISSION
        ):
            return M.MAV_RESULT_ACCEPTED  # already in AUTO: nothing happens
        return None

    def _guided(self, v: Vehicle) -> bool:
        return self.asked in (4, 15) and v.mode == modes.AUTO_LOITER

    def _takeoff(self, v: Vehicle, cmd: Command, now: float) -> int:
        """ArduCopter: armed, on the ground, in GUIDED; param7 metres above home.
        ArduPlane: NAV_TAKEOFF by command only on quadplanes."""
        if self.fixed_wing or not v.armed or v.airborne or not self._guided(v):
            return M.MAV_RESULT_FAILED
        alt = cmd.p[6]
        v.takeoff_alt = min(max(alt, 1.0), 10_000.0) if alt > 0 else v.tune.takeoff_alt_m
        v._set_mode(modes.AUTO_TAKEOFF, now)
        return M.MAV_RESULT_ACCEPTED

    def _mission_start(self, v: Vehicle, now: float) -> int:
        """Into AUTO; a mission that is not running starts or resumes."""
        if len(v.mission.items) <= self.first_item:
            return M.MAV_RESULT_FAILED
        if not v.armed:
            return M.MAV_RESULT_FAILED
        self.asked = 10 if self.fixed_wing else 3
        if v.mode == modes.AUTO_MISSION and v.mission_done:
            v.mission.current = self.restart_index(v)
            v.mission_done = False
            v.restart_item()
        v._set_mode(modes.AUTO_MISSION, now)
        return M.MAV_RESULT_ACCEPTED

    def change_speed(self, v: Vehicle, speed: float) -> bool:
        """DO_CHANGE_SPEED param2 > 0 sets the speed (-1, -2 or 0: no change)."""
        if math.isfinite(speed) and speed > 0:
            v.speed_cmd = speed
        return True

    def reposition_speed(self, v: Vehicle, speed: float) -> None:
        """ArduPilot ignores DO_REPOSITION's speed."""

    def set_interval_allowed(self, cmd: Command) -> bool:
        """GCS_MAVLINK: param3 (response target) other than 0 is denied."""
        return cmd.p[2] == 0

    def pre_arm_failure(self, v: Vehicle, now: float) -> str | None:
        return None if self.ekf_ready else "PreArm: Need Position Estimate"

    def position_valid(self, v: Vehicle, now: float) -> bool:
        return self.ekf_ready

    # ------------------------------------------------------------ streams

    def default_rates(self) -> dict[int, float]:
        return {M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}  # the rest by MAV1_* (all 0)

    def extra_builders(self, v: Vehicle) -> dict[int, object]:
        return {APM.MAVLINK_MSG_ID_EKF_STATUS_REPORT: self._ekf_status}

    def _ekf_status(self, now: float) -> M.MAVLink_message:
        flags = EKF_GOOD if self.ekf_ready else EKF_NO_POSITION
        return APM.MAVLink_ekf_status_report_message(flags, 0.1, 0.1, 0.1, 0.1, 0.0, 0.0)

    def stream_params_changed(self, v: Vehicle, now: float) -> None:
        for name, (_, ids) in STREAM_GROUPS.items():
            hz = v.params[name]
            for mid in ids:
                v.set_interval(mid, 1.0 / hz if hz > 0 else -1.0, now)

    def request_data_stream(self, v: Vehicle, msg: M.MAVLink_message, now: float) -> None:
        """REQUEST_DATA_STREAM: the group's MAV1_* rate (0 stops it; ALL = every group)."""
        rate = float(msg.req_message_rate) if msg.start_stop else 0.0
        for name, (stream_id, _) in STREAM_GROUPS.items():
            if msg.req_stream_id in (M.MAV_DATA_STREAM_ALL, stream_id):
                v.params.set(name, rate)
        self.stream_params_changed(v, now)

    def tick(self, v: Vehicle, now: float) -> None:
        if not self.ekf_ready and now - v.boot >= EKF_READY_S:
            self.ekf_ready = True
            v.statustext(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")


def make(autopilot: str, vehicle_type: str, strict: bool = False) -> Personality:
    if autopilot == ARDUPILOT:
        return ArduPilot(vehicle_type, strict)
    if autopilot == PX4:
        return Personality(vehicle_type, strict)
    raise ValueError(f"autopilot must be one of {', '.join(AUTOPILOTS)}")
