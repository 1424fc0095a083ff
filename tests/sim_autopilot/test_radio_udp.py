"""The radio on the real emulator: RADIO_TX from one ground side, RADIO_RX at the others."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M

from mavsearch.protocol import RADIO_RX, RADIO_TX, decode_radio_rx

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo.toml"


def line_scenario(tmp_path: Path, range_m: float) -> Path:
    """The demo with its vehicles at cells (1,0), (3,0), (10,0): 200 m and 900 m from vehicle 1."""
    text = DEMO.read_text()
    for old, new in (("[1, 0]", "[1, 0]"), ("[14, 0]", "[3, 0]"), ("[8, 11]", "[10, 0]")):
        text = text.replace(f"start = {old}", f"start = {new}")
    head, _, _ = text.partition("[radio]")
    path = tmp_path / "line.toml"
    path.write_text(head + f"[radio]\nschedule = [{{ t_s = 0.0, range_m = {range_m} }}]\n")
    return path


def radio_tx(payload: bytes, target: int) -> Any:
    padded = list(payload.ljust(128, b"\0"))
    return M.MAVLink_tunnel_message(target, 1, RADIO_TX, len(payload), padded)


def heard(gcs: Any, seconds: float) -> list[tuple[int, bytes]]:
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        m = gcs.wait("TUNNEL", left, lambda m: m.payload_type == RADIO_RX)
        if m is not None:
            out.append(decode_radio_rx(bytes(m.payload[: m.payload_length])))
    return out


def test_radio_delivers_within_r_and_not_beyond(emulator_factory: Any, tmp_path: Path) -> None:
    emu = emulator_factory(vehicles=None, scenario=line_scenario(tmp_path, 800.0), speed=5.0)
    gcs = [emu.gcs(i) for i in (1, 2, 3)]
    for g in gcs:
        g.connect()
    gcs[0].send(radio_tx(b"evidence from 1", 1))
    assert heard(gcs[1], 1.0) == [(1, b"evidence from 1")]  # 200 m away
    assert heard(gcs[2], 0.3) == []  # 900 m away
    assert heard(gcs[0], 0.1) == []  # never back to the sender
    gcs[2].send(radio_tx(b"from 3", 3))
    assert heard(gcs[1], 1.0) == [(3, b"from 3")]  # 700 m: within 800 m
    assert heard(gcs[0], 0.3) == []  # 900 m


def test_radio_delivers_nothing_while_r_is_zero(emulator_factory: Any, tmp_path: Path) -> None:
    emu = emulator_factory(vehicles=None, scenario=line_scenario(tmp_path, 0.0), speed=5.0)
    gcs = [emu.gcs(i) for i in (1, 2)]
    for g in gcs:
        g.connect()
    gcs[0].send(radio_tx(b"anyone?", 1))
    assert heard(gcs[1], 0.5) == []


def test_radio_range_flag_overrides_the_scenario(emulator_factory: Any, tmp_path: Path) -> None:
    emu = emulator_factory(
        "--radio-range", "1000", vehicles=None, scenario=line_scenario(tmp_path, 0.0), speed=5.0
    )
    gcs = [emu.gcs(i) for i in (1, 2, 3)]
    for g in gcs:
        g.connect()
    gcs[0].send(radio_tx(b"x", 1))
    assert heard(gcs[1], 1.0) == [(1, b"x")]
    assert heard(gcs[2], 0.5) == [(1, b"x")]
