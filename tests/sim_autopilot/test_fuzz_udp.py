"""The emulator's vehicle port under hostile datagrams: no crash, no hang, garbage counted.

A short share of the fuzz run of ``tests/wire_fuzz.py`` (the long run, 100 000
datagrams, is that file as a script): afterwards the vehicle still
heartbeats, its memory has not grown, and a normal mission upload still works.
"""

from __future__ import annotations

import socket
from pathlib import Path
from typing import Any

from emulator_harness import control, waypoint
from wire_fuzz import blast, datagrams, restore_heartbeat, rss_bytes

REPO = Path(__file__).resolve().parents[2]
DATAGRAMS = 5_000


def test_the_stream_is_repeatable_and_mixed() -> None:
    stream1, stream2 = datagrams(7), datagrams(7)
    first = [next(stream1) for _ in range(500)]
    assert first == [next(stream2) for _ in range(500)]
    v2 = sum(1 for d in first if d[:1] == b"\xfd")
    v1 = sum(1 for d in first if d[:1] == b"\xfe")
    assert v2 > 100 and v1 > 20  # both protocol versions, besides raw garbage


def test_hostile_datagrams_are_dropped_and_counted_and_the_vehicle_still_flies(
    emulator_factory: Any,
) -> None:
    emu = emulator_factory("--control-port", "0", vehicles=3, speed=5.0,
                           scenario=REPO / "missions" / "demo.toml")
    gcs = emu.gcs(1)
    gcs.connect()
    # Warm up so the resident set reflects a running vehicle, then measure.
    assert gcs.upload([waypoint(0, 47.0, 8.0), waypoint(1, 47.001, 8.0)]) is not None
    before_counters = control(emu, cmd="counters", vehicle=1)
    before_rss = rss_bytes(emu.proc.pid)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        blast(s, ("127.0.0.1", emu.vehicle_ports[0]), DATAGRAMS, seed=3)
    assert emu.proc.poll() is None, "the emulator died"
    # The fuzz holds valid commands too (SET_MESSAGE_INTERVAL may have switched the
    # heartbeat off), and a valid frame from a new address moves an unsigned vehicle's
    # downlink to it (it answers whoever spoke last, as PX4 does): it must answer us.
    restore_heartbeat(gcs)
    after = control(emu, cmd="counters", vehicle=1)
    link_before, link_after = _link(before_counters), _link(after)
    assert link_after["garbage"] > link_before["garbage"]
    assert link_after["rx_datagrams"] > link_before["rx_datagrams"]
    # Memory flat: 5 000 datagrams of up to 600 bytes could hold 3 MB if kept.
    assert rss_bytes(emu.proc.pid) - before_rss < 8_000_000
    ack = gcs.upload([waypoint(0, 47.0, 8.0), waypoint(1, 47.002, 8.0)])
    assert ack is not None and ack.type == 0  # MAV_MISSION_ACCEPTED


def _link(counters: dict[str, Any]) -> dict[str, int]:
    """Vehicle 1's link counters out of the control port's answer."""
    return counters["links"]["1"]
