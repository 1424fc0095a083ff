"""Compiled inner loops of the planner (numba), each the very arithmetic of its numpy path.

The planner's cost on small grids is not arithmetic but the fixed cost of many small
numpy calls (docs/performance.md): the prior's erf over the ring beads (Eq. 19-20) and
the horizon objective of one UAV's 3^q sequences (Eq. 7-9).  Here each is one loop,
compiled with numba when it is installed (``pip install 'mavsearch[fast]'``).  The
numpy paths stay and are what runs without numba or with ``MAVSEARCH_NUMBA=0``;
``tests/mavsearch/core/test_core_kernels.py`` checks that both give the same numbers,
bit for bit, on whole runs.

What keeps the numbers the same: only IEEE operations that round the same everywhere
(+, -, *, /, comparisons; numba does not fuse a*b+c or reorder sums without
``fastmath``), erf through the very function scipy's ufunc calls (its Cython export),
and sums in numpy's own order (:func:`_pairwise`).  Whatever numpy computes with its
own SIMD code or BLAS (exp, power, log10, hypot, the objective's weighted sum) stays
in numpy.

Compiled on first use (about a second, then cached on disk by numba).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["axis_mass", "enabled", "evaluate_free", "set_enabled"]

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


def axis_mass(edges: np.ndarray, mu: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(k, n-1) ``0.5 * diff(erf((edges - mu_k) / scale_k))``, erf only where |z| < 6.

    :func:`mavsearch.core.priors._axis_mass` with its saturation mask; call only
    when :func:`enabled`.
    """
    return _STATE["kernels"]["axis_mass"](edges, mu, scale)


def evaluate_free(x0: int, y0: int, h0: int, seqs: np.ndarray, p: np.ndarray,
                  psi: np.ndarray, viable: np.ndarray, offsets: np.ndarray,
                  eta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`HorizonProblem.evaluate` for a UAV that hears nobody, with viability:
    (terms (n, 4), inside_steps (n,), viable_steps (n,), end (n, 2)); call only when
    :func:`enabled`."""
    return _STATE["kernels"]["evaluate_free"](x0, y0, h0, seqs, p, psi, viable, offsets, eta)


def _build() -> dict[str, Callable[..., Any]]:
    from mavsearch.core import _compiled  # imports numba (ImportError without it)

    return {"axis_mass": _compiled.axis_mass, "evaluate_free": _compiled.evaluate_free}
