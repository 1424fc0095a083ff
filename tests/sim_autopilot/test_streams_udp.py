"""Telemetry rates over UDP hold in vehicle time when the clock runs fast."""

from __future__ import annotations

import time
from typing import Any

import pytest
from pymavlink.dialects.v20 import common as M

from sim_autopilot.telemetry import DEFAULT_RATES_HZ


@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_stream_rates_in_vehicle_time(emulator_factory: Any, speed: float) -> None:
    emu = emulator_factory(vehicles=1, speed=speed)
    g = emu.gcs(1)
    g.connect()
    counts: dict[str, int] = {}
    first_ms = last_ms = None
    end = time.monotonic() + 3.0
    while time.monotonic() < end:
        m = g.conn.recv_match(blocking=True, timeout=1.0)
        if m is None or m.get_srcSystem() != 1:
            continue
        kind = m.get_type()
        counts[kind] = counts.get(kind, 0) + 1
        if kind == "ATTITUDE":  # the vehicle's own clock, on the fastest stream
            first_ms = m.time_boot_ms if first_ms is None else first_ms
            last_ms = m.time_boot_ms
    assert first_ms is not None and last_ms is not None
    vehicle_s = (last_ms - first_ms) / 1000.0
    assert vehicle_s > 2.0 * speed  # the clock does run at the speed
    for kind, mid in (("ATTITUDE", M.MAVLINK_MSG_ID_ATTITUDE),
                      ("GLOBAL_POSITION_INT", M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT),
                      ("VFR_HUD", M.MAVLINK_MSG_ID_VFR_HUD)):
        rate = counts.get(kind, 0) / vehicle_s
        assert 0.7 * DEFAULT_RATES_HZ[mid] <= rate <= 1.15 * DEFAULT_RATES_HZ[mid], (kind, rate)
