"""Geodesy: grid cells <-> WGS-84 latitude/longitude, through pyproj.

The grid is laid on a local azimuthal-equidistant plane centred on the
scenario's origin (the south-west corner of cell (0, 0)), x east and y north
in metres.  Over a search area of tens of kilometres this plane is accurate to
centimetres, and pyproj does the ellipsoid maths.  A leaf module: the drivers
and the emulator both place vehicles and targets through it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pyproj import Geod, Transformer

from mavsearch.scenario import Area

WGS84 = Geod(ellps="WGS84")


@dataclass(frozen=True)
class GridGeo:
    """Converts between grid coordinates (cells, fractional allowed) and lat/lon."""

    origin_lat: float
    origin_lon: float
    cell_m: float
    _to_plane: Transformer = field(init=False, repr=False, compare=False)
    _to_geo: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        plane = (
            f"+proj=aeqd +lat_0={self.origin_lat} +lon_0={self.origin_lon} "
            "+x_0=0 +y_0=0 +ellps=WGS84 +units=m"
        )
        object.__setattr__(
            self, "_to_plane", Transformer.from_crs("EPSG:4326", plane, always_xy=True)
        )
        object.__setattr__(
            self, "_to_geo", Transformer.from_crs(plane, "EPSG:4326", always_xy=True)
        )

    @classmethod
    def from_area(cls, area: Area) -> GridGeo:
        return cls(area.origin_lat, area.origin_lon, area.cell_m)

    def metres_to_latlon(self, east_m: float, north_m: float) -> tuple[float, float]:
        lon, lat = self._to_geo.transform(east_m, north_m)
        return float(lat), float(lon)

    def latlon_to_metres(self, lat: float, lon: float) -> tuple[float, float]:
        east, north = self._to_plane.transform(lon, lat)
        return float(east), float(north)

    def grid_to_latlon(self, gx: float, gy: float) -> tuple[float, float]:
        """Grid coordinates (in cells; cell centres are at +0.5) to (lat, lon)."""
        return self.metres_to_latlon(gx * self.cell_m, gy * self.cell_m)

    def cell_center_latlon(self, x: int, y: int) -> tuple[float, float]:
        return self.grid_to_latlon(x + 0.5, y + 0.5)

    def latlon_to_grid(self, lat: float, lon: float) -> tuple[float, float]:
        east, north = self.latlon_to_metres(lat, lon)
        return east / self.cell_m, north / self.cell_m

    def latlon_to_cell(self, lat: float, lon: float) -> tuple[int, int]:
        gx, gy = self.latlon_to_grid(lat, lon)
        return math.floor(gx), math.floor(gy)

    def grid_to_latlon_many(self, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Vectorised :meth:`grid_to_latlon`: arrays of grid coordinates to (lat, lon) arrays."""
        lon, lat = self._to_geo.transform(np.asarray(gx) * self.cell_m,
                                          np.asarray(gy) * self.cell_m)
        return np.asarray(lat, dtype=np.float64), np.asarray(lon, dtype=np.float64)

    def latlon_to_grid_many(self, lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
        """Vectorised: arrays of lat/lon to an (n, 2) array of grid coordinates."""
        east, north = self._to_plane.transform(np.asarray(lon), np.asarray(lat))
        return np.column_stack([np.asarray(east), np.asarray(north)]) / self.cell_m


def distance_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    """Geodesic distance on WGS-84."""
    _, _, dist = WGS84.inv(lon1, lat1, lon2, lat2)
    return float(dist)


def footprint_cells(x: int, y: int, radius: int, width: int, height: int) -> np.ndarray:
    """Cells a sensor at cell (x, y) sees: the (2r+1)² square around it, clipped to the grid.

    Returns an ``(m, 2)`` int array in row-major order (x slowest).  Radius 0
    is the cell itself (the paper's footprint).  Geometry only: the world's
    sensor draws over these cells, and a driver turns a camera frame's cell
    into the cells its agent observed with it.
    """
    x0, x1 = max(0, x - radius), min(width, x + radius + 1)
    y0, y1 = max(0, y - radius), min(height, y + radius + 1)
    nx, ny = max(x1 - x0, 0), max(y1 - y0, 0)
    if nx == 1 and ny == 1:  # the paper's one-cell footprint: one call, not a grid's five
        return np.array([[x0, y0]], dtype=np.int64)
    out = np.empty((nx * ny, 2), dtype=np.int64)
    out[:, 0] = np.repeat(np.arange(x0, x1, dtype=np.int64), ny)  # x slowest
    out[:, 1] = np.tile(np.arange(y0, y1, dtype=np.int64), nx)
    return out


@lru_cache(maxsize=16)
def _square(radius: int) -> np.ndarray:
    """(s, 2) the offsets of a (2r+1)² footprint, x slowest (read-only, made once per r)."""
    d = np.arange(-radius, radius + 1, dtype=np.int64)
    dx, dy = np.meshgrid(d, d, indexing="ij")
    out = np.stack([dx.ravel(), dy.ravel()], axis=1)
    out.setflags(write=False)
    return out


def footprints(centres: np.ndarray, radius: int, width: int,
               height: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`footprint_cells` of many sensors at once, without a loop over them.

    ``centres`` (n, 2) cells; returns ``cells`` (n, s, 2) with s = (2r+1)², each
    row the whole square in row-major order (x slowest), and ``inside`` (n, s):
    ``cells[i][inside[i]]`` is ``footprint_cells(*centres[i], ...)``, cell for cell.
    """
    c = np.asarray(centres, dtype=np.int64).reshape(-1, 2)
    cells = c[:, None, :] + _square(radius)[None, :, :]
    inside = ((cells[..., 0] >= 0) & (cells[..., 0] < width)
              & (cells[..., 1] >= 0) & (cells[..., 1] < height))
    return cells, inside
