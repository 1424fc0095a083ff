"""C_i(k) from cell positions and R (Eq. 26-27)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core.comm import comm_matrix, comm_sets, distances_m


def test_distances_and_range_by_hand() -> None:
    cells = np.array([[0, 0], [3, 4], [10, 0]])
    d = distances_m(cells, 100.0)
    assert d[0, 1] == 500.0 and d[0, 2] == 1000.0
    assert d[1, 2] == np.hypot(7, 4) * 100.0
    c = comm_matrix(cells, 500.0, 100.0)  # R inclusive
    assert c.tolist() == [[False, True, False], [True, False, False], [False, False, False]]
    sets = comm_sets(cells, 810.0, 100.0)
    assert [s.tolist() for s in sets] == [[1], [0, 2], [1]]
    assert not comm_matrix(cells, 0.0, 100.0).any()


def test_dead_uavs_talk_to_no_one() -> None:
    cells = np.array([[0, 0], [0, 1], [1, 0]])
    c = comm_matrix(cells, 1e9, 100.0, alive=np.array([True, False, True]))
    assert c.tolist() == [[False, False, True], [False, False, False], [True, False, False]]


def test_zero_range_is_a_jammed_radio_even_in_one_cell() -> None:
    assert not comm_matrix(np.array([[2, 2], [2, 2]]), 0.0, 100.0).any()
    assert comm_matrix(np.array([[2, 2], [2, 2]]), 1.0, 100.0)[0, 1]


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 30), st.integers(0, 30)), min_size=1, max_size=8),
       st.floats(0, 5000))
def test_symmetric_and_matches_pairwise(cells: list[tuple[int, int]], r: float) -> None:
    a = np.array(cells)
    c = comm_matrix(a, r, 100.0)
    assert (c == c.T).all() and not c.diagonal().any()
    for i in range(len(a)):
        for j in range(len(a)):
            if i != j:
                d = 100.0 * ((a[i, 0] - a[j, 0]) ** 2 + (a[i, 1] - a[j, 1]) ** 2) ** 0.5
                assert c[i, j] == (r > 0 and d <= r + 1e-9)
