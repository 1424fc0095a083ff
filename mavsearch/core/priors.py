"""Prior target maps of the four prior classes and their prediction (paper §3.1, Eq. 15-21).

Units: positions come in cells (centres at +0.5, scenario convention), all
spreads in metres; internally everything is in metres, cell (x, y) spanning
``[x*c, (x+1)*c) x [y*c, (y+1)*c)`` with c = ``area.cell_m``.

Each target's density is integrated over every cell (the Gaussians are
separable, so a cell's mass is the product of two differences of erf at the
cell edges).  Mass that lies outside the area is simply not in any cell:
a target whose prior drifts across the border takes that much probability
with it, as the world removes targets that leave.

The per-target cell masses m_j are combined into the probability that the
cell holds at least one target, ``p = 1 - prod_j (1 - m_j)`` (targets
independent), which is the map p of Eq. 15.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy.special import erf
from threadpoolctl import ThreadpoolController

from mavsearch.core import kernels
from mavsearch.scenario import Area, Scenario, TargetSpec

__all__ = ["PriorModel", "gaussian_cell_mass", "prior_model", "ring_headings"]

_SQRT2 = math.sqrt(2.0)
ERF_SATURATED = 6.0  # erf(z) == 1.0 exactly for z >= 5.922 in float64
_ERF_MASK_MIN = 256  # below this many edges x components, erf everywhere is cheaper
_BLAS_LIMIT_MIN = 128 * 128  # cells from which the one-thread limit pays (see below)
_BLAS: ThreadpoolController | None = None


def _one_blas_thread() -> object:
    """A context that runs BLAS on one thread (the ring mixture's matrix product).

    The products here are small (W x k x H); on a loaded 2-core machine a
    multi-threaded BLAS spent 20 times longer waiting for its second thread
    than computing (docs/performance.md).  The result is the same: BLAS
    splits the output among threads, not the sum.
    """
    global _BLAS
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


def _axis_mass(edges: np.ndarray, mu: np.ndarray, sigma: float | np.ndarray) -> np.ndarray:
    """(k, n) mass of N(mu_k, sigma_k²) in each of the n intervals between ``edges``.

    ``sigma`` one for all components or (k,) one each (components of several
    targets at once: every number is the one a target alone gives, element by element).
    """
    scale = sigma * _SQRT2
    if kernels.enabled():
        return kernels.axis_mass(edges, mu, scale if np.ndim(scale) else np.full(len(mu), scale))
    z = (edges[None, :] - mu[:, None]) / (scale[:, None] if np.ndim(scale) else scale)
    if z.size < _ERF_MASK_MIN:
        return 0.5 * np.diff(erf(z), axis=1)
    # erf is exactly +-1 in float64 beyond ERF_SATURATED (tests check it): evaluate it
    # only nearer, a few edges per component instead of the whole axis.
    e = np.sign(z)
    near = np.abs(z) < ERF_SATURATED
    e[near] = erf(z[near])
    return 0.5 * np.diff(e, axis=1)


def _mixture(mx: np.ndarray, my: np.ndarray) -> np.ndarray:
    """(W, H) equal-weight mixture of the separable components mx (k, W), my (k, H)."""
    if len(mx) == 1:
        # One component: the product's one term per cell, without BLAS and the
        # division by 1 (the same numbers: a single rounded multiply either way).
        return mx[0][:, None] * my[0][None, :]
    # Separable: sum_k mx[k, w] * my[k, h] / k, one matrix product.
    return (mx.T @ my) / len(mx)


@lru_cache(maxsize=4096)
def _ring_directions(k: int) -> np.ndarray:
    """(k, 2) unit vectors of the ring's k headings, (i + 0.5) 2π/k (read-only, per k)."""
    ring = (np.arange(k) + 0.5) * (2.0 * math.pi / k)
    out = np.stack([np.cos(ring), np.sin(ring)], axis=1)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=4096)
def _ring_twins(k: int) -> tuple[np.ndarray, np.ndarray]:
    """For a ring of k beads, (k,) offsets to each bead's mirror image whose centre may be
    the same double, along x and along y (0: none; read-only, per k).

    cos θ_i = cos θ_(k-1-i) and, for even k, sin θ_i = sin θ_(k/2-1-i) (mod k, the
    other half likewise), with θ_i = (i + 0.5) 2π/k: the erf of the later of two is the
    earlier's when their centres are the same double (:func:`kernels.axis_mass` checks).
    """
    i = np.arange(k)
    tx = np.where(k - 1 - i < i, k - 1 - 2 * i, 0)
    if k % 2:
        ty = np.zeros(k, dtype=np.int64)
    else:
        j = np.where(i < k // 2, k // 2 - 1 - i, 3 * k // 2 - 1 - i)
        ty = np.where(j < i, j - i, 0)
    out = (tx.astype(np.int64), ty.astype(np.int64))
    for a in out:
        a.setflags(write=False)
    return out


_NO_TWIN = np.zeros(1, dtype=np.int64)
_NO_TWIN.setflags(write=False)


def _edges(area: Area) -> tuple[np.ndarray, np.ndarray]:
    return (np.arange(area.width + 1, dtype=float) * area.cell_m,
            np.arange(area.height + 1, dtype=float) * area.cell_m)


def gaussian_cell_mass(area: Area, centres_m: np.ndarray, sigma_m: float) -> np.ndarray:
    """(W, H) mass of the equal-weight mixture of isotropic Gaussians at ``centres_m`` (k, 2).

    Eq. 17/18 with the normalised 2-D Gaussian; a mixture of k components is
    how Eq. 19-20's ring integral is done numerically (equal weights 1/k).
    """
    centres_m = np.atleast_2d(np.asarray(centres_m, dtype=float))
    ex, ey = _edges(area)
    return _mixture(_axis_mass(ex, centres_m[:, 0], sigma_m),
                    _axis_mass(ey, centres_m[:, 1], sigma_m))


def ring_headings(radius_m: float, sigma_m: float, cell_m: float = 0.0) -> int:
    """Number of headings for the ring integral of Eq. 19-20.

    Neighbouring ring points are at most half of max(sigma, cell/2) apart:
    the mixture of Gaussians is then indistinguishable from the continuous
    ring once integrated over cells (a narrow ring needs no finer beads than
    a quarter cell).  Capped at 2048 headings.
    """
    spacing = 0.5 * max(sigma_m, 0.5 * cell_m)
    n = math.ceil(2.0 * math.pi * radius_m / spacing)
    return int(min(max(n, 8), 2048))


@dataclass(frozen=True)
class _Plan:
    """The layout of the moving targets' components for :meth:`PriorModel.
    _compiled_existence` (read-only arrays): per target its count of components, the
    rings' mirror beads along x and y (:func:`_ring_twins`), the rows and maps of
    :func:`kernels.existence`, and what each of those maps is: None for a class-1
    target's uniform map, a ring's (first row, count) for its mixture."""

    counts: np.ndarray
    twin_x: np.ndarray
    twin_y: np.ndarray
    rows: np.ndarray
    which: np.ndarray
    maps: tuple[tuple[int, int] | None, ...]


class PriorModel:
    """Prior maps for mission time t from the targets' prior classes.

    What does not depend on t (the class-1 uniform map, start positions in
    metres) is computed once; ``existence(t)`` results are cached per t
    because every agent of a run asks for the same times.
    """

    def __init__(self, area: Area, targets: Sequence[TargetSpec]) -> None:
        self.area = area
        self.targets = tuple(targets)
        self.shape = (area.width, area.height)
        # Eq. 16: density 1/(W*H) per cell-area over the whole area.
        self._uniform = np.full(self.shape, 1.0 / (area.width * area.height))
        self._ex, self._ey = _edges(area)
        # Each target's start in metres (read-only; its mixture's centres start from it).
        # (None for class 1: the planner knows no start of it.)
        self._x0: list[np.ndarray | None] = [
            None if t.start is None else np.array([t.start[0] * area.cell_m,
                                                   t.start[1] * area.cell_m])
            for t in self.targets]
        for x0 in self._x0:
            if x0 is not None:
                x0.setflags(write=False)
        # Class 4's unit vector of its known heading (Eq. 21), made once per target.
        self._dir: list[np.ndarray | None] = [
            None if t.target_class != 4 else
            np.array([math.cos(math.radians(t.heading_deg or 0.0)),
                      math.sin(math.radians(t.heading_deg or 0.0))])
            for t in self.targets]
        self._cache: dict[float, np.ndarray] = {}
        # The product of Eq. 15 over the leading targets whose mass does not depend
        # on t (class 1): the same factors, multiplied in the same order, once.
        self._lead = 0
        while self._lead < len(self.targets) and self.targets[self._lead].target_class == 1:
            self._lead += 1
        self._lead_miss: np.ndarray | None = None
        # The targets after the leading ones whose mass moves with t (classes 2-4), and
        # the layouts of their components by count (_plan).
        self._moving = tuple(j for j in range(self._lead, len(self.targets))
                             if self.targets[j].target_class != 1)
        self._plans: dict[tuple[int, ...], _Plan] = {}

    def _components(self, j: int, t_s: float) -> tuple[np.ndarray, float]:
        """Target j's density at t as an equal-weight Gaussian mixture: (k, 2) centres in
        metres and the common sigma (not for class 1)."""
        tgt = self.targets[j]
        x0 = self._x0[j]
        assert x0 is not None  # classes 2-4: the prior's start (Eq. 17-21)
        # Eq. 18 with SPEC's fix: variance sigma0² + sigma_e²·t.
        sigma = math.sqrt(tgt.sigma0_m**2 + tgt.sigma_e_m**2 * max(t_s, 0.0))
        if tgt.target_class == 2:
            return x0[None, :], sigma
        r = tgt.speed_mps * max(t_s, 0.0)
        if tgt.target_class == 4:
            # Eq. 21: the Gaussian translated along the known heading.
            return (x0 + r * self._dir[j])[None, :], sigma  # type: ignore[operator]
        # Class 3, Eq. 19-20: heading unknown, uniform over the ring of radius v·t.
        if r == 0.0:
            return x0[None, :], sigma
        k = ring_headings(r, sigma, self.area.cell_m)
        return x0[None, :] + r * _ring_directions(k), sigma

    def target_masses(self, js: Sequence[int], t_s: float) -> list[np.ndarray]:
        """(W, H) probability that target j is in each cell at mission time t, for each j.

        The erf of every target's components is evaluated at once (the same numbers
        as one target at a time: erf and the differences are element by element).
        """
        out: list[np.ndarray | None] = [None] * len(js)
        comps = []
        for i, j in enumerate(js):
            if self.targets[j].target_class == 1:
                out[i] = self._uniform
            else:
                comps.append((i, *self._components(j, t_s)))
        if comps:
            mx, my = self._axes([(cen, sg) for _, cen, sg in comps])
            a = 0
            for i, cen, _ in comps:
                b = a + len(cen)
                out[i] = _mixture(mx[a:b], my[a:b])
                a = b
        return out  # type: ignore[return-value]

    def _axes(self, comps: list[tuple[np.ndarray, float]],
              twins: tuple[np.ndarray, np.ndarray] | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """(K, W) and (K, H): the mass along x and along y of every component of
        ``comps`` (each target's (k, 2) centres and sigma, :meth:`_components`), targets
        in turn.  ``twins``: the rings' mirror beads along x and y (:func:`_ring_twins`,
        concatenated), whose erf the kernel computes once; the same numbers."""
        centres = np.concatenate([cen for cen, _ in comps])
        # Each component's sigma, target by target.
        sigmas = np.repeat([sg for _, sg in comps], [len(cen) for cen, _ in comps])
        if twins is None:
            return (_axis_mass(self._ex, centres[:, 0], sigmas),
                    _axis_mass(self._ey, centres[:, 1], sigmas))
        scale = sigmas * _SQRT2
        return (kernels.axis_mass(self._ex, centres[:, 0], scale, twins[0]),
                kernels.axis_mass(self._ey, centres[:, 1], scale, twins[1]))

    def target_mass(self, j: int, t_s: float) -> np.ndarray:
        """(W, H) probability that target j is in each cell at mission time t."""
        return self.target_masses([j], t_s)[0]

    def masses(self, t_s: float) -> np.ndarray:
        """(n_targets, W, H) per-target cell masses at time t."""
        if not self.targets:
            return np.zeros((0, *self.shape))
        return np.stack(self.target_masses(range(len(self.targets)), t_s))

    @staticmethod
    def _miss(mass: np.ndarray) -> np.ndarray:
        """1 - clip(m, 0, 1), a new array (clip as min(max(.)): the same values)."""
        m = np.maximum(mass, 0.0)
        np.minimum(m, 1.0, out=m)
        return np.subtract(1.0, m, out=m)

    def _leading_miss(self) -> np.ndarray:
        """The product over the leading t-independent targets (``_lead``), read-only."""
        if self._lead_miss is None:
            ms = self.target_masses(range(self._lead), 0.0)
            miss = self._miss(ms[0])
            for m in ms[1:]:
                miss *= self._miss(m)
            miss.setflags(write=False)
            self._lead_miss = miss
        return self._lead_miss

    def _compiled_existence(self, t_s: float) -> np.ndarray | None:
        """:meth:`existence` with the per-cell product in one compiled loop
        (:func:`kernels.existence`): the same factors, multiplied in the same order.
        The rings' matrix products stay numpy's (BLAS); None without a leading class-1
        run to start from (the numpy path then)."""
        if self._lead == 0:
            return None
        comps = [self._components(j, t_s) for j in self._moving]
        if not comps:
            return None
        plan = self._plan(tuple(len(cen) for cen, _ in comps))
        mx, my = self._axes(comps, (plan.twin_x, plan.twin_y))
        # Each map kernels.existence reads: a class-1 target's uniform one, a ring's mixture
        # (Eq. 19-20).
        maps = [self._uniform if ring is None else _mixture(mx[ring[0]:ring[0] + ring[1]],
                                                            my[ring[0]:ring[0] + ring[1]])
                for ring in plan.maps]
        stack = np.stack(maps) if maps else np.zeros((1, *self.shape))
        return kernels.existence(self._leading_miss(), mx, my, plan.rows, stack, plan.which)

    def _plan(self, counts: tuple[int, ...]) -> _Plan:
        """How :meth:`_compiled_existence` lays out the moving targets' components when
        target ``_moving[i]`` has ``counts[i]`` of them (the same for many steps)."""
        plan = self._plans.get(counts)
        if plan is not None:
            return plan
        js = range(self._lead, len(self.targets))
        rows = np.zeros(len(js), dtype=np.int64)
        which = np.full(len(js), -1, dtype=np.int64)
        maps: list[tuple[int, int] | None] = []
        start = dict(zip(self._moving, np.cumsum((0, *counts))[:-1].tolist(), strict=True))
        kof = dict(zip(self._moving, counts, strict=True))
        for t, j in enumerate(js):
            if j not in start:  # class 1 after the leading ones: its uniform map
                which[t] = len(maps)
                maps.append(None)
                continue
            rows[t] = start[j]
            if kof[j] > 1:  # a ring: its mixture's map, made each step
                which[t] = len(maps)
                maps.append((start[j], kof[j]))
        # The rings' mirror beads, whose erf is computed once (kernels.axis_mass).
        twins = [_ring_twins(k) if k > 1 else (_NO_TWIN, _NO_TWIN) for k in counts]
        plan = _Plan(np.asarray(counts, dtype=np.int64), np.concatenate([t[0] for t in twins]),
                     np.concatenate([t[1] for t in twins]), rows, which, tuple(maps))
        for a in (plan.counts, plan.twin_x, plan.twin_y, plan.rows, plan.which):
            a.setflags(write=False)
        if len(self._plans) > 64:
            self._plans.clear()
        self._plans[counts] = plan
        return plan

    def existence(self, t_s: float) -> np.ndarray:
        """(W, H) prior probability that a cell holds at least one target (Eq. 15)."""
        key = float(t_s)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if self.targets:
            # 1 - prod_j (1 - m_j), multiplied in target order (what np.prod over
            # the stacked masses does) without stacking n full maps.
            big = self.shape[0] * self.shape[1] >= _BLAS_LIMIT_MIN
            with _one_blas_thread() if big else contextlib.nullcontext():
                p = self._compiled_existence(t_s) if kernels.enabled() else None
            if p is not None:
                p.setflags(write=False)
                if len(self._cache) > 64:
                    self._cache.clear()
                self._cache[key] = p
                return p
            with _one_blas_thread() if big else contextlib.nullcontext():
                first = max(self._lead, 1)
                ms = self.target_masses(range(first, len(self.targets)), t_s)
                miss = (self._miss(self.target_mass(0, t_s)) if self._lead == 0
                        else self._leading_miss().copy())
                for m in ms:
                    miss *= self._miss(m)
            p = np.subtract(1.0, miss, out=miss)
        else:
            p = np.zeros(self.shape)
        p.setflags(write=False)
        if len(self._cache) > 64:  # agents ask for the same few recent times
            self._cache.clear()
        self._cache[key] = p
        return p


@lru_cache(maxsize=16)
def _model(area: Area, targets: tuple[TargetSpec, ...]) -> PriorModel:
    return PriorModel(area, targets)


def prior_model(scenario: Scenario) -> PriorModel:
    """The (shared, cached) prior model of a scenario: agents of one run share it."""
    return _model(scenario.area, scenario.targets)
