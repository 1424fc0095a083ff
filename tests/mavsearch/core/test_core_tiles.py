"""The radio-free split of the area (core/tiles.py) and the shares it gives
(``share_split``, docs/algorithm.md)."""

from __future__ import annotations

import numpy as np
import pytest
from core_helpers import make_scenario

from mavsearch.core.agent import Agent
from mavsearch.core.tiles import index_tiles


@pytest.mark.parametrize(("w", "h", "starts", "sizes"), [
    # The §5.5 mission: four corners, a 2 x 2 split of 20 x 15 cells.
    (40, 30, [(5, 0), (35, 28), (5, 29), (35, 0)], [300, 300, 300, 300]),
    # The 6-UAV hard mission: 3 x 2 tiles, columns of 17 / 16 / 17 cells.
    (50, 40, [(8, 0), (8, 39), (25, 0), (25, 39), (42, 0), (42, 39)],
     [340, 340, 320, 320, 340, 340]),
    # Three UAVs on 16 x 12: three strips are squarer than 2 + 1 rows.
    (16, 12, [(1, 0), (14, 0), (8, 11)], [60, 60, 72]),
])
def test_tiles_split_the_area_evenly_and_near_each_start(w: int, h: int, starts: list,
                                                         sizes: list[int]) -> None:
    owner = index_tiles(w, h, starts)
    assert owner.shape == (w, h)
    assert np.bincount(owner.ravel(), minlength=len(starts)).tolist() == sizes
    for i, (x, y) in enumerate(starts):
        assert owner[x, y] == i  # every start lies in its own tile here


def test_tiles_depend_on_the_mission_only() -> None:
    # Every UAV computes the split alone: the same inputs, the same split.
    starts = [(0, 0), (9, 9), (0, 9), (9, 0), (5, 5)]
    a, b = index_tiles(10, 10, starts), index_tiles(10, 10, list(starts))
    assert np.array_equal(a, b) and set(np.unique(a)) == set(range(5))


def test_more_uavs_than_cells_leaves_some_without_a_tile() -> None:
    owner = index_tiles(3, 2, [(0, 0)] * 8)
    assert len(set(owner.ravel().tolist())) == 6


def _agent(split: str) -> Agent:
    sc = make_scenario(area={"width": 40, "height": 30},
                       planner={"algorithm": "improved", "share_split": split},
                       vehicles=[{"start": [x, y], "heading_deg": 0, "speed_mps": 29.0}
                                 for x, y in [(5, 0), (35, 28), (5, 29), (35, 0)]])
    return Agent(0, sc)


@pytest.mark.parametrize("split", ["tiles", "tiles-solo"])
def test_a_uav_that_heard_nobody_heads_for_its_own_tile(split: str) -> None:
    a, vor = _agent(split), _agent("voronoi")
    # Its own quadrant (x < 20, y < 15) searched but for one far cell; the rest unsearched.
    for ag in (a, vor):
        ag.maps.counts[:20, :15] = 1
        ag.maps.counts[19, 14] = 0
    assert vor._share() is None
    share = a._share()
    assert share is not None and share.sum() == 300 and share[0, 0] and not share[20, 0]
    f_tile, f_all = a._frontier(), vor._frontier()
    assert f_tile is not None and f_all is not None
    # From (5, 0): the tile's one hole at (19, 14) rather than the unsearched x = 20 column.
    assert f_tile[5, 0] == pytest.approx(np.hypot(14, 14))
    assert f_all[5, 0] == pytest.approx(15.0)
    # Once its tile is searched it takes every unsearched cell, as without tiles.
    a.maps.counts[19, 14] = 1
    vor.maps.counts[19, 14] = 1
    assert np.array_equal(a._frontier(), vor._frontier())


def test_heard_neighbours_split_their_tiles_and_leave_the_others_alone() -> None:
    tiles, solo, vor = _agent("tiles"), _agent("tiles-solo"), _agent("voronoi")
    for ag in (tiles, solo, vor):
        ag._last_seen = {3: (0, (30, 5))}  # UAV 3 (tile x >= 20, y < 15) heard at step 0
    # tiles-solo: once anyone is heard, the Voronoi split of the whole area.
    assert np.array_equal(solo._share(), vor._share())
    share = tiles._share()
    # Only the two tiles of y < 15, split between (5, 0) and (30, 5).
    assert not share[:, 15:].any() and share[:5, :15].all() and not share[30:, :15].any()
    assert np.array_equal(share, vor._share() & (np.arange(30) < 15)[None, :])
