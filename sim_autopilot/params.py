"""A small set of real PX4 parameters, served with the parameter protocol.

Values persist for the life of the process (no file).  PX4 sends integer
parameters "bytewise": the int32's four bytes reinterpreted as the float
``param_value`` (MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, which
AUTOPILOT_VERSION advertises), and expects PARAM_SET the same way.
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


def default_params(vehicle_type: str, cruise_speed_mps: float, altitude_m: float) -> list[Param]:
    """PX4's names and meanings; defaults follow the vehicle's configuration."""
    fixed_wing = vehicle_type == "fixed-wing"
    return [
        Param("FW_AIRSPD_TRIM", cruise_speed_mps if fixed_wing else 15.0, REAL32, 0.5, 1000.0),
        Param("FW_AIRSPD_MIN", 0.5 * cruise_speed_mps if fixed_wing else 10.0, REAL32, 0.5, 1000.0),
        Param("FW_AIRSPD_MAX", 1.5 * cruise_speed_mps if fixed_wing else 20.0, REAL32, 0.5, 1500.0),
        Param("FW_R_LIM", 50.0, REAL32, 35.0, 65.0),  # roll limit, deg
        Param("FW_T_CLMB_MAX", 5.0, REAL32, 1.0, 50.0),
        Param("FW_T_SINK_MAX", 5.0, REAL32, 1.0, 50.0),
        Param("MPC_XY_CRUISE", cruise_speed_mps if not fixed_wing else 5.0, REAL32, 0.1, 1000.0),
        Param("MPC_Z_VEL_MAX_UP", 3.0, REAL32, 0.5, 50.0),
        Param("MPC_Z_VEL_MAX_DN", 1.5, REAL32, 0.5, 50.0),
        Param("NAV_ACC_RAD", 10.0 if fixed_wing else 2.0, REAL32, 0.05, 20_000.0),
        Param("NAV_LOITER_RAD", 80.0, REAL32, 5.0, 100_000.0),
        Param("MIS_TAKEOFF_ALT", altitude_m, REAL32, 0.0, 10_000.0),
        Param("RTL_RETURN_ALT", altitude_m, REAL32, 0.0, 10_000.0),
        Param("COM_DL_LOSS_T", 10, INT32, 5, 300),
        Param("NAV_DLL_ACT", DLL_DISABLED, INT32, 0, 6),
        Param("SYS_AUTOSTART", 4001 if not fixed_wing else 2100, INT32, 0, 9_999_999),
        Param("MAV_SYS_ID", 1, INT32, 1, 250),
    ]


class ParamStore:
    """Names -> values with PX4's types; builds PARAM_VALUE messages."""

    def __init__(self, params: list[Param]) -> None:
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
            param_value=encode(p.value, p.ptype),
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
        changed = store.set(name, decode(msg.param_value, ptype))
        return [store.value_message(name)], changed
    return [], False


def _name(raw: str | bytes) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return raw.split("\0", 1)[0]
