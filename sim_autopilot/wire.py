"""MAVLink 2 frames from precompiled structs, byte for byte what pymavlink packs.

pymavlink's ``msg.pack(mav)`` builds a header object, a bytearray and a CRC
object per message; at PX4's stream rates (about 31 messages per vehicle per
second) that was a third of the emulator's CPU.  Here each message type gets,
once, a payload packer generated from pymavlink's own metadata (its wire-order
``struct.Struct``, field order, array lengths and the constructor's defaults), so
a telemetry message goes from field values to a frame without a message object:

    payload = packer(FIELDS...)   # the constructor's arguments, in its order
    frame(payload, msg_type, seq, sysid, compid[, signature...])

The framing follows the MAVLink 2 specification exactly as pymavlink does it:
trailing zero bytes of the payload are cut (at least one byte stays), the
checksum is CRC-16/MCRF4XX over the header after the magic byte, the payload
and the message's CRC_EXTRA (``fastcrc``, the C implementation pymavlink uses
too), and a signed frame carries link id, the 48-bit timestamp and the first 6
bytes of SHA-256(key + frame + link id + timestamp).
``tests/sim_autopilot/test_wire.py`` checks every telemetry message against
pymavlink, signed and unsigned.
"""

from __future__ import annotations

import hashlib
import inspect
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from fastcrc.crc16 import mcrf4xx
from pymavlink.dialects.v20.common import MAVLINK_IFLAG_SIGNED, MAVLink_message

_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIGN_TS = struct.Struct("<BQ")
MAGIC_V2 = 0xFD


@dataclass(frozen=True)
class MessageType:
    """What packing one message type needs, generated once from pymavlink's class."""

    cls: type[MAVLink_message]
    msg_id: int
    name: str
    crc_extra_byte: bytes
    pack_fields: Callable[..., bytes]  # constructor arguments -> payload (untruncated)
    pack_message: Callable[[MAVLink_message], bytes]  # a message object -> payload


_TYPES: dict[type, MessageType] = {}


def message_type(cls: type[MAVLink_message]) -> MessageType:
    """The packers of one pymavlink message class (cached)."""
    mt = _TYPES.get(cls)
    if mt is None:
        mt = _TYPES[cls] = _generate(cls)
    return mt


def _wire_args(cls: type[MAVLink_message], prefix: str) -> list[str]:
    """The expressions pymavlink's own ``pack`` passes to the struct, in wire order:
    arrays element by element, except char arrays (one ``Ns`` bytes field, which a
    message object keeps as given in ``_<name>_raw``)."""
    types = dict(zip(cls.fieldnames, cls.fieldtypes, strict=True))  # constructor order
    out = []
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths, strict=True):  # wire order
        if n and types[name] != "char":
            out.extend(f"{prefix}{name}[{i}]" for i in range(n))
        elif n and prefix:
            out.append(f"{prefix}_{name}_raw")
        else:
            out.append(f"{prefix}{name}")
    return out


def _generate(cls: type[MAVLink_message]) -> MessageType:
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    names = [p.name for p in params]
    if names != list(cls.fieldnames):
        raise TypeError(f"{cls.__name__}: constructor arguments are not its fields")
    ns: dict[str, Any] = {"_pack": cls.unpacker.pack}
    # A field may be named like a Python builtin (``id``, ``type``): arguments are
    # positional-or-keyword like the constructor's, with its defaults.
    signature = ", ".join(names)
    exec(f"def pack_fields({signature}):\n"  # generated from pymavlink metadata, not input
         f"    return _pack({', '.join(_wire_args(cls, ''))})\n"
         f"def pack_message(_m):\n"
         f"    return _pack({', '.join(_wire_args(cls, '_m.'))})\n", ns)
    defaults = tuple(p.default for p in params if p.default is not inspect.Parameter.empty)
    ns["pack_fields"].__defaults__ = defaults or None
    return MessageType(cls, cls.id, cls.msgname, bytes([cls.crc_extra]), ns["pack_fields"],
                       ns["pack_message"])


Fields = tuple[MessageType, tuple[Any, ...]]  # a message as its type and constructor arguments
Outgoing = MAVLink_message | Fields  # what a vehicle hands its link


def message(out: Outgoing) -> MAVLink_message:
    """The pymavlink message object of a (type, fields) pair (or the message itself)."""
    if type(out) is tuple:
        mt, args = out
        return mt.cls(*args)
    return out  # type: ignore[return-value]


def frame(
    payload: bytes,
    mt: MessageType,
    seq: int,
    sysid: int,
    compid: int,
    key: bytes | None = None,
    link_id: int = 0,
    timestamp: int = 0,
) -> bytes:
    """One MAVLink 2 frame; signed (with ``link_id`` and ``timestamp``) when ``key`` is set."""
    body = payload.rstrip(b"\0") or b"\0"  # MAVLink 2 payload truncation
    msg_id = mt.msg_id
    head = _HEADER.pack(MAGIC_V2, len(body), MAVLINK_IFLAG_SIGNED if key is not None else 0, 0,
                        seq, sysid, compid, msg_id & 0xFFFF, msg_id >> 16)
    crc = mcrf4xx(mt.crc_extra_byte, mcrf4xx(body, mcrf4xx(head[1:])))
    data = head + body + _CRC.pack(crc)
    if key is None:
        return data
    data += _SIGN_TS.pack(link_id, timestamp)[:7]
    return data + hashlib.sha256(key + data).digest()[:6]
