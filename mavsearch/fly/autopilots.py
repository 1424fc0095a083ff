"""Autopilot dialects, picked from HEARTBEAT.autopilot (PX4 12, ArduPilot 3) and type.

One small class per autopilot knows its mode numbers, how to arm, take off,
start and restart a mission, loiter and return, its speed parameters and its
quirks (SPEC §5; modelled on the shape of skybrush-server's
``ext/mavlink/autopilots``: a base class, a registry, ``supports_*``
properties).  The runner asks the dialect, never the autopilot id or a mode
name; what each real autopilot did is in docs/architecture.md, "Real autopilots".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mavsearch.fly import commands
from mavsearch.fly.commands import Command
from mavsearch.fly.link import PX4_ONBOARD_UNREAD, mavlink

# Ways to do one thing, tried in order until one is ACCEPTED; each is a sequence.
Alternatives = list[tuple[Command, ...]]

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


ROTORCRAFT = {
    mavlink.MAV_TYPE_QUADROTOR,
    mavlink.MAV_TYPE_HEXAROTOR,
    mavlink.MAV_TYPE_OCTOROTOR,
    mavlink.MAV_TYPE_TRICOPTER,
    mavlink.MAV_TYPE_HELICOPTER,
}


# How long fly holds a parameter (HeldParam.scope): restored once the vehicle is up, or
# when fly ends (at the latest, for both: a take-off that failed gives it back then).
TAKEOFF, FLIGHT = "take-off", "flight"


@dataclass(frozen=True)
class HeldParam:
    """A parameter fly sets to its own ``value`` for a while and then gives back the
    vehicle's own value: for the take-off (:data:`TAKEOFF`) or the whole flight
    (:data:`FLIGHT`).  ``stopping``: set only when the vehicle's value is one of these
    (None: always, even when its value went unread; then nothing is restored)."""

    name: str
    value: float
    scope: str
    param_type: int = mavlink.MAV_PARAM_TYPE_REAL32
    stopping: frozenset[float] | None = None
    why: str = ""  # said when it is set


@dataclass(frozen=True)
class SpeedParams:
    """Where a vehicle keeps its speeds: the limit a mission must stay under and the
    cruise we set, each as names (renamed between releases: the first the vehicle
    has is used) and the unit in m/s (cm/s: 0.01)."""

    limit: tuple[str, ...] = ()
    limit_unit: float = 1.0
    cruise: tuple[str, ...] = ()
    cruise_unit: float = 1.0
    cruise_is_limit: bool = False  # ArduCopter: WPNAV_SPEED caps AUTO whatever DO_CHANGE_SPEED asks
    takeoff_alt: tuple[str, ...] = ()


@dataclass(frozen=True)
class Autopilot:
    """Base dialect: plain MAVLink, no custom modes known."""

    name: str = "generic"
    rotorcraft: bool = True
    mission_item0_is_home: bool = False  # ArduPilot: seq 0 is home, first waypoint is 1
    position_zero_until_fix: bool = False  # ArduPilot: 0,0 until the EKF has a fix
    nan_tolerant: bool = True  # NaN where the spec gives it a meaning (ArduPilot SITL dies)
    completed_mission_stays_stopped: bool = False  # ArduPilot: restart after each upload
    stream_params: tuple[str, ...] = ()  # position stream rate (Hz), when asking is refused
    supports_loiter_radius: bool = False  # NAV_LOITER_RAD (PX4's name)
    # Streams the vehicle sends unasked that fly never reads: stopped on fly's link.
    unread_streams: tuple[int, ...] = ()

    params_bytewise: bool = False  # integer parameters' bytes in PARAM_*'s float (PX4)

    def held_params(self) -> tuple[HeldParam, ...]:
        """What fly sets for the take-off or the whole flight and gives back after
        (:func:`mavsearch.fly.launch.hold_params`)."""
        return ()

    @property
    def takeoff_by_mission(self) -> bool:
        """ArduPlane: NAV_TAKEOFF works only as a mission item in AUTO."""
        return False

    @property
    def takeoff_before_arm(self) -> bool:
        """The take-off command goes before arming: PX4 accepts NAV_TAKEOFF disarmed (its
        commander switches to AUTO.TAKEOFF, its navigator keeps the altitude) and climbs
        the moment it is armed, so no gap is left in which it disarms itself for not
        taking off (COM_DISARM_PRFLT, 10 s of its time: 2 s of wall time at x5)."""
        return False

    @property
    def yaw_unchanged(self) -> float:
        """The yaw parameter for "keep the heading mode": NaN by the spec, 0 where NaN kills."""
        return math.nan if self.nan_tolerant else 0.0

    @property
    def speed_type(self) -> int:
        """DO_CHANGE_SPEED's speed type: ground speed (1)."""
        return 1

    def speed_params(self) -> SpeedParams:
        return SpeedParams()

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        return f"custom {custom_mode}"

    def in_mission(self, custom_mode: int) -> bool:
        """Flying the uploaded mission (not merely in some automatic mode)."""
        return False

    @staticmethod
    def is_armed(base_mode: int) -> bool:
        return bool(base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)

    def before_arm(self) -> list[Command]:
        """Commands that must precede arming and a takeoff command (none for PX4)."""
        return []

    def arm(self) -> Command:
        return commands.arm()

    def takeoff(self, home_amsl_m: float, alt_rel_m: float) -> Command:
        # Param 7 is AMSL for PX4 and for the spec's NAV_TAKEOFF in a COMMAND_LONG; lat/lon
        # NaN: take off here (PX4 flies to 0, 0 given zeros, and never leaves the ground).
        return commands.takeoff(home_amsl_m + alt_rel_m, yaw=self.yaw_unchanged,
                                here=self.yaw_unchanged)

    def start_mission(self) -> Alternatives:
        """Ways to start the uploaded mission, tried in order until one is ACCEPTED."""
        return [(commands.mission_start(),)]

    def restart_mission(self) -> Alternatives:
        """Ways to run a new mission on a vehicle whose last one completed."""
        return self.start_mission()

    def loiter(self) -> Alternatives:
        return [(commands.loiter_unlimited(),)]

    def rtl(self) -> Alternatives:
        return [(commands.return_to_launch(),)]

    def first_waypoint_seq(self) -> int:
        return 1 if self.mission_item0_is_home else 0


@dataclass(frozen=True)
class Px4(Autopilot):
    name: str = "PX4"
    supports_loiter_radius: bool = True
    params_bytewise: bool = True
    unread_streams: tuple[int, ...] = PX4_ONBOARD_UNREAD  # stopped on fly's link

    @property
    def takeoff_before_arm(self) -> bool:
        return True

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        main = (custom_mode >> 16) & 0xFF
        sub = (custom_mode >> 24) & 0xFF
        name = PX4_MAIN.get(main, f"main{main}")
        if main == 4:
            return f"AUTO.{PX4_AUTO_SUB.get(sub, f'sub{sub}')}"
        return name

    def in_mission(self, custom_mode: int) -> bool:
        return (custom_mode >> 16) & 0xFF == 4 and (custom_mode >> 24) & 0xFF == 4

    def speed_params(self) -> SpeedParams:
        if self.rotorcraft:
            return SpeedParams(("MPC_XY_VEL_MAX",), 1.0, ("MPC_XY_CRUISE",), 1.0,
                               takeoff_alt=("MIS_TAKEOFF_ALT",))
        return SpeedParams(("FW_AIRSPD_MAX",), 1.0, (), 1.0, takeoff_alt=("MIS_TAKEOFF_ALT",))

    def held_params(self) -> tuple[HeldParam, ...]:
        return (
            # COM_DISARM_PRFLT: PX4 disarms 10 s of its time after arming without a take-off,
            # 2 s of wall time at x5, less than a loaded SITL takes to answer the take-off.
            HeldParam("COM_DISARM_PRFLT", 60.0, TAKEOFF),
            # PX4 fixed-wing rejects a mission without a take-off and/or landing item when
            # MIS_TKO_LAND_REQ is 1-3 ("Mission rejected: Landing waypoint/pattern
            # required", then MISSION_START DENIED "No valid mission"; seen on SIH
            # airplanes). The search's rolling missions never land: the operator lands the
            # vehicle after the search.
            HeldParam("MIS_TKO_LAND_REQ", 0.0, FLIGHT, mavlink.MAV_PARAM_TYPE_INT32,
                      frozenset({1.0, 2.0, 3.0}),
                      why="its missions have no take-off or landing item"),
        )

    def start_mission(self) -> Alternatives:
        # MAVSDK's way first (DO_SET_MODE 1, 4, 4 = AUTO.MISSION), MAVProxy users' way second.
        return [(commands.set_mode(4, 4),), (commands.mission_start(),)]

    def loiter(self) -> Alternatives:
        return [(commands.set_mode(4, 3),)]

    def rtl(self) -> Alternatives:
        return [(commands.set_mode(4, 5),), (commands.return_to_launch(),)]


# ArduPilot plain mode numbers per vehicle type (ArduPlane / ArduCopter).
ARDUPLANE_MODES = {0: "MANUAL", 5: "FBWA", 10: "AUTO", 11: "RTL", 12: "LOITER", 15: "GUIDED"}
ARDUCOPTER_MODES = {0: "STABILIZE", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND"}


@dataclass(frozen=True)
class ArduPilot(Autopilot):
    name: str = "ArduPilot"
    rotorcraft: bool = False
    mission_item0_is_home: bool = True
    position_zero_until_fix: bool = True
    nan_tolerant: bool = False
    completed_mission_stays_stopped: bool = True
    # 4.7 renamed SRn_* to MAVn_*; the rate is Hz.
    stream_params: tuple[str, ...] = ("MAV1_POSITION", "SR0_POSITION")

    @property
    def copter(self) -> bool:
        return self.rotorcraft

    @property
    def takeoff_by_mission(self) -> bool:
        return not self.rotorcraft

    @property
    def speed_type(self) -> int:
        # ArduPlane reads type 1 (ground speed) as a minimum ground speed: ask for airspeed.
        return 1 if self.rotorcraft else 0

    def speed_params(self) -> SpeedParams:
        if self.rotorcraft:
            return SpeedParams((), 1.0, ("WPNAV_SPEED",), 0.01, cruise_is_limit=True)
        return SpeedParams(("AIRSPEED_MAX", "ARSPD_FBW_MAX"), 1.0,
                           ("AIRSPEED_CRUISE",), 1.0)

    @property
    def modes(self) -> dict[int, str]:
        return ARDUCOPTER_MODES if self.rotorcraft else ARDUPLANE_MODES

    def mode_name(self, base_mode: int, custom_mode: int) -> str:
        return self.modes.get(custom_mode, f"mode {custom_mode}")

    def in_mission(self, custom_mode: int) -> bool:
        return self.modes.get(custom_mode) == "AUTO"

    def _mode(self, name: str) -> Command:
        number = {v: k for k, v in self.modes.items()}[name]
        return commands.set_mode(float(number))

    def before_arm(self) -> list[Command]:
        # ArduCopter takes off from GUIDED; ArduPlane from its mission (takeoff_by_mission).
        return [self._mode("GUIDED")] if self.rotorcraft else []

    def takeoff(self, home_amsl_m: float, alt_rel_m: float) -> Command:
        # ArduCopter reads param7 as metres above home; no NaN (it kills ArduPilot SITL).
        return commands.takeoff(alt_rel_m, yaw=0.0, here=0.0)

    def start_mission(self) -> Alternatives:
        # MISSION_START also runs a mission that is already loaded in AUTO; DO_SET_MODE AUTO
        # while in AUTO returns early, so the mode way goes through LOITER first.
        return [(commands.mission_start(),), (self._mode(self.hold_mode), self._mode("AUTO"))]

    @property
    def hold_mode(self) -> str:
        """Where a vehicle is parked: ArduCopter's LOITER follows the pilot's throttle
        (a SITL or an idle transmitter holds it at minimum: the copter lands and
        disarms), so copters hold in GUIDED, which keeps position and height."""
        return "GUIDED" if self.rotorcraft else "LOITER"

    def loiter(self) -> Alternatives:
        return [(self._mode(self.hold_mode),)]

    def rtl(self) -> Alternatives:
        return [(self._mode("RTL"),)]


def dialect_for(autopilot: int, mav_type: int) -> Autopilot:
    """The registry: HEARTBEAT.autopilot and type -> dialect."""
    rotor = mav_type in ROTORCRAFT
    if autopilot == mavlink.MAV_AUTOPILOT_PX4:
        return Px4(rotorcraft=rotor)
    if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilot(rotorcraft=rotor)
    return Autopilot(rotorcraft=rotor)
