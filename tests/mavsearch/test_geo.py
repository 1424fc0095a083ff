"""Grid <-> lat/lon through pyproj, checked against independent geodesic distances."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.geo import GridGeo, distance_m

ORIGIN = (47.397742, 8.545594)


@pytest.fixture(scope="module")
def geo() -> GridGeo:
    return GridGeo(*ORIGIN, cell_m=1000.0)


def test_origin_is_south_west_corner_of_cell_zero(geo: GridGeo) -> None:
    lat, lon = geo.grid_to_latlon(0.0, 0.0)
    assert lat == pytest.approx(ORIGIN[0], abs=1e-9)
    assert lon == pytest.approx(ORIGIN[1], abs=1e-9)
    assert geo.latlon_to_cell(*geo.cell_center_latlon(0, 0)) == (0, 0)


def test_cell_spacing_matches_geodesic_distance(geo: GridGeo) -> None:
    # 10 cells east and 10 cells north of the origin are 10 km away on the ellipsoid.
    east = geo.grid_to_latlon(10.0, 0.0)
    north = geo.grid_to_latlon(0.0, 10.0)
    assert distance_m(*ORIGIN, *east) == pytest.approx(10_000.0, abs=0.5)
    assert distance_m(*ORIGIN, *north) == pytest.approx(10_000.0, abs=0.5)
    # North is north: same longitude, larger latitude.
    assert north[1] == pytest.approx(ORIGIN[1], abs=1e-9)
    assert north[0] > ORIGIN[0]
    diag = geo.grid_to_latlon(30.0, 40.0)
    assert distance_m(*ORIGIN, *diag) == pytest.approx(50_000.0, rel=1e-4)


@settings(max_examples=50, deadline=None)
@given(st.floats(-5, 45), st.floats(-5, 35))
def test_round_trip(gx: float, gy: float) -> None:
    geo = GridGeo(*ORIGIN, cell_m=250.0)
    back = geo.latlon_to_grid(*geo.grid_to_latlon(gx, gy))
    assert back == pytest.approx((gx, gy), abs=1e-6)


def test_vectorised_matches_scalar(geo: GridGeo) -> None:
    pts = [geo.cell_center_latlon(x, y) for x, y in [(0, 0), (5, 3), (39, 29)]]
    lat = np.array([p[0] for p in pts])
    lon = np.array([p[1] for p in pts])
    grid = geo.latlon_to_grid_many(lat, lon)
    assert np.allclose(grid, [[0.5, 0.5], [5.5, 3.5], [39.5, 29.5]], atol=1e-6)
    assert not math.isnan(grid.sum())
