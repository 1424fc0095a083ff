"""One UAV's cognitive maps: evidence, Bayesian update, uncertainty, fusion (paper §3, Eq. 22-25).

Evidence model.  The target map p(t) is never stored; it is the prior p0(t)
of :mod:`mavsearch.core.priors` corrected by the evidence, kept as a per-cell
log-likelihood ratio L::

    logit p(t) = logit p0(t) + L(t)

A single Bayesian update (SPEC §1) is exactly ``L += log(pd/pf)`` on a
detection and ``L += log((1-pd)/(1-pf))`` on a miss, so updates compose by
addition and in any order, and the prediction (the prior's drift) and the
update compose because the prior is recomputed for the step's time.

Decay.  Evidence about a cell goes stale as targets move: a miss at a cell
says nothing once a target could have entered it since.  We let L decay
exponentially toward 0 (i.e. p toward the prior) with time constant
``tau = cell_m / v`` where v is the fastest target speed the priors know of
(class-2 targets count with their Wiener spread per step, sigma_e·sqrt(step)
per step): tau is the time a target needs to cross one cell.  Class-1 targets
do not count: their prior knows nothing of them, speed included, and the
scenario's class-1 speed is the world's truth.  Static targets (all speeds 0)
keep their evidence for ever.  This keeps the history in one
array instead of a list of past observations, and loses mass correctly:
without evidence p equals the prior, including the mass the prior has lost
across the border.

Uncertainty (Eq. 22-23): psi = eta**n where n counts a cell's observations,
so ``psi <- eta**n * psi`` for n observations in a step.  We store the counts
(uint16, saturating) rather than psi: they are exact, small on the wire, and
fusion by the element-wise minimum of psi (SPEC on Eq. 25) is the element-wise
maximum of the counts.
"""

from __future__ import annotations

import math

import numpy as np

from mavsearch.core import kernels
from mavsearch.scenario import Scenario

__all__ = ["BeliefMaps", "bayes_update", "evidence_tau", "fuse_evidence", "posterior"]

COUNT_MAX = np.iinfo(np.uint16).max
_EPS = 1e-12
LLR_MAX = 60.0  # |logit| beyond which p is 0 or 1 in float64 anyway


def bayes_update(p: np.ndarray | float, detected: np.ndarray | bool, pd: float,
                 pf: float) -> np.ndarray:
    """The two Bayesian updates of SPEC §1, written directly (used as the reference in tests)."""
    p = np.asarray(p, dtype=float)
    det = np.asarray(detected, dtype=bool)
    hit = pd * p / (pd * p + pf * (1 - p))
    miss = (1 - pd) * p / ((1 - pd) * p + (1 - pf) * (1 - p))
    return np.where(det, hit, miss)


def posterior(prior: np.ndarray, llr: np.ndarray) -> np.ndarray:
    """p with odds(p) = odds(prior) * exp(L); exact at L = 0 and for priors of 0 or 1.

    Written as ``prior*r / (prior*r + 1 - prior)`` rather than via logits so
    that tiny priors (far tails of a Gaussian) are not clipped; |L| <= LLR_MAX
    keeps exp(L) finite.
    """
    r = np.exp(llr)
    num = prior * r
    return np.where(llr == 0.0, prior, num / (num + (1.0 - prior)))


def evidence_tau(scenario: Scenario) -> float:
    """Decay time constant of the evidence (seconds; inf = no decay), see the module doc."""
    speeds = [t.speed_mps for t in scenario.targets if t.target_class in (3, 4)]
    # Wiener spread expressed as an equivalent speed over one decision step.
    speeds += [t.sigma_e_m / math.sqrt(scenario.step_s)
               for t in scenario.targets if t.target_class == 2]
    v = max(speeds, default=0.0)
    return math.inf if v <= 0.0 else scenario.area.cell_m / v


def fuse_evidence(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Commutative, idempotent evidence fusion: per cell, the stronger of the two.

    Summing would count an observation again each time two UAVs meet; taking
    the larger |L| (ties: the larger value, so the result does not depend on
    the order) keeps each piece of evidence at most once.
    """
    pick_b = (np.abs(b) > np.abs(a)) | ((np.abs(b) == np.abs(a)) & (b > a))
    return np.where(pick_b, b, a)


class BeliefMaps:
    """Counts (psi), evidence L and the mission time L refers to."""

    def __init__(self, width: int, height: int, eta: float, pd: float, pf: float,
                 tau_s: float) -> None:
        self.shape = (width, height)
        self.eta = eta
        self.tau_s = tau_s
        # pd = 1 or pf = 0 make one outcome certain; a large finite ratio keeps
        # the arithmetic free of inf - inf.
        self.log_hit = math.log(max(pd, _EPS) / max(pf, _EPS))
        self.log_miss = math.log(max(1 - pd, _EPS) / max(1 - pf, _EPS))
        self.counts = np.zeros(self.shape, dtype=np.uint16)
        self.llr = np.zeros(self.shape, dtype=float)
        self.t_s = 0.0
        self._unclipped = False  # some |L| > LLR_MAX came with a fusion (see observe)
        # Flat indices of the cells whose L may be nonzero (None: any cell may be).
        # Decay multiplies only those: 0 * factor is 0, so the map is the same as
        # multiplying all of it, at the cost of what one UAV has seen.
        self._nonzero: np.ndarray | None = np.zeros(0, dtype=np.int64)
        self._marked = np.zeros(width * height, dtype=bool)

    @classmethod
    def for_scenario(cls, scenario: Scenario) -> BeliefMaps:
        s = scenario.sensor
        return cls(scenario.area.width, scenario.area.height, scenario.planner.eta, s.pd, s.pf,
                   evidence_tau(scenario))

    def _decay_factor(self, dt: float) -> float:
        """How much evidence is left after dt seconds (1 for dt <= 0 or no decay)."""
        return math.exp(-dt / self.tau_s) if dt > 0 and math.isfinite(self.tau_s) else 1.0

    def decay_to(self, t_s: float) -> None:
        """Let the evidence relax toward the prior from its time to t (no-op backwards)."""
        dt = t_s - self.t_s
        if dt <= 0:
            return
        factor = self._decay_factor(dt)
        if factor != 1.0:
            if self._nonzero is None:
                self.llr *= factor
            else:
                llr = self.llr.reshape(-1)
                llr[self._nonzero] *= factor
        self.t_s = t_s

    def _mark(self, flat: np.ndarray) -> None:
        """Note cells whose L may now be nonzero (see ``_nonzero``)."""
        if self._nonzero is None:
            return
        new = flat[~self._marked[flat]]
        if len(new):
            self._marked[new] = True
            self._add_nonzero(new)

    def _add_nonzero(self, new: np.ndarray) -> None:
        """The cells ``new``, just marked, join ``_nonzero`` while it is kept."""
        if len(new) and self._nonzero is not None:
            self._nonzero = np.concatenate([self._nonzero, new])
            if len(self._nonzero) > self._marked.size // 8:
                self._nonzero = None  # most of the map: a plain multiply is cheaper

    def observe(self, t_s: float, cells: np.ndarray, detected: np.ndarray) -> None:
        """Bayesian update and Eq. 23 for the cells seen at time t (duplicates count n times).

        Touches only the cells seen: every stored L is within +-LLR_MAX (each
        update clips what it changed, decay only shrinks), except after fusing
        a neighbour's evidence beyond it, which the next observation clips.
        """
        self.decay_to(t_s)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        det = np.asarray(detected, dtype=bool).reshape(-1)
        if len(cells) == 0:
            return
        if kernels.enabled():
            # The same update in one compiled loop (a step's few cells, a dozen numpy
            # calls fewer); the whole-map clip after a fusion as below.
            new = kernels.observe_cells(self.counts, self.llr, self._marked, cells, det,
                                        self.log_hit, self.log_miss,
                                        self._nonzero is not None, int(COUNT_MAX), LLR_MAX)
            self._add_nonzero(new)
            if self._unclipped:
                np.clip(self.llr, -LLR_MAX, LLR_MAX, out=self.llr)
                self._unclipped = False
            return
        w, h = self.shape
        ok = (cells[:, 0] >= 0) & (cells[:, 0] < w) & (cells[:, 1] >= 0) & (cells[:, 1] < h)
        cells, det = cells[ok], det[ok]
        flat = cells[:, 0] * h + cells[:, 1]
        if len(flat) == 1:  # one cell (the paper's footprint): np.unique's answer, directly
            seen, n = flat, np.ones(1, dtype=np.int64)
        else:
            seen, n = np.unique(flat, return_counts=True)
        self._mark(seen)
        counts = self.counts.reshape(-1)
        counts[seen] = np.minimum(counts[seen].astype(np.int64) + n, COUNT_MAX)
        gain = np.where(det, self.log_hit, self.log_miss)
        llr = self.llr.reshape(-1)
        if len(seen) == len(flat):
            llr[flat] += gain  # no cell twice: np.add.at's one addition per cell
        else:
            np.add.at(llr, flat, gain)
        if self._unclipped:
            np.clip(self.llr, -LLR_MAX, LLR_MAX, out=self.llr)
            self._unclipped = False
        else:
            llr[seen] = np.clip(llr[seen], -LLR_MAX, LLR_MAX)

    def psi(self) -> np.ndarray:
        """Uncertainty map of Eq. 22-23: eta ** (observation count)."""
        return np.power(self.eta, self.counts.astype(float))

    def psi_window(self, xs: slice, ys: slice) -> np.ndarray:
        """``psi()[xs, ys]``, computing only that window (the same values, bit for bit)."""
        return np.power(self.eta, self.counts[xs, ys].astype(float))

    def llr_window(self, t_s: float, xs: slice, ys: slice) -> np.ndarray:
        """The evidence decayed to t in the window only (a view when it has not decayed)."""
        factor = self._decay_factor(t_s - self.t_s)
        llr = self.llr[xs, ys]
        return llr if factor == 1.0 else llr * factor

    def p_window(self, prior: np.ndarray, t_s: float, xs: slice, ys: slice) -> np.ndarray:
        """``p(prior, t_s)[xs, ys]``, computing only that window (the same values)."""
        return posterior(prior[xs, ys], self.llr_window(t_s, xs, ys))

    def p(self, prior: np.ndarray, t_s: float) -> np.ndarray:
        """Target map at time t: the prior for t corrected by the evidence decayed to t.

        Read-only: asking about a later time (a plot, a look-ahead) does not
        age the stored evidence.
        """
        factor = self._decay_factor(t_s - self.t_s)
        return posterior(prior, self.llr if factor == 1.0 else self.llr * factor)

    def fuse(self, counts: np.ndarray, llr: np.ndarray | None, t_s: float) -> None:
        """Eq. 25 as SPEC fixes it: min of psi = max of counts; evidence too when given."""
        np.maximum(self.counts, counts.astype(np.uint16, copy=False), out=self.counts)
        if llr is not None:
            other = np.asarray(llr, dtype=float)
            # Bring both to the later time before comparing strengths.
            t = max(t_s, self.t_s)
            self.decay_to(t)
            factor = self._decay_factor(t - t_s)
            if factor != 1.0:
                other = other * factor
            self.llr = fuse_evidence(self.llr, other)
            self._nonzero = None
            if not self._unclipped and np.abs(other).max(initial=0.0) > LLR_MAX:
                self._unclipped = True
