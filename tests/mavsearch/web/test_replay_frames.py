"""``mavsearch view DIR`` replays what the live page showed, from flight.jsonl alone.

A flight against the emulator is watched step by step the way the live map
watches it (``live_frame`` of the runner after each step); its log, read back
by :func:`mavsearch.web.replay.flight_frames`, must give the same frames.
"""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mavsearch.errors import UsageError
from mavsearch.fly.flightlog import MAP_LEVELS, FlightLog, decode_map, encode_map, map_every
from mavsearch.fly.replay import read_log
from mavsearch.web.replay import flight_frames, replay_of

REPO = Path(__file__).resolve().parents[3]
DEMO = REPO / "missions" / "demo.toml"


def test_a_map_survives_its_record_to_a_255th_of_its_maximum() -> None:
    rng = np.random.default_rng(3)
    a = rng.random((60, 50)) ** 4 * 0.3  # skewed, like a p map
    rec = json.loads(json.dumps(encode_map(a)))
    back = decode_map(rec)
    assert back.shape == a.shape
    assert np.max(np.abs(back - a)) <= a.max() / MAP_LEVELS / 2 + 1e-12
    assert len(rec["u8"]) < a.size * 1.4  # a byte a cell at most, base64's third on top
    assert not decode_map(encode_map(np.zeros((4, 3)))).any()
    assert map_every(120) == 1 and map_every(600) == 4  # at most about 150 maps a flight
    with pytest.raises(ValueError, match="holds"):
        decode_map({**rec, "w": 59})


def _approx(a: list[float], b: list[float], tol: float) -> bool:
    return len(a) == len(b) and bool(np.allclose(a, b, atol=tol, rtol=0))


@pytest.mark.timeout(300)
def test_the_replay_of_a_flight_is_what_the_live_page_showed(emulator_factory: Any,
                                                              tmp_path: Path) -> None:
    from mavsearch.fly.link import parse_url
    from mavsearch.fly.runner import FlyOptions, Runner
    from mavsearch.scenario import load_scenario
    from mavsearch.web.frames import live_frame

    steps = 24
    emu = emulator_factory(vehicles=3, speed=40.0, scenario=DEMO)
    opts = FlyOptions(scenario=load_scenario(DEMO), steps=steps,
                      endpoints=[parse_url(f"udpin:127.0.0.1:{p}") for p in emu.gcs_ports])
    log = FlightLog(tmp_path / "flight.jsonl")
    live: list[dict[str, Any]] = []
    runner = Runner(opts, log, on_update=lambda r: live.append(
        json.loads(json.dumps(live_frame(r)))))  # what the browser got, through JSON
    asyncio.run(runner.run())
    log.close()
    replay = flight_frames(read_log(tmp_path / "flight.jsonl"))

    assert len(live) == len(replay) == steps
    assert any(f["detections"] for f in live)  # the cameras saw targets (or false alarms)
    # Exchanges, links and failures are compared step by step, whatever they were: how many
    # maps the radio carried depends on where the vehicles flew and on the machine's load.
    tracks: dict[int, list[list[int]]] = {}
    for a, b in zip(live, replay, strict=True):
        for key in ("k", "t", "steps", "coverage", "exchanges", "captured", "range_m",
                    "links", "failures", "detections"):
            assert a[key] == b[key], (a["k"], key)
        key = lambda c: (c["x"], c["y"], c["vehicle"])  # noqa: E731
        assert sorted(a["captures"], key=key) == sorted(b["captures"], key=key)
        assert _approx(a["psi"], b["psi"], 1e-9)  # Eq. 23 rebuilt from the observed cells
        # The p map: 8 bits under its maximum, then rounded to 3 decimals as the page gets it.
        assert "p" in b and _approx(a["p"], b["p"], max(a["p"]) / MAP_LEVELS + 1.5e-3)
        for u, v in zip(a["vehicles"], b["vehicles"], strict=True):
            assert u["n"] == v["n"] and u["status"] == v["status"] and u["mode"] == v["mode"]
            assert math.isclose(u["x"], v["x"], abs_tol=2e-3)
            assert math.isclose(u["y"], v["y"], abs_tol=2e-3)
            assert u["hdg"] == v["hdg"] and v["hdg"] is not None
            if v["flew"]:
                assert u["plan"] == v["plan"] and len(v["plan"]) == 3  # horizon q = 3
                tracks.setdefault(v["n"], []).append(v["cell"])
            assert u["track"] == tracks.get(v["n"], [])  # the page builds it so


def test_a_malformed_maps_record_is_one_clear_error(tmp_path: Path) -> None:
    sc_text = DEMO.read_text()
    recs = [
        {"kind": "run", "wall_s": 0.0, "scenario_file": str(DEMO), "scenario_toml": sc_text,
         "origin": [47.397742, 8.545594], "steps": 1},
        {"kind": "step", "wall_s": 1.0, "step": 0, "alive": [True] * 3,
         "cells": [[1, 0], [14, 0], [8, 11]], "headings": [2, 2, 6], "exchanges": 0,
         "range_m": 600.0, "coverage": 0.01, "observed": [], "captures": [],
         "status": ["searching"] * 3, "speed_factor": 10.0},
        {"kind": "maps", "wall_s": 1.0, "step": 0, "p": {"w": 16, "h": 12, "max": 1.0,
                                                       "u8": "bm9wZQ=="}},
    ]
    (tmp_path / "flight.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    with pytest.raises(UsageError, match="maps record of step 0 is malformed"):
        replay_of(tmp_path)
    recs.pop()
    (tmp_path / "flight.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    _sc, frames = replay_of(tmp_path)  # a killed flight: no summary.json, still replayed
    assert [f["k"] for f in frames] == [0] and "p" not in frames[0]
    assert [v["hdg"] for v in frames[0]["vehicles"]] == [None] * 3  # no position heard


@pytest.mark.parametrize("radius", [0, 1, 2])
def test_the_replay_counts_every_sensors_footprint(radius: int) -> None:
    from mavsearch.web.replay import observe

    cells = np.array([[0, 0], [5, 3], [15, 11], [14, 0], [5, 3]])
    got = np.zeros((16, 12), dtype=np.int64)
    observe(got, cells, radius)
    want = np.zeros_like(got)
    for x, y in cells:  # the (2r+1)^2 square, clipped to the grid, once per sensor
        want[max(0, x - radius):x + radius + 1, max(0, y - radius):y + radius + 1] += 1
    assert (got == want).all() and got.max() == 2  # (5, 3) twice: two observations
