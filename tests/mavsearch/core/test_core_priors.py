"""Prior maps of the four classes (Eq. 16-21): masses by hand, border loss, motion."""

from __future__ import annotations

import math

import numpy as np
import pytest
from core_helpers import make_scenario
from hypothesis import given, settings
from hypothesis import strategies as st

from mavsearch.core.priors import PriorModel, prior_model, ring_headings

# Phi(1) - Phi(0): the mass of N(0, 1) between 0 and 1 sigma.
ONE_SIGMA_HALF = 0.3413447460685429


def model(*targets: dict) -> PriorModel:
    return prior_model(make_scenario(targets=list(targets)))


def test_class1_uniform_eq16() -> None:
    pm = model({"class": 1, "start": [2.5, 2.5]})
    m = pm.target_mass(0, 1234.0)
    assert m.shape == (12, 10)
    np.testing.assert_allclose(m, 1.0 / 120)
    assert m.sum() == pytest.approx(1.0)


def test_class2_cell_mass_by_hand_eq17() -> None:
    # Start on the corner shared by cells (5..6, 4..5); sigma = one cell (100 m).
    pm = model({"class": 2, "start": [6.0, 5.0], "sigma0_m": 100.0})
    m = pm.target_mass(0, 0.0)
    assert m[6, 5] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)
    assert m[5, 4] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)
    assert m.sum() == pytest.approx(1.0, abs=1e-6)


def test_class2_wiener_variance_eq18() -> None:
    # sigma² = 100² + 10² * 100 s = 20000 m².
    pm = model({"class": 2, "start": [6.0, 5.0], "sigma0_m": 100.0, "sigma_e_m": 10.0})
    sigma = math.sqrt(20000.0)
    half = 0.5 * math.erf(100.0 / (sigma * math.sqrt(2.0)))
    assert pm.target_mass(0, 100.0)[6, 5] == pytest.approx(half**2, rel=1e-9)
    # Spreading lowers the peak, and pushes mass over the border: the area is
    # 600 m either side in x and 500 m in y of the start.
    assert pm.target_mass(0, 100.0)[6, 5] < pm.target_mass(0, 0.0)[6, 5]
    inside = math.erf(600 / (sigma * math.sqrt(2))) * math.erf(500 / (sigma * math.sqrt(2)))
    assert pm.target_mass(0, 100.0).sum() == pytest.approx(inside, rel=1e-9)
    assert inside < 0.9999


def test_mass_outside_the_area_is_lost() -> None:
    # A Gaussian centred on the grid's corner keeps a quarter of its mass.
    pm = model({"class": 2, "start": [0.0, 0.0], "sigma0_m": 100.0})
    assert pm.target_mass(0, 0.0).sum() == pytest.approx(0.25, abs=1e-9)
    # ... on an edge (far from corners), half.
    pm = model({"class": 2, "start": [0.0, 5.0], "sigma0_m": 100.0})
    assert pm.target_mass(0, 0.0).sum() == pytest.approx(0.5, abs=1e-6)


def test_class4_translates_along_heading_eq21() -> None:
    pm = model({"class": 4, "start": [2.0, 5.0], "speed_mps": 1.0, "heading_deg": 0.0,
                "sigma0_m": 100.0})
    m = pm.target_mass(0, 200.0)  # 200 m = two cells east
    assert m[4, 5] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)
    assert m[3, 5] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)
    north = model({"class": 4, "start": [6.0, 2.0], "speed_mps": 1.0, "heading_deg": 90.0,
                   "sigma0_m": 100.0}).target_mass(0, 300.0)
    assert north[6, 5] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)


def test_class4_target_that_leaves_takes_its_mass() -> None:
    pm = model({"class": 4, "start": [11.0, 5.0], "speed_mps": 1.0, "heading_deg": 0.0,
                "sigma0_m": 100.0})
    # One sigma from the east border: Phi(1) of the mass is inside.
    assert pm.target_mass(0, 0.0).sum() == pytest.approx(0.5 + ONE_SIGMA_HALF, abs=1e-6)
    assert pm.target_mass(0, 1000.0).sum() < 1e-12


def test_class3_ring_eq19_20() -> None:
    pm = model({"class": 3, "start": [6.0, 5.0], "speed_mps": 1.0, "sigma0_m": 30.0})
    m = pm.target_mass(0, 300.0)  # ring of radius 300 m = 3 cells
    assert m.sum() == pytest.approx(1.0, abs=1e-6)
    xs = (np.arange(12) + 0.5) * 100.0 - 600.0
    ys = (np.arange(10) + 0.5) * 100.0 - 500.0
    r = np.hypot(xs[:, None], ys[None, :])
    # The ring is centred on the start and has the right radius (cell
    # centres blur it by well under half a cell).
    assert (m * xs[:, None]).sum() == pytest.approx(0.0, abs=1e-6)
    assert (m * ys[None, :]).sum() == pytest.approx(0.0, abs=1e-6)
    assert (m * r).sum() == pytest.approx(300.0, abs=25.0)
    # Nothing left at the centre, and the four compass points weigh the same.
    assert m[5:7, 4:6].sum() < 1e-6
    assert m[9, 5] == pytest.approx(m[2, 5], rel=1e-6)
    assert m[9, 5] == pytest.approx(m[6, 8], rel=1e-3)


def test_class3_at_t0_is_the_gaussian() -> None:
    pm = model({"class": 3, "start": [6.0, 5.0], "speed_mps": 1.0, "sigma0_m": 100.0})
    assert pm.target_mass(0, 0.0)[6, 5] == pytest.approx(ONE_SIGMA_HALF**2, rel=1e-9)


def test_existence_combines_independent_targets() -> None:
    t = {"class": 2, "start": [6.0, 5.0], "sigma0_m": 100.0}
    p = model(t, t, {"class": 1, "start": [1.0, 1.0]}).existence(0.0)
    m = ONE_SIGMA_HALF**2
    assert p[6, 5] == pytest.approx(1 - (1 - m) ** 2 * (1 - 1 / 120), rel=1e-9)
    assert p.min() >= 1 / 120 - 1e-12 and p.max() <= 1.0


def test_no_targets_no_probability() -> None:
    assert model().existence(10.0).sum() == 0.0


def test_ring_heading_count_bounds() -> None:
    assert ring_headings(0.0, 100.0) == 8
    assert ring_headings(1e9, 1.0) == 2048
    assert ring_headings(1000.0, 100.0) == math.ceil(2 * math.pi * 1000 / 50)
    # A ring much narrower than a cell needs beads only a quarter cell apart.
    assert ring_headings(1000.0, 1.0, 400.0) == math.ceil(2 * math.pi * 1000 / 100)


def test_narrow_ring_is_smooth_at_cell_scale() -> None:
    # sigma 1 m on 100 m cells: cells on the ring at equal radius weigh alike.
    pm = model({"class": 3, "start": [6.0, 5.0], "speed_mps": 1.0, "sigma0_m": 1.0})
    m = pm.target_mass(0, 350.0)
    assert m.sum() == pytest.approx(1.0, abs=1e-6)
    assert m[9, 5] == pytest.approx(m[2, 5], rel=1e-3)  # east vs west, mirror images
    assert m[9, 5] == pytest.approx(m[6, 8], rel=0.05)  # east vs north


@settings(max_examples=30, deadline=None)
@given(cls=st.integers(2, 4), x=st.floats(0, 12), y=st.floats(0, 10),
       t=st.floats(0, 2000), heading=st.floats(0, 360))
def test_existence_is_a_probability_and_mass_at_most_one(cls: int, x: float, y: float,
                                                         t: float, heading: float) -> None:
    pm = model({"class": cls, "start": [x, y], "speed_mps": 0.5, "heading_deg": heading,
                "sigma0_m": 80.0, "sigma_e_m": 1.0})
    m = pm.target_mass(0, t)
    assert m.min() >= 0.0
    assert m.sum() <= 1.0 + 1e-9
    p = pm.existence(t)
    assert ((p >= 0) & (p <= 1)).all()
