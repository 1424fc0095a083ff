"""The world model: determinism, motion per target class, border exits, sensor statistics."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from mavsearch.geo import footprint_cells, footprints
from mavsearch.scenario import Scenario, parse_scenario
from mavsearch.world import World

CELL = 100.0
STEP = 10.0


def make(targets: list[dict[str, Any]], *, steps: int = 50, width: int = 40, height: int = 30,
         pd: float = 0.9, pf: float = 0.05) -> Scenario:
    return parse_scenario(
        {
            "name": "t",
            "area": {"origin_lat": 47.0, "origin_lon": 8.0, "cell_m": CELL,
                     "width": width, "height": height},
            "time": {"step_s": STEP, "steps": steps},
            "sensor": {"pd": pd, "pf": pf},
            "vehicles": [{"start": [0, 0]}],
            "targets": targets,
        }
    )


def test_same_seed_same_world_different_seed_different() -> None:
    sc = make([{"class": 2, "start": [20.5, 15.5], "sigma0_m": 300.0, "sigma_e_m": 5.0},
               {"class": 3, "start": [10.5, 10.5], "speed_mps": 2.0}])
    a, b, c = World(sc, 7), World(sc, 7), World(sc, 8)
    np.testing.assert_array_equal(a.tracks, b.tracks)
    np.testing.assert_array_equal(a.alive, b.alive)
    assert not np.allclose(a.tracks, c.tracks)


def test_observe_is_a_function_of_its_arguments() -> None:
    sc = make([{"class": 1, "start": [3.5, 3.5]}])
    w = World(sc, 3)
    cells = footprint_cells(3, 3, 2, 40, 30)
    first = w.observe(2, 5, cells)
    for step in range(10):  # other calls in between must not change the answer
        w.observe(1, step, cells)
    again = World(sc, 3).observe(2, 5, cells)
    np.testing.assert_array_equal(first.detected, w.observe(2, 5, cells).detected)
    np.testing.assert_array_equal(first.detected, again.detected)
    # ... and of the seed, the step and the vehicle: false alarms at pf = 0.5 differ.
    noisy = make([{"class": 1, "start": [3.5, 3.5]}], pf=0.5, pd=0.9)
    many = footprint_cells(20, 15, 5, 40, 30)  # 121 cells
    base = World(noisy, 3).observe(2, 5, many).detected
    for seed, vehicle, step in ((4, 2, 5), (3, 1, 5), (3, 2, 6)):
        other = World(noisy, seed).observe(vehicle, step, many).detected
        assert not np.array_equal(base, other), (seed, vehicle, step)


def test_class1_moves_straight_when_heading_given_else_still() -> None:
    sc = make([{"class": 1, "start": [5.5, 5.5], "speed_mps": 1.0, "heading_deg": 90},
               {"class": 1, "start": [20.5, 20.5], "speed_mps": 1.0}])
    w = World(sc, 0)
    k = np.arange(sc.steps + 1)
    np.testing.assert_allclose(w.tracks[:, 0, 0], 5.5)
    np.testing.assert_allclose(w.tracks[:, 0, 1], 5.5 + k * STEP * 1.0 / CELL)
    np.testing.assert_allclose(w.tracks[:, 1], np.broadcast_to([20.5, 20.5], (sc.steps + 1, 2)))


def test_class4_straight_line_from_a_drawn_start() -> None:
    sc = make([{"class": 4, "start": [10.5, 10.5], "speed_mps": 2.0, "heading_deg": 45,
                "sigma0_m": 200.0}])
    w = World(sc, 11)
    step_cells = 2.0 * STEP / CELL
    d = np.diff(w.tracks[:, 0], axis=0)
    np.testing.assert_allclose(d, np.broadcast_to([step_cells / math.sqrt(2)] * 2, d.shape))
    assert not np.allclose(w.tracks[0, 0], [10.5, 10.5])  # the start is drawn, not given


def test_class3_heading_drawn_from_seed_at_known_speed() -> None:
    sc = make([{"class": 3, "start": [20.5, 15.5], "speed_mps": 2.0, "sigma0_m": 100.0}])
    headings = set()
    for seed in range(6):
        d = np.diff(World(sc, seed).tracks[:, 0], axis=0)
        np.testing.assert_allclose(np.hypot(d[:, 0], d[:, 1]), 2.0 * STEP / CELL)
        np.testing.assert_allclose(d, np.broadcast_to(d[0], d.shape))  # straight
        headings.add(round(math.degrees(math.atan2(d[0, 1], d[0, 0])), 3))
    assert len(headings) == 6


def test_class2_wiener_variance_and_start_spread() -> None:
    n, sigma0, sigma_e, steps = 400, 300.0, 10.0, 40
    sc = make([{"class": 2, "start": [200.5, 200.5], "sigma0_m": sigma0, "sigma_e_m": sigma_e}] * n,
              steps=steps, width=400, height=400)
    w = World(sc, 5)
    start_sd = np.std(w.tracks[0] - 200.5) * CELL
    assert start_sd == pytest.approx(sigma0, rel=0.1)
    walk = (w.tracks[-1] - w.tracks[0]) * CELL
    expected_var = sigma_e**2 * steps * STEP  # Eq. 18: variance grows by sigma_e² per second
    assert np.var(walk) == pytest.approx(expected_var, rel=0.12)


def test_border_crossing_is_final() -> None:
    sc = make([{"class": 4, "start": [38.5, 5.5], "speed_mps": 5.0, "heading_deg": 0,
                "sigma0_m": 1.0},
               {"class": 2, "start": [0.5, 15.5], "sigma0_m": 1.0, "sigma_e_m": 30.0}],
              steps=200)
    w = World(sc, 2)
    gone = np.flatnonzero(~w.alive[:, 0])
    assert gone.size and gone[0] <= 4  # 5 m/s over 150 m
    for j in range(2):
        a = w.alive[:, j]
        assert not np.any(a[1:] & ~a[:-1]), "a target came back after leaving"
    assert not w.alive[:, 1].all()  # a random walk starting at the edge leaves within 200 steps
    _, mask = w.positions(sc.duration_s)
    assert not mask[0]
    cells, alive = w.target_cells(10)
    assert not alive[0]
    obs = w.observe(1, 10, cells[:1].clip(0, [39, 29]))
    assert 0 not in obs.target_ids.tolist()


def test_positions_interpolate_between_steps() -> None:
    sc = make([{"class": 4, "start": [10.5, 10.5], "speed_mps": 3.0, "heading_deg": 0}])
    w = World(sc, 0)
    pos, alive = w.positions(2.5 * STEP)
    np.testing.assert_allclose(pos[0], (w.tracks[2, 0] + w.tracks[3, 0]) / 2)
    assert alive[0]


def test_detection_and_false_alarm_rates() -> None:
    pd, pf = 0.8, 0.1
    sc = make([{"class": 1, "start": [5.5, 5.5]}], pd=pd, pf=pf, steps=400)
    w = World(sc, 9)
    occupied = np.array([[5, 5]])
    empty = footprint_cells(20, 20, 3, 40, 30)  # 49 empty cells
    hits = sum(int(w.observe(v, k, occupied).detected[0]) for k in range(400) for v in (1, 2))
    fa = np.mean([w.observe(1, k, empty).detected.mean() for k in range(400)])
    n = 800
    assert abs(hits / n - pd) < 4 * math.sqrt(pd * (1 - pd) / n)
    assert abs(fa - pf) < 4 * math.sqrt(pf * (1 - pf) / (400 * 49))


def test_detections_name_targets_and_false_alarms() -> None:
    sc = make([{"class": 1, "start": [5.5, 5.5]}], pd=1.0, pf=0.5)
    w = World(sc, 1)
    obs = w.observe(1, 0, footprint_cells(5, 5, 1, 40, 30))
    dets = obs.detections()
    assert (5, 5, 0) in dets
    assert all(t == -1 for x, y, t in dets if (x, y) != (5, 5))
    assert len(dets) == 1 + int(obs.false_alarm.sum())
    assert not obs.false_alarm[obs.target_cells].any()


def test_footprint_is_clipped_to_the_grid() -> None:
    assert footprint_cells(0, 0, 0, 4, 3).tolist() == [[0, 0]]
    cells = footprint_cells(0, 2, 1, 4, 3)
    assert sorted(map(tuple, cells.tolist())) == [(0, 1), (0, 2), (1, 1), (1, 2)]
    assert len(footprint_cells(2, 1, 5, 4, 3)) == 12


def _observe_one_by_one(w: World, vehicle: int, step: int, cells: np.ndarray) -> tuple:
    """The sensor for one vehicle as it was written before observe_all (the reference)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    rng = np.random.default_rng([w.seed, 1, int(step), int(vehicle)])
    u = rng.random(len(cells))
    tcell, alive = w.truth.target_cells(step)
    ids = np.flatnonzero(alive)
    hit = np.all(cells[:, None, :] == tcell[ids][None, :, :], axis=2)
    occupied = hit.any(axis=1)
    detected = np.where(occupied, u < w.scenario.sensor.pd, u < w.scenario.sensor.pf)
    c_idx, j_idx = np.nonzero(hit & detected[:, None])
    return cells, detected, detected & ~occupied, ids[j_idx], c_idx


@pytest.mark.parametrize("compiled", [False, True])
@pytest.mark.parametrize("radius", [0, 1, 3])
def test_every_vehicle_at_once_is_each_vehicle_alone_bit_for_bit(radius: int,
                                                                  compiled: bool) -> None:
    """observe_all over many vehicles (some at the edges, footprints clipped, several on one
    cell with targets), with numpy's generators or the compiled draws, equals the
    one-vehicle sensor, array for array."""
    if compiled:
        pytest.importorskip("numba")
    sc = make([{"class": 1, "start": [0.5, 0.5]}, {"class": 1, "start": [20.5, 15.5]},
               {"class": 2, "start": [20.5, 15.5], "sigma0_m": 100.0, "sigma_e_m": 20.0},
               {"class": 3, "start": [39.5, 29.5], "speed_mps": 1.0}], pd=0.7, pf=0.2)
    w = World(sc, 11)
    rng = np.random.default_rng(0)
    centres = np.concatenate([[[0, 0], [39, 29], [20, 15], [20, 15], [0, 29]],
                              np.stack([rng.integers(0, 40, 20), rng.integers(0, 30, 20)], 1)])
    vehicles = np.arange(1, len(centres) + 1)
    for step in (0, 1, 7, 49):
        cells, inside = footprints(centres, radius, 40, 30)
        got = w.observe_all(vehicles, step, cells, inside, compiled)
        for i, v in enumerate(vehicles):
            fp = footprint_cells(int(centres[i, 0]), int(centres[i, 1]), radius, 40, 30)
            want = _observe_one_by_one(w, int(v), step, fp)
            obs = got[i]
            assert obs.vehicle == v and obs.step == step
            for a, b in zip((obs.cells, obs.detected, obs.false_alarm, obs.target_ids,
                             obs.target_cells), want, strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            # World.observe, the one the emulator's camera asks, is the same sensor.
            one = w.observe(int(v), step, fp)
            assert np.array_equal(one.detected, obs.detected)
            assert np.array_equal(one.target_ids, obs.target_ids)
    assert any(len(o.target_ids) for o in got)  # targets were seen: the hit path ran


def test_a_vehicles_stream_is_seeded_by_seed_1_step_vehicle() -> None:
    """The sensor's generator (its uint32 entropy below 2**32, a list above) is
    default_rng([seed, 1, step, vehicle]), the stream the module promises."""
    from mavsearch.world.sensor import _entropy

    for seed, step, vehicle in ((0, 0, 1), (11, 599, 64), (2**32 - 1, 7, 3), (2**40 + 5, 7, 3)):
        want = np.random.default_rng([seed, 1, step, vehicle]).random(9)
        got = np.random.default_rng(_entropy(seed, step, vehicle)).random(9)
        assert np.array_equal(want, got)


def test_the_compiled_draws_are_numpys_generator() -> None:
    """mavsearch.world._compiled.uniforms (SeedSequence and PCG64 in numba) gives
    default_rng(words).random(n) bit for bit: random 32-bit entropies and the edges
    (0, 2**32 - 1), 1 to 40 draws each."""
    pytest.importorskip("numba")
    from mavsearch.world import _compiled

    rng = np.random.default_rng(3)
    words = rng.integers(0, 2**32, (400, 4), dtype=np.uint64).astype(np.uint32)
    words[:3] = [[0, 1, 0, 1], [0, 0, 0, 0], [2**32 - 1] * 4]
    for n in (1, 40):
        out = np.empty((len(words), n))
        _compiled.uniforms(words, out)
        want = np.array([np.random.default_rng(w).random(n) for w in words])
        assert np.array_equal(out, want)
