"""A small set of real PX4 (or ArduPilot) parameters, served with the parameter protocol.

Values persist for the life of the process (no file).  PX4 sends integer
parameters "bytewise": the int32's four bytes reinterpreted as the float
``param_value`` (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which
AUTOPILOT_VERSION advertises), and expects PARAM_SET the same way; ArduPilot
casts them to float (PARAM_ENCODE_C_CAST).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink2

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT32 = mavlink2.MAV_PARAM_TYPE_INT32

# NAV_DLL_ACT values (PX4): what to do on data-link loss.
DLL_DISABLED = 0
DLL_HOLD = 1
DLL_RETURN = 2
DLL_LAND = 3


@dataclass
class Param:
    name: str
    value: float
    ptype: int
    lo: float = -math.inf
    hi: float = math.inf


def encode(value: float, ptype: int) -> float:
    """Value -> PARAM_VALUE.param_value (bytewise for integers, as PX4)."""
    if ptype == INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode(raw: float, ptype: int) -> float:
    """PARAM_SET.param_value -> value."""
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def px4_params(fixed_wing: bool, cruise: float | None, altitude: float | None) -> list[Param]:
    """PX4's names, meanings and defaults (v1.15).  A scenario's cruise speed and
    altitude, when given, are the airframe's: they replace the cruise speed and
    the take-off/return altitudes, and the speed ceilings are widened to half again
    the cruise (as ArduPilot's below): an airframe has headroom above its cruise, and
    a vehicle that fell behind its schedule needs it to catch up."""
    fw_trim, mc_cruise = 15.0, 5.0
    fw_min, fw_max, mc_max = 10.0, 20.0, 12.0
    if cruise is not None and fixed_wing:
        fw_trim, fw_min, fw_max = cruise, min(fw_min, 0.5 * cruise), max(fw_max, 1.5 * cruise)
    if cruise is not None and not fixed_wing:
        mc_cruise, mc_max = cruise, max(mc_max, 1.5 * cruise)
    takeoff = 2.5 if altitude is None else altitude
    rtl = 60.0 if altitude is None else altitude
    return [
        Param("FW_AIRSPD_TRIM", fw_trim, REAL32, 0.5, 1000.0),
        Param("FW_AIRSPD_MIN", fw_min, REAL32, 0.5, 1000.0),
        Param("FW_AIRSPD_MAX", fw_max, REAL32, 0.5, 1500.0),
        Param("FW_R_LIM", 50.0, REAL32, 35.0, 65.0),  # roll limit, deg
        Param("FW_T_CLMB_MAX", 5.0, REAL32, 1.0, 50.0),
        Param("FW_T_SINK_MAX", 5.0, REAL32, 1.0, 50.0),
        Param("MPC_XY_CRUISE", mc_cruise, REAL32, 0.1, 1000.0),
        Param("MPC_XY_VEL_MAX", mc_max, REAL32, 0.1, 1000.0),
        Param("MPC_Z_VEL_MAX_UP", 3.0, REAL32, 0.5, 50.0),
        Param("MPC_Z_VEL_MAX_DN", 1.5, REAL32, 0.5, 50.0),
        Param("MPC_TKO_SPEED", 1.5, REAL32, 1.0, 50.0),
        Param("NAV_ACC_RAD", 10.0 if fixed_wing else 2.0, REAL32, 0.05, 20_000.0),
        Param("NAV_LOITER_RAD", 80.0, REAL32, 5.0, 100_000.0),
        Param("MIS_TAKEOFF_ALT", takeoff, REAL32, 0.0, 10_000.0),
        Param("RTL_RETURN_ALT", rtl, REAL32, 0.0, 10_000.0),
        Param("COM_DL_LOSS_T", 10, INT32, 5, 300),
        Param("COM_DISARM_PRFLT", 10.0, REAL32, -1.0, 1000.0),
        # rc.fw_defaults: a fixed-wing mission needs a landing (2); multicopters need none.
        Param("MIS_TKO_LAND_REQ", 2 if fixed_wing else 0, INT32, 0, 5),
        Param("COM_SPOOLUP_TIME", 1.0, REAL32, 0.0, 30.0),
        Param("NAV_DLL_ACT", DLL_DISABLED, INT32, 0, 6),
        Param("SYS_AUTOSTART", 4001 if not fixed_wing else 2100, INT32, 0, 9_999_999),
        Param("MAV_SYS_ID", 1, INT32, 1, 250),
    ]


def ardupilot_params(fixed_wing: bool, cruise: float | None, altitude: float | None
                     ) -> list[Param]:
    """ArduPlane's or ArduCopter's names and defaults (copter: centimetres);
    a scenario's speed and altitude replace them as for PX4.  MAV1_* are the
    stream rates (Hz) of the first link, all off until asked for."""
    streams = [
        Param(name, 0, INT32, 0, 50)
        for name in ("MAV1_EXT_STAT", "MAV1_POSITION", "MAV1_EXTRA1", "MAV1_EXTRA2", "MAV1_EXTRA3")
    ]
    common = [
        Param("FS_GCS_TIMEOUT", 5.0, REAL32, 2.0, 120.0),
        Param("MAV_SYSID", 1, INT32, 1, 250),
    ]
    if fixed_wing:
        trim, lo, hi = 12.0, 9.0, 22.0  # ArduPlane config.h: AIRSPEED_CRUISE, FBW_MIN, FBW_MAX
        if cruise is not None:
            trim, lo, hi = cruise, min(lo, 0.5 * cruise), max(hi, 1.5 * cruise)
        alt = altitude
        return [
            Param("AIRSPEED_CRUISE", trim, REAL32, 0.5, 1000.0),
            Param("AIRSPEED_MIN", lo, REAL32, 0.5, 1000.0),
            Param("AIRSPEED_MAX", hi, REAL32, 0.5, 1500.0),
            Param("ROLL_LIMIT_DEG", 45.0, REAL32, 0.0, 90.0),
            Param("TECS_CLMB_MAX", 5.0, REAL32, 0.1, 50.0),
            Param("TECS_SINK_MAX", 5.0, REAL32, 0.0, 50.0),
            Param("WP_RADIUS", 90.0, REAL32, 1.0, 32_767.0),
            Param("WP_LOITER_RAD", 60.0, REAL32, 5.0, 32_767.0),
            Param("RTL_ALTITUDE", 100.0 if alt is None else alt, REAL32, -1.0, 10_000.0),
            Param("TKOFF_ALT", 50.0 if alt is None else alt, REAL32, 0.0, 10_000.0),
            Param("FS_GCS_ENABL", 0, INT32, 0, 3),
            *common,
            *streams,
        ]
    speed_cm = 1000.0 if cruise is None else 100.0 * cruise
    return [
        Param("WPNAV_SPEED", speed_cm, REAL32, 10.0, 100_000.0),
        Param("WPNAV_SPEED_UP", 250.0, REAL32, 10.0, 5_000.0),
        Param("WPNAV_SPEED_DN", 150.0, REAL32, 10.0, 5_000.0),
        Param("WPNAV_RADIUS", 200.0, REAL32, 5.0, 100_000.0),
        Param("CIRCLE_RADIUS", 1000.0, REAL32, 0.0, 200_000.0),
        Param("RTL_ALT", 1500.0 if altitude is None else 100.0 * altitude, REAL32, 30.0, 300_000.0),
        Param("PILOT_TKOFF_ALT", 0.0 if altitude is None else 100.0 * altitude,
              REAL32, 0.0, 100_000.0),
        Param("FS_GCS_ENABLE", 0, INT32, 0, 7),
        *common,
        *streams,
    ]


class ParamStore:
    """Names -> values with PX4's types; builds PARAM_VALUE messages."""

    def __init__(self, params: list[Param], bytewise: bool = True) -> None:
        self.bytewise = bytewise  # PX4: integers bytewise; ArduPilot: a plain float cast
        self.version = 0  # counts changes, so that what is derived from them can be cached
        self._params = {p.name: p for p in params}
        self._order = [p.name for p in params]

    def __len__(self) -> int:
        return len(self._order)

    def __getitem__(self, name: str) -> float:
        return self._params[name].value

    def set(self, name: str, value: float) -> bool:
        """Set a value (clamped to its range); False when no such parameter."""
        p = self._params.get(name)
        if p is None or not math.isfinite(value):
            return False
        value = min(max(value, p.lo), p.hi)
        p.value = float(int(value)) if p.ptype == INT32 else float(value)
        self.version += 1
        return True

    def index(self, name: str) -> int:
        return self._order.index(name)

    def name_at(self, index: int) -> str | None:
        return self._order[index] if 0 <= index < len(self._order) else None

    def spec(self, name: str) -> Param | None:
        return self._params.get(name)

    def names(self) -> list[str]:
        return list(self._order)

    def type_of(self, name: str) -> int | None:
        p = self._params.get(name)
        return None if p is None else p.ptype

    def value_message(self, name: str) -> mavlink2.MAVLink_param_value_message:
        p = self._params[name]
        return mavlink2.MAVLink_param_value_message(
            param_id=name.encode("ascii"),
            param_value=encode(p.value, p.ptype) if self.bytewise else float(p.value),
            param_type=p.ptype,
            param_count=len(self._order),
            param_index=self._order.index(name),
        )

    def all_messages(self) -> list[mavlink2.MAVLink_param_value_message]:
        return [self.value_message(n) for n in self._order]


def answer(
    store: ParamStore, msg: mavlink2.MAVLink_message
) -> tuple[list[mavlink2.MAVLink_message], bool]:
    """One PARAM_* message -> (the replies, whether a value changed)."""
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_LIST":
        return list(store.all_messages()), False
    if kind == "PARAM_REQUEST_READ":
        name = store.name_at(msg.param_index) if msg.param_index >= 0 else _name(msg.param_id)
        if name is None or store.type_of(name) is None:
            return [], False
        return [store.value_message(name)], False
    if kind == "PARAM_SET":
        name = _name(msg.param_id)
        ptype = store.type_of(name)
        if ptype is None:
            return [], False  # PX4 ignores unknown names
        # The type is ours, not the sender's: PX4 decodes by its own type.
        raw = msg.param_value
        changed = store.set(name, decode(raw, ptype) if store.bytewise else float(raw))
        return [store.value_message(name)], changed
    return [], False


def name_of(msg: mavlink2.MAVLink_message) -> str:
    """A PARAM_* message's parameter name ("" when it has none)."""
    return _name(getattr(msg, "param_id", ""))


def _name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
