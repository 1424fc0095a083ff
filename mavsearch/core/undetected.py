"""Where targets not yet detected may be: the capture-aware target map (docs/algorithm.md).

The paper's J1 (Eq. 7) sums the target-existence map p, which a detection
*raises*: a UAV that has just seen a target is pulled back to it, though a
target counts once, when first detected.  What a search for more captures
wants is the probability that a cell holds a target *nobody has detected
yet*.  Classical search theory (Koopman; Stone, "Theory of Optimal Search")
gets it by counting every look as a miss: a look at a cell holding the target
either detects it (then it is found and no longer sought) or misses it with
probability 1 - pd, so the undetected mass there drops by the factor 1 - pd
whatever the sensor said.

The targets move, so the factor must move with them: a look at cell c at time
t says nothing about the cell c at t + 50 s, but it does about the target that
was in c at t, wherever it is now.  Each prior target of classes 2-4 is
carried as ``PARTICLES`` equally likely hypotheses drawn from its prior
(Eq. 17-21: start offset N(0, sigma0²), class 3 a uniform heading, speed
and heading for class 4, the Wiener spread sigma_e for all three), moved as
the prior says; a look multiplies the weight of the hypotheses inside the
cells looked at by 1 - pd.  Target j's undetected mass in a cell is the sum
of its hypotheses' weights there over ``PARTICLES``; like the prior's, mass
that left the area is gone.  Class-1 targets (nothing known, Eq. 16) have no
motion to follow: their uniform prior takes the same miss-only evidence as
:class:`~mavsearch.core.maps.BeliefMaps`, decaying with the same time
constant.  The map is ``1 - (1 - p1) prod_j (1 - m_j)`` as in Eq. 15.

A neighbour's looks arrive as the rise of its observation counts (the map the
paper shares, Eq. 25): they are applied when heard, to the hypotheses then in
those cells, which is exact for a look made just before and an approximation
for older ones.  Nothing new goes on the radio.
"""

from __future__ import annotations

import math

import numpy as np

from mavsearch.core.maps import evidence_tau, posterior
from mavsearch.scenario import Scenario

__all__ = ["PARTICLES", "UndetectedMass"]

PARTICLES = 256  # hypotheses per prior target: a cell's mass in steps of 1/256


class UndetectedMass:
    """One UAV's map of targets not yet detected (see the module docstring)."""

    def __init__(self, scenario: Scenario, rng: np.random.Generator) -> None:
        area = scenario.area
        self.shape = (area.width, area.height)
        self.cell_m = area.cell_m
        self.step_s = scenario.step_s
        self.miss = 1.0 - scenario.sensor.pd
        self.log_miss = math.log(max(self.miss, 1e-12))
        self.tau_s = evidence_tau(scenario)
        tracked = [t for t in scenario.targets if t.target_class != 1]
        n1 = sum(1 for t in scenario.targets if t.target_class == 1)
        n_cells = area.width * area.height
        # Eq. 16 for the class-1 targets together; their miss-only evidence.
        self.p1 = 1.0 - (1.0 - 1.0 / n_cells) ** n1 if n1 else 0.0
        self.llr1 = np.zeros(self.shape)
        self.t_s = 0.0
        n = len(tracked) * PARTICLES
        self.target = np.repeat(np.arange(len(tracked)), PARTICLES)
        self.n_targets = len(tracked)
        pos = np.zeros((n, 2))
        vel = np.zeros((n, 2))
        diff = np.zeros(n)  # Wiener spread per sqrt(s), metres
        for j, t in enumerate(tracked):
            sl = slice(j * PARTICLES, (j + 1) * PARTICLES)
            assert t.start is not None  # classes 2-4: the prior's start (Eq. 17-21)
            start = np.array(t.start, dtype=float) * self.cell_m
            pos[sl] = start + rng.normal(size=(PARTICLES, 2)) * t.sigma0_m
            diff[sl] = t.sigma_e_m
            if t.target_class == 3:    # Eq. 19-20: heading unknown, uniform
                th = rng.uniform(0.0, 2.0 * math.pi, PARTICLES)
            elif t.target_class == 4:  # Eq. 21: heading known
                th = np.full(PARTICLES, math.radians(t.heading_deg or 0.0))
            else:                      # Eq. 17-18: no drift
                continue
            vel[sl] = t.speed_mps * np.stack([np.cos(th), np.sin(th)], axis=1)
        self.pos, self.vel, self.diff = pos, vel, diff
        self.weight = np.ones(n)
        self.rng = rng

    def advance_to(self, t_s: float) -> None:
        """Move the hypotheses and decay the class-1 evidence to time t (no-op backwards)."""
        dt = t_s - self.t_s
        if dt <= 0:
            return
        if len(self.pos):
            self.pos += self.vel * dt
            moving = self.diff > 0
            if moving.any():
                self.pos[moving] += (self.rng.normal(size=(int(moving.sum()), 2))
                                     * (self.diff[moving] * math.sqrt(dt))[:, None])
        if math.isfinite(self.tau_s):
            self.llr1 *= math.exp(-dt / self.tau_s)
        self.t_s = t_s

    def _flat(self) -> np.ndarray:
        """Each hypothesis's cell as a flat index, -1 outside the area."""
        w, h = self.shape
        c = np.floor(self.pos / self.cell_m).astype(np.int64)
        inside = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
        return np.where(inside, c[:, 0] * h + c[:, 1], -1)

    def look(self, t_s: float, looks: np.ndarray) -> None:
        """``looks`` (W, H): how many times each cell was looked at, at time t."""
        self.advance_to(t_s)
        looks = np.asarray(looks, dtype=float)
        if not looks.any():
            return
        self.llr1 += looks * self.log_miss
        if len(self.pos):
            flat = self._flat()
            n = np.where(flat >= 0, looks.reshape(-1)[np.maximum(flat, 0)], 0.0)
            self.weight *= np.power(self.miss, n)

    def observe(self, t_s: float, cells: np.ndarray) -> None:
        """This UAV's own look at ``cells`` (k, 2), whatever its sensor said."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        w, h = self.shape
        looks = np.zeros(self.shape)
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        np.add.at(looks, (cells[ok, 0], cells[ok, 1]), 1.0)
        self.look(t_s, looks)

    def p(self) -> np.ndarray:
        """(W, H) probability that a cell holds a target not yet detected (Eq. 15 form)."""
        w, h = self.shape
        none = np.full(w * h, 1.0)
        if len(self.pos):
            flat = self._flat()
            ok = flat >= 0
            mass = np.bincount(self.target[ok] * (w * h) + flat[ok],
                               weights=self.weight[ok] / PARTICLES,
                               minlength=self.n_targets * w * h).reshape(self.n_targets, -1)
            none = np.prod(1.0 - np.clip(mass, 0.0, 1.0), axis=0)
        p1 = posterior(np.full(self.shape, self.p1), self.llr1).reshape(-1)
        return (1.0 - (1.0 - p1) * none).reshape(self.shape)
