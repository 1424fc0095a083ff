"""PX4 flight modes as they appear on the wire.

PX4 packs its mode into HEARTBEAT.custom_mode as ``main << 16 | sub << 24``
(px4_custom_mode.h); sub modes exist only under AUTO.  base_mode carries
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED always, SAFETY_ARMED when armed and the
AUTO/GUIDED/STABILIZE/MANUAL_INPUT flags that PX4's commander derives from the
navigation state.  MAV_CMD_DO_SET_MODE (176) takes the same numbers:
param1 = base mode (custom flag set), param2 = main mode, param3 = sub mode.
"""

from __future__ import annotations

from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

# PX4 main modes (px4_custom_mode.h, PX4_CUSTOM_MAIN_MODE_*).
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

# PX4 AUTO sub modes (PX4_CUSTOM_SUB_MODE_AUTO_*).
SUB_READY = 1
SUB_TAKEOFF = 2
SUB_LOITER = 3
SUB_MISSION = 4
SUB_RTL = 5
SUB_LAND = 6


@dataclass(frozen=True)
class Px4Mode:
    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @property
    def name(self) -> str:
        return MODE_NAMES.get(self, f"MODE({self.main},{self.sub})")

    @property
    def is_auto(self) -> bool:
        return self.main == MAIN_AUTO


MANUAL = Px4Mode(MAIN_MANUAL)
ALTCTL = Px4Mode(MAIN_ALTCTL)
POSCTL = Px4Mode(MAIN_POSCTL)
ACRO = Px4Mode(MAIN_ACRO)
STABILIZED = Px4Mode(MAIN_STABILIZED)
OFFBOARD = Px4Mode(MAIN_OFFBOARD)
AUTO_READY = Px4Mode(MAIN_AUTO, SUB_READY)
AUTO_TAKEOFF = Px4Mode(MAIN_AUTO, SUB_TAKEOFF)
AUTO_LOITER = Px4Mode(MAIN_AUTO, SUB_LOITER)
AUTO_MISSION = Px4Mode(MAIN_AUTO, SUB_MISSION)
AUTO_RTL = Px4Mode(MAIN_AUTO, SUB_RTL)
AUTO_LAND = Px4Mode(MAIN_AUTO, SUB_LAND)

MODE_NAMES: dict[Px4Mode, str] = {
    MANUAL: "MANUAL",
    ALTCTL: "ALTCTL",
    POSCTL: "POSCTL",
    ACRO: "ACRO",
    STABILIZED: "STABILIZED",
    OFFBOARD: "OFFBOARD",
    AUTO_READY: "AUTO.READY",
    AUTO_TAKEOFF: "AUTO.TAKEOFF",
    AUTO_LOITER: "AUTO.LOITER",
    AUTO_MISSION: "AUTO.MISSION",
    AUTO_RTL: "AUTO.RTL",
    AUTO_LAND: "AUTO.LAND",
}
MODES_BY_NAME = {name: mode for mode, name in MODE_NAMES.items()}

_F = mavlink2
_AUTO_FLAGS = (
    _F.MAV_MODE_FLAG_AUTO_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_BASE_FLAGS: dict[int, int] = {
    MAIN_MANUAL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MAIN_ACRO: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
    MAIN_STABILIZED: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MAIN_ALTCTL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | _F.MAV_MODE_FLAG_STABILIZE_ENABLED,
    MAIN_POSCTL: _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
    | _F.MAV_MODE_FLAG_GUIDED_ENABLED,
    MAIN_AUTO: _AUTO_FLAGS,
    MAIN_OFFBOARD: _AUTO_FLAGS,
}


def base_mode(mode: Px4Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4's commander fills it."""
    flags = _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _BASE_FLAGS.get(mode.main, 0)
    if armed:
        flags |= _F.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


def decode_custom_mode(custom_mode: int) -> Px4Mode:
    return Px4Mode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


def from_set_mode(main: float, sub: float) -> Px4Mode | None:
    """The mode DO_SET_MODE / SET_MODE asks for, or None if PX4 has no such mode.

    AUTO needs a known sub mode (PX4 rejects a bare AUTO); the sub mode of the
    other main modes is ignored.
    """
    try:
        m, s = int(main), int(sub) if sub == sub else 0  # NaN sub -> 0
    except (TypeError, ValueError, OverflowError):
        return None
    mode = Px4Mode(m, s if m == MAIN_AUTO else 0)
    return mode if mode in MODE_NAMES else None
