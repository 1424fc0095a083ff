"""Compiled inner loops of the planner (numba), each the very arithmetic of its numpy path.

The planner's cost on small grids is not arithmetic but the fixed cost of many small
numpy calls (docs/performance.md): the prior's erf over the ring beads (Eq. 19-20),
the horizon objective of one UAV's 3^q sequences (Eq. 7-14, alone or with neighbours)
and the look-ahead's Gaussian of the gain (docs/algorithm.md).  Here each is one loop,
compiled with numba when it is installed (``pip install 'mavsearch[fast]'``).  The
numpy paths stay and are what runs without numba or with ``MAVSEARCH_NUMBA=0``;
``tests/mavsearch/core/test_core_kernels.py`` checks that both give the same numbers,
bit for bit, on whole runs.

What keeps the numbers the same: only IEEE operations that round the same everywhere
(+, -, *, /, sqrt, comparisons; numba does not fuse a*b+c or reorder sums without
``fastmath``), erf through the very function scipy's ufunc calls (its Cython export),
hypot through libm's, which np.hypot calls too (checked over every cell offset up to
400), sums in numpy's own order (:func:`_pairwise`, or one after another where numpy's
layout makes it add so), and scipy's Gaussian filter in its own order of additions.
Whatever numpy computes with its own SIMD code or BLAS (exp, power, log10, the
objective's weighted sum) stays in numpy.

Compiled on first use (about a second, then cached on disk by numba).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["axis_mass", "enabled", "evaluate_free", "evaluate_near", "existence",
           "gaussian_weights", "legal_ties", "normalise", "observe_cells", "set_enabled",
           "solve_free", "terminal_window", "warm", "window_maps"]

_STATE: dict[str, Any] = {"wanted": os.environ.get("MAVSEARCH_NUMBA", "1") != "0",
                          "kernels": None, "failed": False}


def set_enabled(on: bool) -> bool:
    """Use the compiled kernels (when numba is there) or not; returns the previous wish."""
    old = bool(_STATE["wanted"])
    _STATE["wanted"] = bool(on)
    return old


def enabled() -> bool:
    """True when the compiled kernels are wished for and numba compiles them."""
    if not _STATE["wanted"] or _STATE["failed"]:
        return False
    if _STATE["kernels"] is None:
        try:
            _STATE["kernels"] = _build()
        except ImportError:  # numba not installed: the numpy paths
            _STATE["failed"] = True
            return False
    return True


def axis_mass(edges: np.ndarray, mu: np.ndarray, scale: np.ndarray,
              twin: np.ndarray | None = None) -> np.ndarray:
    """(k, n-1) ``0.5 * diff(erf((edges - mu_k) / scale_k))``, erf only where |z| < 6.

    :func:`mavsearch.core.priors._axis_mass` with its saturation mask.  ``twin`` (k,)
    int64: for row i, -d names row i - d as maybe the same component (0: none); a row
    whose mu and scale equal its twin's is copied from it, not evaluated again (the
    same numbers).  Call only when :func:`enabled`.
    """
    if twin is None:
        twin = np.zeros(len(mu), dtype=np.int64)
    return _STATE["kernels"]["axis_mass"](edges, mu, scale, twin)


def evaluate_free(x0: int, y0: int, h0: int, seqs: np.ndarray, p: np.ndarray,
                  psi: np.ndarray, viable: np.ndarray, offsets: np.ndarray,
                  eta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`HorizonProblem.evaluate` for a UAV that hears nobody, with viability:
    (terms (n, 4), inside_steps (n,), viable_steps (n,), end (n, 2)); call only when
    :func:`enabled`."""
    return _STATE["kernels"]["evaluate_free"](x0, y0, h0, seqs, p, psi, viable, offsets, eta)


def evaluate_near(x0: int, y0: int, h0: int, seqs: np.ndarray, p: np.ndarray,
                  psi: np.ndarray, viable: np.ndarray, offsets: np.ndarray, eta: float,
                  nbf: np.ndarray, near: np.ndarray, nb: np.ndarray, where: np.ndarray,
                  planned0: np.ndarray, rc: np.ndarray, d_min: float, min_safe_m: float,
                  cell_m: float) -> tuple[np.ndarray, ...]:
    """:meth:`HorizonProblem.evaluate` with neighbours ``nb`` (m, 2), with viability:
    :func:`evaluate_free`'s (terms, inside_steps, viable_steps, end), then (n, q) the mean
    distance in metres, at least 1, to the neighbours ``near`` (m,) (J4's, Eq. 11-12,
    before its log10; ``nbf`` the cells as floats), and the safety tier, first-step
    separation and reach distance (n,) each against ``where`` (m, q, 2) (the cells
    planned, ``planned0`` (m,) for the first step, or held) and the reach cells ``rc``
    (k, 2).  Call only when :func:`enabled`."""
    return _STATE["kernels"]["evaluate_near"](x0, y0, h0, seqs, p, psi, viable, offsets, eta,
                                              nbf, near, nb, where, planned0, rc, d_min,
                                              min_safe_m, cell_m)


def normalise(values: np.ndarray, mask: np.ndarray, floors: np.ndarray) -> np.ndarray:
    """:func:`mavsearch.core.objective.normalise` without ``bounds`` (the set's own range),
    with ``mask`` having some row; call only when :func:`enabled`."""
    return _STATE["kernels"]["normalise"](values, mask, floors)


def solve_free(x0: int, y0: int, h0: int, seqs: np.ndarray, p: np.ndarray, psi: np.ndarray,
               viable: np.ndarray, offsets: np.ndarray, eta: float,
               floors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`evaluate_free`, :meth:`HorizonProblem.relax` and the normalisation of
    :meth:`HorizonProblem.scores` (Eq. 6 / 10 before the weights) in one call:
    (normalised J1..Jk (n, k), legal (n,), end (n, 2)), ``k = len(floors)``; zeros where
    no row is legal.  Call only when :func:`enabled`."""
    return _STATE["kernels"]["solve_free"](x0, y0, h0, seqs, p, psi, viable, offsets, eta,
                                           floors)


def observe_cells(counts: np.ndarray, llr: np.ndarray, marked: np.ndarray, cells: np.ndarray,
                  detected: np.ndarray, log_hit: float, log_miss: float, track: bool,
                  count_max: int, llr_max: float) -> np.ndarray:
    """:meth:`BeliefMaps.observe` after the decay (Eq. 22-23, the Bayesian update in
    log-odds), in place on ``counts`` (W, H) uint16 and ``llr`` (W, H): cells outside
    the grid dropped, duplicates counted n times, ``marked`` (W*H,) set where a cell is
    seen first when ``track``; returns those newly marked cells' flat indices.  Call
    only when :func:`enabled`."""
    return _STATE["kernels"]["observe_cells"](counts, llr, marked, cells, detected, log_hit,
                                              log_miss, track, count_max, llr_max)


_NO_TERMINAL = np.zeros((1, 1))
_NO_END = np.zeros((1, 2), dtype=np.int64)


def legal_ties(s: np.ndarray, legal: np.ndarray, tol: float, terminal: np.ndarray | None = None,
               end: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, bool]:
    """(``np.where(legal, s, -inf)``, the indices of its rows within ``tol`` of its
    maximum, whether any is finite): :meth:`HorizonProblem.best_index`'s ties in one
    call; with ``terminal`` (W, H) and ``end`` (n, 2), ``s + terminal[clipped end]``
    first (the look-ahead of :meth:`HorizonProblem.scores`).  Call only when
    :func:`enabled`."""
    if terminal is None or end is None:
        return _STATE["kernels"]["legal_ties"](s, legal, tol, _NO_TERMINAL, _NO_END, False)
    return _STATE["kernels"]["legal_ties"](s, legal, tol, terminal, end, True)


def window_maps(p: np.ndarray, psi: np.ndarray, old: np.ndarray, new: np.ndarray,
                prior: np.ndarray, llr: np.ndarray, r: np.ndarray, psiw: np.ndarray) -> None:
    """In place on the (W, H) buffers ``p`` and ``psi``: NaN over the window ``old``
    (x0, x1, y0, y1), then over ``new`` p from the prior and the window's evidence ``llr``
    with ``r = exp(llr)`` (:func:`mavsearch.core.maps.posterior` after its exp; Eq. 22)
    and ``psiw``.  Call only when :func:`enabled`."""
    _STATE["kernels"]["window_maps"](p, psi, old, new, prior, llr, r, psiw)


def gaussian_weights(sigma: float, truncate: float = 4.0) -> np.ndarray:
    """The weights ``scipy.ndimage.gaussian_filter1d`` correlates with (order 0): its
    ``_gaussian_kernel1d`` reversed, with the very numpy calls it makes (so the same
    doubles), of radius ``int(truncate * sigma + 0.5)``."""
    sd = float(sigma)
    radius = int(truncate * sd + 0.5)
    x = np.arange(-radius, radius + 1)
    phi = np.exp(-0.5 / (sd * sd) * x ** 2)
    return (phi / phi.sum())[::-1].copy()


_NO_OWNER = np.zeros((1, 1), dtype=np.int64)


def terminal_window(out: np.ndarray, boxes: np.ndarray, p: np.ndarray, psi: np.ndarray,
                    owner: np.ndarray | None, ids: np.ndarray, x: int, y: int,
                    others: np.ndarray, par: np.ndarray, g: np.ndarray) -> None:
    """:meth:`Agent._terminal` on its window, in place on the (W, H) buffer ``out``.

    ``boxes`` (3, 4) int64, rows of x0, x1, y0, y1: NaN over the first (the last
    window written), then over the second (where sequences end) the look-ahead's value
    from p and psi known on the third (the second widened by the Gaussian's reach):
    the share (``owner``'s tiles of ``ids`` unless None, then the cells no farther
    from (x, y) than from every ``others`` (k, 2) cell), the gain ``par[i] * term_i /
    par[3 + i]`` of Eq. 7-9 (J1..J3, with ``1 - par[6]`` fresh), and
    ``gaussian_filter1d``'s two passes with the weights ``g`` (:func:`gaussian_weights`)
    computed only where the value is read, times ``par[7]``.  Call only when
    :func:`enabled`."""
    _STATE["kernels"]["terminal_window"](out, boxes, p, psi,
                                         _NO_OWNER if owner is None else owner, ids,
                                         owner is not None, x, y, others, par, g)


def existence(lead: np.ndarray, mx: np.ndarray, my: np.ndarray, rows: np.ndarray,
              maps: np.ndarray, which: np.ndarray) -> np.ndarray:
    """Eq. 15's ``1 - lead * prod_t (1 - clip(m_t, 0, 1))`` per cell, targets in order:
    target t's mass is ``mx[rows[t]] (outer) my[rows[t]]`` when ``which[t] < 0`` (one
    component), else ``maps[which[t]]``; call only when :func:`enabled`."""
    return _STATE["kernels"]["existence"](lead, mx, my, rows, maps, which)


def warm() -> float:
    """Import numba and load (or compile) every kernel for argument types like the
    planner's, so that a run's own time does not include most of it; returns the seconds
    of CPU it took (0 without the kernels).  Optional: the first call of each kernel does
    it too.  An overload for arrays laid out otherwise (a read-only table, another
    contiguity) still loads at its first call, some milliseconds each: a driver on a
    clock also makes throwaway decisions first (``swarm.engine.warm_decisions``)."""
    import time

    t0 = time.process_time()
    if not enabled():
        return 0.0
    from mavsearch.core.grid import footprint_offsets, viable_states
    from mavsearch.core.solvers import sequence_table

    for k in (1, 2):  # the priors pass a column of the centres (contiguous when k = 1)
        axis_mass(np.arange(3.0), np.zeros((k, 2))[:, 0], np.ones(k))
    viable = viable_states(4, 4, 1)
    viable.setflags(write=False)  # as the agents' shared table
    table = sequence_table(1, 1)  # read-only, as the horizon solver's
    p = np.zeros((4, 4))
    evaluate_free(1, 1, 0, table, p, p.copy(), viable, footprint_offsets(0), 0.5)
    evaluate_free(1, 1, 0, np.array(table), p, p.copy(), viable, footprint_offsets(0), 0.5)
    nb = np.zeros((1, 2), dtype=np.int64)
    for seqs in (table, np.array(table)):  # the solver's table, or DE's rounded population
        evaluate_near(1, 1, 0, seqs, p, p.copy(), viable, footprint_offsets(0), 0.5,
                      nb.astype(float), np.ones(1, dtype=bool), nb, np.zeros((1, 1, 2),
                      dtype=np.int64), np.zeros(1, dtype=bool), nb, 1.0, 1.0, 1.0)
    for k in (3, 4):
        solve_free(1, 1, 0, table, p, p.copy(), viable, footprint_offsets(0), 0.5, np.zeros(k))
    for track in (True, False):
        observe_cells(np.zeros((4, 4), dtype=np.uint16), p.copy(), np.zeros(16, dtype=bool),
                      np.zeros((1, 2), dtype=np.int64), np.zeros(1, dtype=bool), 1.0, -1.0,
                      track, 65535, 60.0)
    legal_ties(np.zeros(3), np.ones(3, dtype=bool), 1e-9)
    legal_ties(np.zeros(3), np.ones(3, dtype=bool), 1e-9, p, np.zeros((3, 2), dtype=np.int64))
    box = np.array([0, 2, 0, 2], dtype=np.int64)
    ro = p.copy()
    ro.setflags(write=False)  # the prior is read-only
    for llr in (p[:2, :2], p[:2, :2].copy()):  # a view of the evidence, or a decayed copy
        window_maps(p.copy(), p.copy(), box, box, ro, llr, llr.copy(), llr.copy())
    terms = np.zeros((3, 4))
    for k in (3, 4):  # autonomous (a view of 3 of the 4 terms) and interactive weights
        normalise(terms[:, :k], np.ones(3, dtype=bool), np.zeros(k))
    one = np.zeros(1, dtype=np.int64)
    existence(p, p, p, one, p[None], one)
    for stack in (ro[None], p[None]):  # the class-1 maps only (read-only), or a ring's too
        existence(ro, p, p, one, stack, one)  # the prior's leading product is read-only
    owner = np.zeros((4, 4), dtype=np.int64)
    owner.setflags(write=False)  # the agents' shared tiles
    for tiles in (owner, None):
        terminal_window(p.copy(), np.zeros((3, 4), dtype=np.int64), p, p, tiles,
                        np.zeros(1, dtype=np.int64), 1, 1, np.zeros((1, 2), dtype=np.int64),
                        np.ones(8), gaussian_weights(1.0))
    return time.process_time() - t0


def _build() -> dict[str, Callable[..., Any]]:
    from mavsearch.core import _compiled  # imports numba (ImportError without it)

    return {"axis_mass": _compiled.axis_mass, "evaluate_free": _compiled.evaluate_free,
            "normalise": _compiled.normalise, "existence": _compiled.existence,
            "solve_free": _compiled.solve_free, "observe_cells": _compiled.observe_cells,
            "legal_ties": _compiled.legal_ties, "window_maps": _compiled.window_maps,
            "terminal_window": _compiled.terminal_window,
            "evaluate_near": _compiled.evaluate_near}
