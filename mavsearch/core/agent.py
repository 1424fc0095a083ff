"""One UAV's planner: own maps, what neighbours share, decisions (Algorithm 1, per UAV).

The API is the seam of ``docs/architecture.md``; both drivers call, for each
step k: ``observe`` (own footprint), ``share`` / ``fuse`` (snapshots of the
UAVs in range), ``decide`` (with the neighbours' step-k cells), ``advance``.

Each agent owns its :class:`~mavsearch.core.maps.BeliefMaps`; nothing is
global, so UAVs that never meet never share anything.  The target map for a
step is predicted for mission time ``step * step_s`` from the priors and the
agent's evidence (:mod:`mavsearch.core.maps`).

Policies: ``horizon`` (exhaustive over all sequences, exact), ``de`` (the
paper's differential evolution, seeded), ``greedy`` (exhaustive with q = 1),
``lawnmower`` and ``random`` baselines.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import distance_transform_edt, gaussian_filter, gaussian_filter1d

from mavsearch.core import kernels, solvers
from mavsearch.core.grid import DX, DY, UavState, footprint_offsets, viable_states
from mavsearch.core.maps import BeliefMaps
from mavsearch.core.objective import HorizonProblem, reach_cells
from mavsearch.core.policies import POLICIES as POLICY_TABLE
from mavsearch.core.priors import prior_model
from mavsearch.core.tiles import index_tiles
from mavsearch.core.undetected import UndetectedMass
from mavsearch.scenario import Scenario

__all__ = ["POLICIES", "Agent", "Decision", "SharedState", "SharedStateError"]

POLICIES = tuple(POLICY_TABLE)  # the names, in the registry's order (core/policies.py)
FRONTIER_MEMORY_STEPS = 60  # how long a neighbour's last heard cell counts for the frontier


class SharedStateError(ValueError):
    """Bytes that are not a SharedState (the radio driver drops and counts these)."""


@dataclass(frozen=True)
class Decision:
    u: int                          # the turn flown now (first of the sequence)
    next_state: UavState
    sequence: tuple[int, ...]       # the planned moves (q for horizon/de, 1 for baselines)
    mode: str                       # "autonomous" or "interactive"
    score: float = 0.0              # the objective of the chosen sequence (-inf: fallback)
    fallback: bool = False          # no legal sequence; the fallback rule chose
    # The cells the planned sequence visits after each move, (len(sequence), 2):
    # what a later-deciding neighbour in range avoids (docs/algorithm.md).
    cells: tuple[tuple[int, int], ...] = ()
    evasive: bool = False           # a turn beyond the limit, to keep the safe distance


_MAGIC = b"MSS1"
_HEADER = struct.Struct("<4sHIhhBHHB")  # magic, index, step, x, y, heading, W, H, flags
_HAS_EVIDENCE = 1


@dataclass(frozen=True)
class SharedState:
    """A snapshot one UAV shares: who, when, where, its observation counts and evidence.

    ``heading`` (0..7) lets receivers know which cells the sender can reach
    next (collision avoidance).  ``counts`` (W, H) uint16 carry psi
    (psi = eta**count); ``llr`` (W, H) float32 is the evidence, present only
    when ``planner.share_evidence``.
    ``index`` is 0-based like the agents; ``step`` is the decision step.
    """

    index: int
    step: int
    cell: tuple[int, int]
    counts: np.ndarray
    llr: np.ndarray | None = None
    heading: int = 0

    def to_bytes(self) -> bytes:
        w, h = self.counts.shape
        flags = _HAS_EVIDENCE if self.llr is not None else 0
        head = _HEADER.pack(_MAGIC, self.index, self.step, self.cell[0], self.cell[1],
                            self.heading, w, h, flags)
        body = self.counts.astype("<u2").tobytes()
        if self.llr is not None:
            body += self.llr.astype("<f4").tobytes()
        return head + zlib.compress(body, 6)

    @classmethod
    def from_bytes(cls, data: bytes) -> SharedState:
        if len(data) < _HEADER.size:
            raise SharedStateError(f"shared state too short ({len(data)} bytes)")
        magic, index, step, x, y, heading, w, h, flags = _HEADER.unpack_from(data)
        if magic != _MAGIC:
            raise SharedStateError("not a shared state (bad magic)")
        if heading > 7 or flags & ~_HAS_EVIDENCE:
            raise SharedStateError("shared state header out of range")
        expect = w * h * (2 + (4 if flags & _HAS_EVIDENCE else 0))
        try:
            # Bound the output so a crafted zlib bomb cannot blow up memory.
            dec = zlib.decompressobj()
            body = dec.decompress(data[_HEADER.size:], expect + 1)
        except zlib.error as exc:
            raise SharedStateError(f"shared state body does not decompress ({exc})") from None
        if len(body) != expect or not dec.eof:
            raise SharedStateError(f"shared state body has {len(body)} bytes, expected {expect}")
        counts = np.frombuffer(body, dtype="<u2", count=w * h).reshape(w, h).astype(np.uint16)
        llr = None
        if flags & _HAS_EVIDENCE:
            raw = np.frombuffer(body, dtype="<f4", offset=2 * w * h)
            llr = raw.reshape(w, h).astype(np.float32)
            if not np.isfinite(llr).all():
                raise SharedStateError("shared state evidence is not finite")
        return cls(int(index), int(step), (int(x), int(y)), counts, llr, int(heading))


class Agent:
    """One UAV's planner (see the module docstring for the call sequence)."""

    def __init__(self, index: int, scenario: Scenario, policy: str = "horizon",
                 seed: int = 0) -> None:
        if policy not in POLICY_TABLE:
            raise ValueError(f"unknown policy {policy!r}; "
                             f"choose one of {', '.join(POLICY_TABLE)}")
        if not 0 <= index < len(scenario.vehicles):
            raise ValueError(f"agent index {index} outside 0..{len(scenario.vehicles) - 1}")
        self.index = index
        self.scenario = scenario
        self.policy = policy
        v = scenario.vehicles[index]
        self.state = UavState(v.start[0], v.start[1], v.heading)
        self.m = v.max_turn_steps
        kind = POLICY_TABLE[policy]
        self.q = 1 if kind.one_step else scenario.planner.horizon
        # The exhaustive solver is exact but grows as (2m+1)^q: past
        # MAX_EXHAUSTIVE sequences the horizon policy solves with DE instead.
        self.solver = policy
        if kind.exhaustive:  # the registry says so: a new policy is one entry there
            big = solvers.n_sequences(self.m, self.q) > solvers.MAX_EXHAUSTIVE
            self.solver = "de" if big else "exhaustive"
        area = scenario.area
        self.maps = BeliefMaps.for_scenario(scenario)
        # target_map "misses": the evidence J1 and J3 read counts every look of this
        # UAV's own as a miss, and nothing from neighbours (docs/algorithm.md); None:
        # they read the maps' own evidence (_seek_maps).
        self.seek: BeliefMaps | None = (BeliefMaps.for_scenario(scenario)
                                        if scenario.planner.target_map == "misses" else None)
        self.priors = prior_model(scenario)
        self.offsets = footprint_offsets(scenario.sensor.footprint_radius)
        viable = _viable(area.width, area.height, self.m)
        # A grid too small to turn around in has no viable state: then only
        # "stay in the area over the horizon" is asked of a sequence.
        self.viable: np.ndarray | None = viable if viable.any() else None
        self.rng = np.random.default_rng([seed, 2, index])
        self.lawnmower: solvers.Lawnmower | None = None  # the lawnmower policy's strip
        # The capture-aware target map (docs/algorithm.md), with its own
        # generator so that switching it on leaves the tie-breaks' draws alone.
        self.undetected = (UndetectedMass(scenario, np.random.default_rng([seed, 5, index]))
                           if scenario.planner.target_map == "undetected" else None)
        # share_split "tiles"/"tiles-solo": the radio-free split (core/tiles.py).
        self._owner: np.ndarray | None = None
        if scenario.planner.share_split != "voronoi":
            self._owner = _tiles(area.width, area.height,
                                 tuple((v.start[0], v.start[1]) for v in scenario.vehicles))
        self.step = 0
        self.fusions = 0
        self._heard: dict[tuple[int, tuple[int, int]], tuple[int, int]] = {}
        # index -> (step, cell): where each neighbour was when last heard.
        self._last_seen: dict[int, tuple[int, tuple[int, int]]] = {}
        # decide()'s map buffers (see _horizon_maps) and the window they hold; the
        # look-ahead's buffer (_terminal) and the window it holds.
        self._p_buf: np.ndarray | None = None
        self._psi_buf: np.ndarray | None = None
        self._window: tuple[slice, slice] | None = None
        self._t_buf: np.ndarray | None = None
        self._t_window: tuple[slice, slice] | None = None
        self._gauss: np.ndarray | None = None  # the look-ahead's weights (kernels' path)

    # -- maps -------------------------------------------------------------

    def time_of(self, step: int) -> float:
        return step * self.scenario.step_s

    def p_map(self, step: int | None = None) -> np.ndarray:
        """Predicted target-existence map p for ``step`` (default: the last step seen)."""
        t = self.time_of(self.step if step is None else step)
        return self.maps.p(self.priors.existence(t), t)

    def _target_map(self, step: int) -> np.ndarray:
        """The map J1 and J3 sum: p (Eq. 15, 22), p with every look a miss, or the
        undetected targets' map."""
        if self.undetected is None:
            t = self.time_of(step)
            return self._seek_maps().p(self.priors.existence(t), t)
        self.undetected.advance_to(self.time_of(step))
        return self.undetected.p()

    def _seek_maps(self) -> BeliefMaps:
        """The maps whose evidence J1 and J3 read: ``seek`` with "misses", else ``maps``."""
        return self.maps if self.seek is None else self.seek

    def psi_map(self) -> np.ndarray:
        """Uncertainty map psi (Eq. 22-23), fused with what neighbours shared."""
        return self.maps.psi()

    # -- the synchronous step ----------------------------------------------

    def observe(self, step: int, cells: np.ndarray, detected: np.ndarray) -> None:
        """Step 1: the Bayesian update and Eq. 23 for the footprint seen at ``step``."""
        self.step = step
        self.maps.observe(self.time_of(step), cells, detected)
        if self.seek is not None:
            self.seek.observe(self.time_of(step), cells, np.zeros(len(cells), dtype=bool))
        if self.undetected is not None:
            self.undetected.observe(self.time_of(step), cells)

    def share(self) -> SharedState:
        """Step 2: a snapshot of this agent's shareable state (copies, safe to keep)."""
        llr = self.maps.llr.astype(np.float32) if self.scenario.planner.share_evidence else None
        return SharedState(self.index, self.step, (self.state.x, self.state.y),
                           self.maps.counts.copy(), llr, self.state.heading)

    def fuse(self, other: SharedState) -> None:
        """Step 2: fuse a neighbour's snapshot (Eq. 25: min psi; evidence if switched on)."""
        if other.index == self.index:
            return
        if other.counts.shape != self.maps.shape:
            raise SharedStateError(f"shared map shape {other.counts.shape} != {self.maps.shape}")
        if other.llr is not None and other.llr.shape != self.maps.shape:
            raise SharedStateError(f"shared evidence shape {other.llr.shape} != {self.maps.shape}")
        llr = other.llr if self.scenario.planner.share_evidence else None
        if self.undetected is not None:
            # The neighbour's looks this UAV did not know of: the rise of its counts.
            new = other.counts.astype(np.int64) - self.maps.counts.astype(np.int64)
            self.undetected.look(self.time_of(max(other.step, self.step)), np.maximum(new, 0))
        self.maps.fuse(other.counts, llr, self.time_of(other.step))
        self.fusions += 1
        # Remember where it is heading: decide() at this step uses it to know
        # which cells the sender can reach next.
        turn = (self.scenario.vehicles[other.index].max_turn_steps
                if other.index < len(self.scenario.vehicles) else 4)
        self._heard[(other.step, other.cell)] = (other.heading, turn)
        self._last_seen[other.index] = (other.step, other.cell)

    def decide(self, step: int, neighbours: np.ndarray,
               plans: list[tuple[tuple[int, int], ...] | None] | None = None) -> Decision:
        """Step 3: choose the move (Eq. 10 autonomous / Eq. 14 interactive).

        ``plans[j]``, when given, is the planned cells (``Decision.cells``) of
        neighbour j that decided before this agent at this step, None for one
        that has not: the conflict resolution of docs/algorithm.md (the UAV
        that decided first keeps its cell, later ones keep clear of it).
        """
        self.step = step
        nb = np.asarray(neighbours, dtype=np.int64).reshape(-1, 2)
        plan_arr = _plan_array(plans, len(nb))
        interactive = len(nb) > 0
        pl = self.scenario.planner
        weights = pl.interactive_weights if interactive else pl.autonomous_weights
        needs_maps = POLICY_TABLE[self.policy].needs_maps
        w, h = self.maps.shape
        lookahead = needs_maps and pl.lookahead_weight > 0
        # The look-ahead's Gaussian reads its reach beyond the horizon's window, no more
        # (_terminal); with the undetected-mass map it reads the whole maps.
        windowed = lookahead and self.undetected is None and pl.lookahead_cells > 1e-15
        if needs_maps:
            # The objective reads only the horizon's window.
            p, psi = (self._horizon_maps(step, extra=self._lookahead_reach()) if windowed
                      else (self._target_map(step), self.psi_map()) if lookahead
                      else self._horizon_maps(step))
            if self.undetected is not None:
                p = self._target_map(step)
        else:
            p, psi = np.zeros((w, h)), np.ones((w, h))
        problem = HorizonProblem(
            state=self.state,
            p=p,
            psi=psi,
            eta=pl.eta,
            offsets=self.offsets,
            cell_m=self.scenario.area.cell_m,
            weights=tuple(weights),
            neighbours=nb,
            reach=self._reach(step, nb if plan_arr is None else nb[plan_arr[:, 0, 0] < 0]),
            min_safe_m=pl.min_safe_distance_m,
            viable=self.viable,
            plans=plan_arr,
            span_floors=tuple(pl.span_floors),
            j4_reach_m=pl.j4_reach_m,
            tie_break=pl.tie_break,
            rng=self.rng,
            frontier_at=(self._frontier_at if needs_maps and pl.tie_break == "unsearched"
                         else None),
            terminal=self._terminal(p, psi, weights, windowed) if lookahead else None,
        )
        sol = POLICY_TABLE[self.policy].solve(self, problem)
        u = sol.sequence[0]
        nxt = self.state.step(u)
        seq = sol.sequence
        evade = self._evasion(nxt, nb, plan_arr) if sol.fallback else None
        if evade is not None:
            # Every move within the turn limit breaks a decided neighbour's cell.
            nxt, u = evade
            seq = (u,)
            cells: tuple[tuple[int, int], ...] = ((nxt.x, nxt.y),)
        elif not (0 <= nxt.x < w and 0 <= nxt.y < h):
            nxt, u = self._emergency()
            seq = (u,)
            cells = ((nxt.x, nxt.y),)
        else:
            cells = _cells_of(self.state, seq)
        return Decision(u, nxt, seq, "interactive" if interactive else "autonomous",
                        sol.score, sol.fallback, cells, evade is not None)

    def advance(self, decision: Decision) -> None:
        """Step 4: fly the decided move."""
        self.state = decision.next_state
        self._heard.clear()

    def _horizon_maps(self, step: int, full: bool = False,
                      extra: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """p and psi for the decision at ``step``, computed where the horizon can look.

        A sequence's footprints lie within q + r cells (Chebyshev) of the UAV,
        so only that window of the (W, H) maps is computed (the same values as
        :meth:`p_map` and :meth:`psi_map` there); the rest is NaN, so a read
        outside it cannot pass unnoticed.  The two arrays are this agent's
        buffers, valid until its next decision.  ``full``: the whole maps
        (for whatever reads beyond the horizon), new arrays; ``extra``: the window
        widened by that many cells (the look-ahead's reach, :meth:`_terminal`).
        """
        if full:
            return self._target_map(step), self.psi_map()
        w, h = self.maps.shape
        if self._p_buf is None or self._psi_buf is None:
            self._p_buf = np.full((w, h), np.nan)
            self._psi_buf = np.full((w, h), np.nan)
        p, psi = self._p_buf, self._psi_buf
        win = self._window_of(self.q + self.scenario.sensor.footprint_radius + extra)
        t = self.time_of(step)
        prior = self.priors.existence(t)
        if kernels.enabled():
            # The NaN of the last window and the posterior's arithmetic after its exp in
            # one compiled call; exp and power stay numpy's (their SIMD code).
            llr = self._seek_maps().llr_window(t, *win)
            kernels.window_maps(p, psi, _box(self._window), _box(win), prior, llr,
                                np.exp(llr), self.maps.psi_window(*win))
            self._window = win
            return p, psi
        if self._window is not None:
            p[self._window] = np.nan
            psi[self._window] = np.nan
        self._window = win
        p[win] = self._seek_maps().p_window(prior, t, *win)
        psi[win] = self.maps.psi_window(*win)
        return p, psi

    def _window_of(self, reach: int) -> tuple[slice, slice]:
        """The cells within ``reach`` (Chebyshev) of this UAV, clipped to the area."""
        w, h = self.maps.shape
        x, y = self.state.x, self.state.y
        return (slice(max(x - reach, 0), min(x + reach + 1, w)),
                slice(max(y - reach, 0), min(y + reach + 1, h)))

    def _frontier_at(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray | None:
        """:meth:`_frontier` at the cells (xs, ys) only, the same values; None when it is None.

        Looks in a square around the cells that grows until each one's nearest
        cell of the frontier's set is nearer than the square's edge (nothing
        outside can be nearer); when the square would cover much of the grid
        (late in a mission, few cells left) the whole map is computed instead.
        """
        counts = self.maps.counts
        heard = self._recent()
        recent = list(heard.values())
        qx, qy = np.asarray(xs, dtype=np.int64), np.asarray(ys, dtype=np.int64)
        w, h = counts.shape
        limit = max(w * h // 16, 256)
        tiled = self._tiles_owner(heard) is not None
        for own in ((True, False) if recent or tiled else (False,)):
            d = self._nearest(counts, recent if own else [], qx, qy, limit,
                              heard if own and tiled else None)
            if d is None:
                full = self._frontier()
                return None if full is None else full[qx, qy]
            if len(d):  # empty: no unsearched cell of its own, so all of them (as _frontier)
                return d
        return None  # the whole grid searched: no unsearched cell

    def _nearest(self, counts: np.ndarray, recent: list[tuple[int, int]], qx: np.ndarray,
                 qy: np.ndarray, limit: int,
                 tiles_of: dict[int, tuple[int, int]] | None = None) -> np.ndarray | None:
        """Distances from the cells (qx, qy) to the nearest unsearched cell (count 0) that
        is nearer to this UAV than to every ``recent`` cell (any, when none) and, with
        ``tiles_of`` (the neighbours heard), in the tiles of :meth:`_tiles_of`: empty
        when there is no such cell, None when the square would exceed ``limit`` cells."""
        w, h = counts.shape
        lx, hx, ly, hy = int(qx.min()), int(qx.max()), int(qy.min()), int(qy.max())
        r = 1
        while True:
            x0, x1 = max(lx - r, 0), min(hx + r + 1, w)
            y0, y1 = max(ly - r, 0), min(hy + r + 1, h)
            if (x1 - x0) * (y1 - y0) > limit:
                return None
            cand = counts[x0:x1, y0:y1] == 0
            if recent:
                # _frontier's Voronoi test, with its arithmetic, on the square only.
                gx = np.arange(x0, x1)[:, None]
                gy = np.arange(y0, y1)[None, :]
                mine = np.hypot(gx - self.state.x, gy - self.state.y)
                other = np.min([np.hypot(gx - x, gy - y) for x, y in recent], axis=0)
                cand = cand & (mine <= other)
            if tiles_of is not None:  # the tiles' mask on the square only
                tile = self._tiles_of(tiles_of, (slice(x0, x1), slice(y0, y1)))
                if tile is not None:
                    cand = cand & tile
            whole = x0 == 0 and y0 == 0 and x1 == w and y1 == h
            cx, cy = np.nonzero(cand)
            if not len(cx):
                if whole:
                    return np.zeros(0)
                r *= 2
                continue
            d2 = ((cx[None, :] + x0 - qx[:, None]) ** 2
                  + (cy[None, :] + y0 - qy[:, None]) ** 2).min(axis=1)
            # distance_transform_edt's arithmetic: the square root of the float sum.
            d = np.sqrt(d2.astype(float))
            # How far each cell is from the square's edge (a grid border is no edge).
            inf = np.inf
            margin = np.minimum.reduce([qx - x0 if x0 > 0 else np.full(len(qx), inf),
                                        x1 - 1 - qx if x1 < w else np.full(len(qx), inf),
                                        qy - y0 if y0 > 0 else np.full(len(qx), inf),
                                        y1 - 1 - qy if y1 < h else np.full(len(qx), inf)])
            if whole or (d <= margin).all():
                return d
            r = max(2 * r, math.ceil(float(d.max())))

    def _lookahead_reach(self) -> int:
        """How far the look-ahead's Gaussian reaches, in cells: scipy's kernel radius,
        ``int(truncate * sigma + 0.5)`` with its default truncate of 4."""
        return int(4.0 * float(self.scenario.planner.lookahead_cells) + 0.5)

    def _terminal(self, p: np.ndarray, psi: np.ndarray, weights: tuple[float, ...],
                  windowed: bool = False) -> np.ndarray:
        """(W, H) look-ahead value: the per-cell gain of J1..J3 (Eq. 7-9) near each cell.

        Each term's per-cell gain is counted in units of its span floor (the
        difference at which the horizon objective weighs it fully), weighted
        as in Eq. 6 / 13 and averaged with a Gaussian of ``lookahead_cells``
        around each cell; cells beyond the area count 0.  Only the cells of
        this UAV's share (:meth:`_share`) count, so that neighbours are not
        drawn to the same gain.  Scaled by ``lookahead_weight``.

        ``windowed``: p and psi are known on the horizon's window widened by the
        Gaussian's reach (:meth:`_horizon_maps` with ``extra``); the value is computed
        where a sequence can end (the horizon's window) and NaN elsewhere, in this
        agent's buffer (valid until its next decision).  There it
        is the same number as over the whole map: ``gaussian_filter`` is its two 1-D
        passes (axis 0, then 1), each point the same sum of its reach's cells, and
        the window holds that reach, or the area's border, where both see zeros.
        """
        pl = self.scenario.planner
        floors = [f if f > 0 else 1.0 for f in pl.span_floors[:3]]
        if not windowed:
            gain = self._gain(p, psi, weights, floors, None)
            return pl.lookahead_weight * gaussian_filter(gain, pl.lookahead_cells,
                                                         mode="constant")
        w, h = self.maps.shape
        win = self._window  # set by _horizon_maps: p and psi are known there
        assert win is not None
        ends = self._window_of(self.q + self.scenario.sensor.footprint_radius)
        if self._t_buf is None:
            self._t_buf = np.full((w, h), np.nan)
        out = self._t_buf
        if kernels.enabled():
            # The share, the gain and the two passes where they are read, in one call.
            if self._gauss is None:
                self._gauss = kernels.gaussian_weights(pl.lookahead_cells)
            heard = self._recent()
            owner = self._tiles_owner(heard)
            ids = np.array([self.index, *heard], dtype=np.int64)
            others = np.array(list(heard.values()), dtype=np.int64).reshape(-1, 2)
            boxes = np.array([_corners(self._t_window), _corners(ends), _corners(win)],
                             dtype=np.int64)
            par = np.array([*weights[:3], *floors, pl.eta, pl.lookahead_weight], dtype=float)
            kernels.terminal_window(out, boxes, p, psi, owner, ids, self.state.x,
                                    self.state.y, others, par, self._gauss)
            self._t_window = ends
            return out
        cx, cy = win
        vx, vy = ends
        gain = self._gain(p[win], psi[win], weights, floors, win)
        # The first pass only on the rows the second needs, the second only there.
        first = gaussian_filter1d(gain, pl.lookahead_cells, axis=0, mode="constant")
        rows = first[vx.start - cx.start:vx.stop - cx.start]
        second = gaussian_filter1d(rows, pl.lookahead_cells, axis=1, mode="constant")
        if self._t_window is not None:
            out[self._t_window] = np.nan
        out[ends] = pl.lookahead_weight * second[:, vy.start - cy.start:vy.stop - cy.start]
        self._t_window = ends
        return out

    def _gain(self, p: np.ndarray, psi: np.ndarray, weights: tuple[float, ...],
              floors: list[float], win: tuple[slice, slice] | None) -> np.ndarray:
        """The look-ahead's per-cell gain (Eq. 7-9 terms over their floors, weighted),
        0 outside this UAV's share; on the window ``win`` of the maps when given."""
        fresh = (1.0 - self.scenario.planner.eta) * psi
        gain = (weights[0] * p / floors[0] + weights[1] * fresh / floors[1]
                + weights[2] * p * fresh / floors[2])
        share = self._share(win)
        return gain if share is None else np.where(share, gain, 0.0)

    def _recent(self) -> dict[int, tuple[int, int]]:
        """Neighbour index -> its cell when last heard, for those heard lately."""
        return {i: c for i, (k, c) in self._last_seen.items()
                if self.step - k <= FRONTIER_MEMORY_STEPS}

    def _tiles_of(self, heard: dict[int, tuple[int, int]],
                  win: tuple[slice, slice] | None = None) -> np.ndarray | None:
        """(W, H) the tiles a share is cut from (``share_split``); None: the whole area.

        ``tiles``: this UAV's tile and the tiles of the neighbours heard lately
        (the others' tiles are left to them); ``tiles-solo``: its own tile
        while it heard nobody, the whole area once it hears anyone.
        """
        owner = self._tiles_owner(heard)
        if owner is None:
            return None
        owner = owner if win is None else owner[win]  # ``win``: there only
        mine = owner == self.index
        for j in heard:  # np.isin's answer for a few ids, without its generic set code
            mine |= owner == j
        return mine

    def _tiles_owner(self, heard: dict[int, tuple[int, int]]) -> np.ndarray | None:
        """The (W, H) tile owners a share is cut from; None when ``share_split`` cuts none
        now (voronoi, or tiles-solo once it heard anyone)."""
        split = self.scenario.planner.share_split
        if self._owner is None or (split == "tiles-solo" and heard):
            return None
        return self._owner

    def _share(self, win: tuple[slice, slice] | None = None) -> np.ndarray | None:
        """(W, H) this UAV's share of the area; None: all of it.

        The cells nearer to it than to any neighbour heard lately (a Voronoi
        split), within the tiles of :meth:`_tiles_of` when ``share_split``
        asks for tiles.  ``win``: the window (x, y slices) of it only.
        """
        heard = self._recent()
        tiles = self._tiles_of(heard, win)
        if not heard:
            return tiles
        w, h = self.maps.shape
        xs, ys = (slice(0, w), slice(0, h)) if win is None else win
        gx, gy = np.meshgrid(np.arange(xs.start, xs.stop), np.arange(ys.start, ys.stop),
                             indexing="ij")
        mine = np.hypot(gx - self.state.x, gy - self.state.y)
        other = np.min([np.hypot(gx - x, gy - y) for x, y in heard.values()], axis=0)
        near = mine <= other
        return near if tiles is None else near & tiles

    def _frontier(self) -> np.ndarray | None:
        """(W, H) distance in cells to the nearest unsearched cell this UAV should take.

        Unsearched: no observation known to this agent.  "Should take": the
        unsearched cells nearer to it than to where any neighbour was last
        heard (within :data:`FRONTIER_MEMORY_STEPS`): a Voronoi split, so two
        UAVs do not head for the same hole (within the tiles of
        :meth:`_tiles_of` with ``share_split`` tiles); all unsearched cells
        when its own share has none.
        """
        free = self.maps.counts == 0
        if not free.any():
            return None
        share = self._share()
        if share is not None and (free & share).any():
            free = free & share
        return distance_transform_edt(~free)

    def _reach(self, step: int, nb: np.ndarray) -> np.ndarray:
        """Cells each neighbour may occupy next: heading-aware if it shared this step."""
        if not len(nb):
            return np.zeros((0, 9, 2), dtype=np.int64)
        heard = [self._heard.get((step, (int(x), int(y)))) for x, y in nb]
        headings = np.array([-1 if h is None else h[0] for h in heard], dtype=np.int64)
        turns = np.array([1 if h is None else h[1] for h in heard], dtype=np.int64)
        return reach_cells(nb, headings, turns)

    def _evasion(self, nxt: UavState, nb: np.ndarray,
                 plans: np.ndarray | None) -> tuple[UavState, int] | None:
        """A sharper turn than the limit when the chosen move would break the safe distance.

        Only for a fallback whose move comes within ``min_safe_distance_m``
        of a cell a neighbour that decided first will fly to, or of a
        neighbour's current cell: then the least turn beyond the limit
        whose cell is in the area and clear of both (docs/algorithm.md,
        "Minimum safe distance").  None: keep the move.
        """
        safe = self.scenario.planner.min_safe_distance_m / self.scenario.area.cell_m
        if safe <= 0 or not len(nb):
            return None
        taken = nb if plans is None else np.concatenate(
            [nb, plans[plans[:, 0, 0] >= 0][:, 0]], axis=0)

        def clear(s: UavState) -> bool:
            return bool((np.hypot(taken[:, 0] - s.x, taken[:, 1] - s.y) >= safe).all())

        if clear(nxt):
            return None
        w, h = self.maps.shape
        for k in range(self.m + 1, 5):
            for turn in (k, -k) if k < 4 else (4,):
                hd = (self.state.heading + turn) % 8
                s = UavState(self.state.x + int(DX[hd]), self.state.y + int(DY[hd]), hd)
                if 0 <= s.x < w and 0 <= s.y < h and clear(s):
                    return s, turn
        return None

    def _emergency(self) -> tuple[UavState, int]:
        """Only from a start state with no legal move: turn further than the limit, least first.

        Viability keeps a UAV that started in a viable state out of such
        traps, so this is reached only from a scenario's own start state.
        """
        w, h = self.maps.shape
        for turn in (0, 1, -1, 2, -2, 3, -3, 4):
            hd = (self.state.heading + turn) % 8
            x, y = self.state.x + int(DX[hd]), self.state.y + int(DY[hd])
            if 0 <= x < w and 0 <= y < h:
                return UavState(x, y, hd), turn
        return self.state, 0  # a 1x1 grid: nowhere to go


def _corners(win: tuple[slice, slice] | None) -> tuple[int, int, int, int]:
    """A window's x0, x1, y0, y1 as the kernels take it; an empty box for None."""
    if win is None:
        return (0, 0, 0, 0)
    return (win[0].start, win[0].stop, win[1].start, win[1].stop)


def _box(win: tuple[slice, slice] | None) -> np.ndarray:
    """:func:`_corners` as an int64 array."""
    return np.array(_corners(win), dtype=np.int64)


def _cells_of(state: UavState, seq: tuple[int, ...]) -> tuple[tuple[int, int], ...]:
    """The cells after each move of ``seq`` (Eq. 4-5; ``rollout`` for one sequence)."""
    out = []
    for u in seq:
        state = state.step(u)
        out.append((state.x, state.y))
    return tuple(out)


def _plan_array(plans: list[tuple[tuple[int, int], ...] | None] | None,
                m: int) -> np.ndarray | None:
    """(m, q', 2) planned cells, -1 rows for neighbours without a plan; None if none has one."""
    if plans is None or not any(p is not None and len(p) for p in plans):
        return None
    if len(plans) != m:
        raise ValueError(f"{len(plans)} plans for {m} neighbours")
    q = max(len(p) for p in plans if p is not None)
    out = np.full((m, q, 2), -1, dtype=np.int64)
    for j, p in enumerate(plans):
        if p is not None and len(p):
            a = np.asarray(p, dtype=np.int64).reshape(-1, 2)
            out[j, : len(a)] = a
            out[j, len(a):] = a[-1]  # holds its last planned cell
    return out


_VIABLE: dict[tuple[int, int, int], np.ndarray] = {}
_TILES: dict[tuple[int, int, tuple[tuple[int, int], ...]], np.ndarray] = {}


def _tiles(width: int, height: int, starts: tuple[tuple[int, int], ...]) -> np.ndarray:
    """core/tiles.index_tiles, once per mission (every agent of a swarm asks for it)."""
    key = (width, height, starts)
    if key not in _TILES:
        t = index_tiles(width, height, list(starts))
        t.setflags(write=False)
        _TILES[key] = t
    return _TILES[key]


def _viable(width: int, height: int, m: int) -> np.ndarray:
    key = (width, height, m)
    if key not in _VIABLE:
        v = viable_states(width, height, m)
        v.setflags(write=False)
        _VIABLE[key] = v
    return _VIABLE[key]
