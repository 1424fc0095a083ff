"""The numba kernels of :mod:`mavsearch.core.kernels` (imported only through it).

Module-level functions so that numba's on-disk cache (``cache=True``) finds them again
in the next process.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from llvmlite import binding
from numba.core import types
from numba.extending import get_cython_function_address

from mavsearch.core.grid import DX, DY
from mavsearch.core.priors import ERF_SATURATED

# The double erf that scipy.special.erf's ufunc loop calls (scipy's Cython export;
# the second argument is Cython's skip-dispatch flag), linked by name so that the
# cached machine code stays valid in the next process.
binding.add_symbol("mavsearch_scipy_erf", get_cython_function_address(
    "scipy.special.cython_special", "__pyx_fuse_1erf"))
_erf = types.ExternalFunction("mavsearch_scipy_erf", types.float64(types.float64, types.intc))
_SAT = float(ERF_SATURATED)
_DX = DX.copy()
_DY = DY.copy()
_jit = numba.njit(cache=True, nogil=True)
_INSERTION_MAX = 32  # footprint cells per sequence up to which evaluate_free sorts by insertion


@_jit
def axis_mass(edges, mu, scale, twin):
    # twin[i] < 0: row i + twin[i] may be the same component (a ring's mirror bead);
    # where its mu and scale are the same doubles, so is every z, erf and row: copied.
    k, n = mu.shape[0], edges.shape[0]
    out = np.empty((k, n - 1))
    e = np.empty(n)
    for i in range(k):
        d = twin[i]
        if d < 0 and mu[i + d] == mu[i] and scale[i + d] == scale[i]:
            for j in range(n - 1):
                out[i, j] = out[i + d, j]
            continue
        for j in range(n):
            z = (edges[j] - mu[i]) / scale[i]
            if z >= _SAT:
                e[j] = 1.0
            elif z <= -_SAT:
                e[j] = -1.0
            else:
                e[j] = _erf(z, 1)
        for j in range(n - 1):
            out[i, j] = 0.5 * (e[j + 1] - e[j])
    return out


@_jit
def _block(a, lo, n):
    # numpy's pairwise sum below its block size (loops_utils.h): a plain loop under
    # 8 values, else 8 accumulators added as a tree, then the rest in order.
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_jit
def _pairwise(a, lo, n):
    """numpy's pairwise sum of a[lo:lo+n], the sum add.reduce takes along a contiguous
    row: past 128 values the halves (the first a multiple of 8) are summed apart and
    added.  The recursion on a stack of frames (numba's cache does not keep recursive
    functions); the additions are the same ones."""
    if n <= 128:
        return _block(a, lo, n)
    los = np.empty(64, dtype=np.int64)
    ns = np.empty(64, dtype=np.int64)
    stages = np.zeros(64, dtype=np.int64)
    lefts = np.empty(64)
    top = 0
    los[0], ns[0] = lo, n
    ret = 0.0  # what the frame popped last returned
    while top >= 0:
        fl, fn = los[top], ns[top]
        if fn <= 128:
            ret = _block(a, fl, fn)
            top -= 1
            continue
        n2 = fn // 2
        n2 -= n2 % 8
        if stages[top] == 0:  # the left half first
            stages[top] = 1
            top += 1
            los[top], ns[top], stages[top] = fl, n2, 0
        elif stages[top] == 1:  # then the right half
            lefts[top] = ret
            stages[top] = 2
            top += 1
            los[top], ns[top], stages[top] = fl + n2, fn - n2, 0
        else:
            ret = lefts[top] + ret
            top -= 1
    return ret


@_jit
def evaluate_free(x0, y0, h0, seqs, p, psi, viable, offsets, eta):
    n, q = seqs.shape
    w, h = p.shape
    f = offsets.shape[0]
    m = q * f
    terms = np.zeros((n, 4))
    inside_steps = np.zeros(n, dtype=np.int64)
    viable_steps = np.zeros(n, dtype=np.int64)
    end = np.empty((n, 2), dtype=np.int64)
    pf = p.ravel()
    sf = psi.ravel()
    fs = np.empty(m, dtype=np.int64)  # a row's footprint cells, sorted
    small = m <= _INSERTION_MAX
    pv = np.empty(m)
    sv = np.empty(m)
    pvsv = np.empty(m)
    fresh = 1.0 - eta
    for r in range(n):
        x, y, hd = x0, y0, h0
        ins, via = True, True
        for t in range(q):
            hd = (hd + seqs[r, t]) % 8
            x += _DX[hd]
            y += _DY[hd]
            inside = 0 <= x < w and 0 <= y < h
            ins = ins and inside
            if ins:
                inside_steps[r] += 1
            xc = min(max(x, 0), w - 1)
            yc = min(max(y, 0), h - 1)
            via = via and inside and viable[xc, yc, hd]
            if via:
                viable_steps[r] += 1
            for o in range(f):
                fx = x + offsets[o, 0]
                fy = y + offsets[o, 1]
                v = fx * h + fy if (0 <= fx < w and 0 <= fy < h) else -1
                i = t * f + o
                if small:
                    # Sorted as it grows (insertion, in place): for the few cells of
                    # small footprints np.sort's call and copy cost more than the sort.
                    while i > 0 and fs[i - 1] > v:
                        fs[i] = fs[i - 1]
                        i -= 1
                fs[i] = v
        end[r, 0] = x
        end[r, 1] = y
        if not small:
            fs.sort()  # in place; integers, so the same order as np.sort's
        for i in range(m):
            keep = fs[i] >= 0 and (i == 0 or fs[i] != fs[i - 1])
            if keep:
                pv[i] = pf[fs[i]]
                sv[i] = sf[fs[i]]
            else:
                pv[i] = 0.0
                sv[i] = 0.0
            pvsv[i] = pv[i] * sv[i]
        terms[r, 0] = 0.0 + _pairwise(pv, 0, m)
        terms[r, 1] = fresh * (0.0 + _pairwise(sv, 0, m))
        terms[r, 2] = fresh * (0.0 + _pairwise(pvsv, 0, m))
    return terms, inside_steps, viable_steps, end


@_jit
def normalise(values, mask, floors):
    n, k = values.shape
    out = np.zeros((n, k))
    for c in range(k):
        lo, hi, seen = 0.0, 0.0, False
        for r in range(n):
            if mask[r]:
                v = values[r, c]
                if not seen:
                    lo, hi, seen = v, v, True
                else:
                    lo = min(lo, v)
                    hi = max(hi, v)
        span = hi - lo
        if span > 0:
            span = max(span, floors[c])
            for r in range(n):
                out[r, c] = (values[r, c] - lo) / span
    return out


@_jit
def solve_free(x0, y0, h0, seqs, p, psi, viable, offsets, eta, floors):
    # evaluate_free, relax and normalise of a UAV that hears nobody in one call: every
    # safety tier is 0, so the legal rows are those in the area and viable throughout.
    terms, _, viable_steps, end = evaluate_free(x0, y0, h0, seqs, p, psi, viable, offsets,
                                                eta)
    legal = viable_steps == seqs.shape[1]
    k = floors.shape[0]
    # normalise() needs a legal row (the numpy path returns zeros without one).
    norm = normalise(terms[:, :k], legal, floors) if legal.any() else np.zeros((len(legal), k))
    return norm, legal, end


@_jit
def existence(lead, mx, my, rows, maps, which):
    w, h = lead.shape
    out = np.empty((w, h))
    nt = rows.shape[0]
    for i in range(w):
        for j in range(h):
            v = lead[i, j]
            for t in range(nt):
                # one component: the outer product's term; else its (W, H) map
                m = mx[rows[t], i] * my[rows[t], j] if which[t] < 0 else maps[which[t], i, j]
                m = min(max(m, 0.0), 1.0)
                v = v * (1.0 - m)
            out[i, j] = 1.0 - v
    return out


@_jit
def observe_cells(counts, llr, marked, cells, det, log_hit, log_miss, track, count_max,
                  llr_max):
    # BeliefMaps.observe's update after the decay: the additions in the cells' order
    # (np.add.at's), saturating counts (n increments saturate as one of n), then the
    # clip of every cell seen, after all its additions (clipping twice changes nothing).
    w, h = counts.shape
    m = cells.shape[0]
    seen = np.empty(m, dtype=np.int64)  # the rows inside the grid
    new = np.empty(m, dtype=np.int64)
    n = 0
    nn = 0
    for i in range(m):
        x, y = cells[i, 0], cells[i, 1]
        if not (0 <= x < w and 0 <= y < h):
            continue
        seen[n] = i
        n += 1
        llr[x, y] += log_hit if det[i] else log_miss
        counts[x, y] = min(np.int64(counts[x, y]) + 1, count_max)
        c = x * h + y
        if track and not marked[c]:
            marked[c] = True
            new[nn] = c
            nn += 1
    for j in range(n):
        x, y = cells[seen[j], 0], cells[seen[j], 1]
        llr[x, y] = min(max(llr[x, y], -llr_max), llr_max)
    return new[:nn]


@_jit
def legal_ties(s, legal, tol, terminal, end, use_terminal):
    # s + terminal[clipped end] when use_terminal (the look-ahead, one addition per
    # row as scores() makes it), np.where(legal, ., -inf), then the rows within tol of
    # its max (numpy's max: NaN wins, and then nothing ties) and whether any is finite.
    n = s.shape[0]
    w, h = terminal.shape
    scores = np.empty(n)
    best = -np.inf
    nan = False
    finite = False
    for i in range(n):
        v = s[i]
        if use_terminal:
            v = v + terminal[min(max(end[i, 0], 0), w - 1), min(max(end[i, 1], 0), h - 1)]
        v = v if legal[i] else -np.inf
        scores[i] = v
        if v != v:
            nan = True
        else:
            finite = finite or (v > -np.inf and v < np.inf)
            best = max(best, v)
    ties = np.empty(n, dtype=np.int64)
    nt = 0
    if not nan:
        thr = best - tol
        for i in range(n):
            if scores[i] >= thr:
                ties[nt] = i
                nt += 1
    return scores, ties[:nt], finite


@_jit
def window_maps(p, psi, old, new, prior, llr, r, psiw):
    # Agent._horizon_maps's writes: the last window back to NaN, then posterior()'s
    # arithmetic after its exp (num / (num + (1 - prior)), the prior where L is 0)
    # and psi in the new one.
    for i in range(old[0], old[1]):
        for j in range(old[2], old[3]):
            p[i, j] = np.nan
            psi[i, j] = np.nan
    x0, y0 = new[0], new[2]
    for i in range(new[1] - x0):
        for j in range(new[3] - y0):
            pr = prior[x0 + i, y0 + j]
            if llr[i, j] == 0.0:
                p[x0 + i, y0 + j] = pr
            else:
                num = pr * r[i, j]
                p[x0 + i, y0 + j] = num / (num + (1.0 - pr))
            psi[x0 + i, y0 + j] = psiw[i, j]


@_jit
def terminal_window(out, boxes, p, psi, owner, ids, use_tiles, sx, sy, others, par, g):
    # Agent._terminal on its window: the last box of ``out`` back to NaN; the share
    # (tiles of ``ids`` when use_tiles, then the Voronoi test against ``others``, with
    # the libm hypot numpy's calls) and the gain of Eq. 7-9 on the window c of p and
    # psi; then gaussian_filter1d's two passes, the first (axis 0) on the rows of v
    # only, the second (axis 1) on v only, times the look-ahead's weight.
    # boxes: (3, 4) x0, x1, y0, y1 of the last box, of v and of c; par: the weights
    # and floors of J1..J3, eta and the look-ahead's weight.
    #
    # Each pass is scipy's NI_Correlate1D for a symmetric kernel (mode "constant"): at
    # each point the centre's product, then the pairs outward to inward (jj = -r .. -1),
    # each pair's sum times its weight, added in that order, with zeros beyond the line
    # (here zero padding, r cells each side, as scipy's line buffer).  The points of a
    # line are summed side by side (one sweep over jj for all): each point's additions
    # keep their order.
    for i in range(boxes[0, 0], boxes[0, 1]):
        for j in range(boxes[0, 2], boxes[0, 3]):
            out[i, j] = np.nan
    x0, y0 = boxes[2, 0], boxes[2, 2]
    nx, ny = boxes[2, 1] - x0, boxes[2, 3] - y0
    r = (g.shape[0] - 1) // 2
    fresh = 1.0 - par[6]
    n_o = others.shape[0]
    n_id = ids.shape[0]
    gain = np.zeros((nx + 2 * r, ny))  # the window's rows, r zero rows each side
    for i in range(nx):
        gx = x0 + i
        for j in range(ny):
            gy = y0 + j
            pv = p[gx, gy]
            fr = fresh * psi[gx, gy]
            gain[r + i, j] = (par[0] * pv / par[3] + par[1] * fr / par[4]
                              + par[2] * pv * fr / par[5])
    if use_tiles or n_o > 0:
        for i in range(nx):
            gx = x0 + i
            for j in range(ny):
                gy = y0 + j
                keep = True
                if use_tiles:
                    keep = False
                    o = owner[gx, gy]
                    for k in range(n_id):
                        if o == ids[k]:
                            keep = True
                            break
                if keep and n_o > 0:
                    # hypot(mine) <= hypot(other) for every other, decided on the integer
                    # sums of squares where they differ (hypot's order is theirs there:
                    # distinct integer sums are farther apart than hypot's error; checked
                    # over every offset up to 400 in the tests) and with hypot itself,
                    # as numpy compares, where they are equal.
                    dmx, dmy = gx - sx, gy - sy
                    sm = dmx * dmx + dmy * dmy
                    for k in range(n_o):
                        dox, doy = gx - others[k, 0], gy - others[k, 1]
                        so = dox * dox + doy * doy
                        if so < sm or (so == sm and math.hypot(float(dox), float(doy))
                                       < math.hypot(float(dmx), float(dmy))):
                            keep = False
                            break
                if not keep:
                    gain[r + i, j] = 0.0
    vx0, vy0 = boxes[1, 0], boxes[1, 2]
    rows, cols = boxes[1, 1] - vx0, boxes[1, 3] - vy0
    first = np.zeros((rows, ny + 2 * r))  # the first pass, r zero columns each side
    gc = g[r]
    for a in range(rows):  # axis 0, at the rows of v: the window's columns side by side
        ci = r + vx0 - x0 + a
        for j in range(ny):
            first[a, r + j] = gain[ci, j] * gc
        for jj in range(-r, 0):
            wt = g[r + jj]
            for j in range(ny):
                first[a, r + j] += (gain[ci + jj, j] + gain[ci - jj, j]) * wt
    acc = np.empty(cols)
    c0 = r + vy0 - y0
    for a in range(rows):  # axis 1, along a row of the first pass, at the columns of v
        for b in range(cols):
            acc[b] = first[a, c0 + b] * gc
        for jj in range(-r, 0):
            wt = g[r + jj]
            for b in range(cols):
                acc[b] += (first[a, c0 + b + jj] + first[a, c0 + b - jj]) * wt
        for b in range(cols):
            out[vx0 + a, vy0 + b] = par[7] * acc[b]


@_jit
def evaluate_near(x0, y0, h0, seqs, p, psi, viable, offsets, eta, nbf, near, nb, where,
                  planned0, rc, d_min, min_safe_m, cell_m):
    # HorizonProblem.evaluate with neighbours: evaluate_free's J1-J3 and legality, then
    # per row and horizon step the mean distance to the neighbours in J4's reach
    # (Eq. 11-12 before its log10, which stays numpy's), and _safety's tiers: every
    # distance a hypot (libm's, as np.hypot) or sqrt of the same sums, every min exact.
    terms, inside_steps, viable_steps, end = evaluate_free(x0, y0, h0, seqs, p, psi, viable,
                                                           offsets, eta)
    n, q = seqs.shape
    m = nb.shape[0]
    k = rc.shape[0]
    n_near = 0
    for j in range(m):
        if near[j]:
            n_near += 1
    mean_d = np.empty((n, q))
    tier = np.empty(n, dtype=np.int64)
    sep = np.empty(n)
    reach = np.empty(n)
    xs = np.empty(q, dtype=np.int64)
    ys = np.empty(q, dtype=np.int64)
    for r in range(n):
        x, y, hd = x0, y0, h0
        for t in range(q):
            hd = (hd + seqs[r, t]) % 8
            x += _DX[hd]
            y += _DY[hd]
            xs[t] = x
            ys[t] = y
        if n_near > 0:
            for t in range(q):
                # One after another: numpy's d[:, :, near] has the neighbours' axis
                # outermost in memory (advanced indexing), so its mean adds them in turn.
                tot = 0.0
                for j in range(m):
                    if near[j]:
                        dx = float(xs[t]) - nbf[j, 0]
                        dy = float(ys[t]) - nbf[j, 1]
                        tot += math.sqrt(dx * dx + dy * dy) * cell_m
                mean_d[r, t] = max(tot / n_near, 1.0)
        horizon_ok = True
        for t in range(q):
            for j in range(m):
                if math.hypot(float(xs[t] - where[j, t, 0]),
                              float(ys[t] - where[j, t, 1])) < d_min:
                    horizon_ok = False
        d_sep = math.inf
        plan_ok = True
        cur_ok = True
        for j in range(m):
            d_cur = math.hypot(float(xs[0] - nb[j, 0]), float(ys[0] - nb[j, 1]))
            d_sep = min(d_sep, d_cur)
            cur_ok = cur_ok and d_cur >= d_min
            if planned0[j]:
                plan_ok = plan_ok and math.hypot(float(xs[0] - where[j, 0, 0]),
                                                 float(ys[0] - where[j, 0, 1])) >= d_min
        sep[r] = d_sep * cell_m
        if k:
            rd = math.inf
            for i in range(k):
                rd = min(rd, math.hypot(float(xs[0] - rc[i, 0]), float(ys[0] - rc[i, 1])))
            reach[r] = rd * cell_m
        else:
            reach[r] = math.inf
        reach_ok = reach[r] >= min_safe_m
        tier[r] = (4 if not plan_ok else 3 if not cur_ok else 2 if not reach_ok
                   else 1 if not horizon_ok else 0)
    return terms, inside_steps, viable_steps, end, mean_d, tier, sep, reach
