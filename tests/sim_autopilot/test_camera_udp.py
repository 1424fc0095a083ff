"""The camera on the real emulator: frames at the interval, its cell, World.observe's answer."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as M

from mavsearch.geo import footprint_cells
from mavsearch.protocol import CAMERA_FRAME, CameraFrame
from mavsearch.scenario import load_scenario
from mavsearch.world import World

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo.toml"


def frames(gcs: Any, seconds: float) -> list[CameraFrame]:
    out = []
    end = time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        m = gcs.wait("TUNNEL", left, lambda m: m.payload_type == CAMERA_FRAME)
        if m is not None:
            out.append(CameraFrame.decode(bytes(m.payload[: m.payload_length])))
    return out


def test_frames_at_the_interval_with_the_cell_and_the_worlds_detections(
    emulator_factory: Any, tmp_path: Path
) -> None:
    # A footprint of radius 3 over the demo grid sees several targets and false alarms.
    path = tmp_path / "wide.toml"
    path.write_text(DEMO.read_text().replace("footprint_radius = 0", "footprint_radius = 3"))
    scenario = load_scenario(path)
    emu = emulator_factory("--seed", "11", vehicles=None, scenario=path, speed=20.0)
    gcs = emu.gcs(2)
    gcs.connect()
    ack = gcs.command(M.MAV_CMD_IMAGE_START_CAPTURE, 0, 2.0, 6)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    got = frames(gcs, 1.5)  # 30 s of vehicle time: the 6 frames and no more
    assert [f.frame for f in got] == list(range(6))
    t0 = got[0].time_boot_ms
    assert [f.time_boot_ms - t0 for f in got] == [2000 * n for n in range(6)]
    start = scenario.vehicles[1].start  # on the ground: the start cell
    assert {(f.x, f.y) for f in got} == {start}
    world = World(scenario, 11)
    area = scenario.area
    cells = footprint_cells(*start, 3, area.width, area.height)
    for f in got:
        expect = world.observe(2, f.frame, cells).detections()
        assert [(d.x, d.y, d.target_id) for d in f.detections] == expect
    assert sum(len(f.detections) for f in got) > 0  # the comparison was not vacuous
    stop = gcs.command(M.MAV_CMD_IMAGE_STOP_CAPTURE)
    assert stop is not None and stop.result == M.MAV_RESULT_ACCEPTED


def test_without_the_camera_the_command_is_unsupported_and_counters_still_answer(
    emulator_factory: Any,
) -> None:
    from emulator_harness import control

    emu = emulator_factory("--no-camera", "--control-port", "0", scenario=DEMO, vehicles=None,
                           speed=5.0)
    gcs = emu.gcs(2)
    gcs.connect()
    ack = gcs.command(M.MAV_CMD_IMAGE_START_CAPTURE, 0, 5.0, 0)
    assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
    assert frames(gcs, 1.5) == []
    for request in ({"cmd": "counters"}, {"cmd": "counters", "vehicle": 2}):
        answer = control(emu, **request)
        assert answer["cameras"] == {}
        assert answer["links"]["2"]["delivered_messages"] >= 2
