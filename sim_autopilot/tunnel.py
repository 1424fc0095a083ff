"""TUNNEL messages the emulator's camera and radio send to a vehicle's ground side."""

from __future__ import annotations

from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink2

from mavsearch.protocol import TUNNEL_PAYLOAD_MAX

#: (sysid, message, vehicle time) -> number of datagrams scheduled to that
#: vehicle's ground side (0 when its link's faults dropped it or it is dead).
Emit = Callable[[int, mavlink2.MAVLink_message, float], int]


def tunnel(payload_type: int, payload: bytes) -> mavlink2.MAVLink_tunnel_message:
    """A TUNNEL to the ground side (target 0 = broadcast: the vehicle does not know its GCS id)."""
    if len(payload) > TUNNEL_PAYLOAD_MAX:
        raise ValueError(f"TUNNEL payload of {len(payload)} bytes exceeds {TUNNEL_PAYLOAD_MAX}")
    padded = list(payload) + [0] * (TUNNEL_PAYLOAD_MAX - len(payload))
    return mavlink2.MAVLink_tunnel_message(0, 0, payload_type, len(payload), padded)
