"""Autopilot dialects, picked from HEARTBEAT.autopilot (PX4 12, ArduPilot 3).

One small class per autopilot knows its mode numbers, how to arm, take off,
start a mission, loiter and return, and its quirks (SPEC §5; modelled on the
shape of skybrush-server's ``ext/mavlink/autopilots``: a base class, a
registry, ``supports_*`` properties).  The runner asks the dialect, never the
autopilot id.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavsearch.fly.link import mavlink

Command = tuple[int, tuple[float, ...]]

# PX4 custom_mode = main << 16 | sub << 24 (px4_custom_mode.h).
PX4_MAIN = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    4: "AUTO",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB = {
    1: "READY",
    2: "TAKEOFF",
    3: "LOITER",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW",
    9: "PRECLAND",
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass(frozen=True)
class Autopilot:
    """Base dialect: plain MAVLink, no custom modes known."""

    name: str = "generic"
    supports_mission_int: bool = True  # asks for items with MISSION_REQUEST_INT
    supports_reposition: bool = True  # DO_REPOSITION in flight
    mission_item0_is_home: bool = False  # ArduPilot: seq 0 is home, first waypoint is 1
    position_zero_until_fix: bool = False  # ArduPilot: 0,0 until the EKF has a fix

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        return f"custom {custom_mode}"

    @staticmethod
    def is_armed(base_mode: int) -> bool:
        return bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def before_arm(self) -> list[Command]:
        """Commands that must precede arming and a takeoff command (none for PX4)."""
        return []

    def arm(self) -> Command:
        return mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0,)

    def takeoff(self, alt_amsl_m: float) -> Command:
        # Param 7 is AMSL for PX4 and for the spec's NAV_TAKEOFF in a COMMAND_LONG.
        nan = math.nan
        return mavlink.MAV_CMD_NAV_TAKEOFF, (nan, 0.0, 0.0, nan, nan, nan, alt_amsl_m)

    def start_mission(self) -> list[Command]:
        """Ways to start the uploaded mission, tried in order until one is ACCEPTED."""
        return [(mavlink.MAV_CMD_MISSION_START, (0.0, 0.0))]

    def loiter(self) -> list[Command]:
        return [(mavlink.MAV_CMD_NAV_LOITER_UNLIM, ())]

    def rtl(self) -> list[Command]:
        return [(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ())]

    def first_waypoint_seq(self) -> int:
        return 1 if self.mission_item0_is_home else 0


@dataclass(frozen=True)
class Px4(Autopilot):
    name: str = "PX4"

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"main{main}")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB.get(sub, f'sub{sub}')}"
        return name

    def _set_mode(self, main: int, sub: int) -> Command:
        return mavlink.MAV_CMD_DO_SET_MODE, (
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(main),
            float(sub),
        )

    def start_mission(self) -> list[Command]:
        # MAVSDK's way first (DO_SET_MODE 1, 4, 4 = AUTO.MISSION), MAVProxy users' way second.
        return [self._set_mode(4, 4), (mavlink.MAV_CMD_MISSION_START, (0.0, 0.0))]

    def loiter(self) -> list[Command]:
        return [self._set_mode(4, 3)]

    def rtl(self) -> list[Command]:
        return [self._set_mode(4, 5), (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, ())]


# ArduPilot plain mode numbers per vehicle type (ArduPlane / ArduCopter).
ARDUPLANE_MODES = {0: "MANUAL", 5: "FBWA", 10: "AUTO", 11: "RTL", 12: "LOITER", 15: "GUIDED"}
ARDUCOPTER_MODES = {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}


@dataclass(frozen=True)
class ArduPilot(Autopilot):
    name: str = "ArduPilot"
    supports_mission_int: bool = False
    mission_item0_is_home: bool = True
    position_zero_until_fix: bool = True
    copter: bool = False

    @property
    def modes(self) -> dict[int, str]:
        return ARDUCOPTER_MODES if self.copter else ARDUPLANE_MODES

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        return self.modes.get(custom_mode, f"mode {custom_mode}")

    def _mode(self, name: str) -> Command:
        number = {v: k for k, v in self.modes.items()}[name]
        return mavlink.MAV_CMD_DO_SET_MODE, (
            float(mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
            float(number),
        )

    def before_arm(self) -> list[Command]:
        # ArduCopter takes off from GUIDED; ArduPlane's NAV_TAKEOFF works from its mission
        # and is not driven here (documented as untested).
        return [self._mode("GUIDED")] if self.copter else []

    def start_mission(self) -> list[Command]:
        return [self._mode("AUTO"), (mavlink.MAV_CMD_MISSION_START, (0.0, 0.0))]

    def loiter(self) -> list[Command]:
        return [self._mode("LOITER")]

    def rtl(self) -> list[Command]:
        return [self._mode("RTL")]


ROTORCRAFT = {
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_TYPE_HEXAROTOR,
    mavlink.MAV_TYPE_OCTOROTOR,
    mavlink.MAV_TYPE_TRICOPTER,
    mavlink.MAV_TYPE_HELICOPTER,
}


def dialect_for(autopilot: int, mav_type: int) -> Autopilot:
    """The registry: HEARTBEAT.autopilot (and type, for ArduPilot) -> dialect."""
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Px4()
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot(copter=mav_type in ROTORCRAFT)
    return Autopilot()
