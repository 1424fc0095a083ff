"""The world sensor's draws compiled (numba; imported only when the planner's kernels are
on, :func:`mavsearch.core.kernels.enabled`): each vehicle's own stream,
``default_rng([seed, 1, step, vehicle]).random(n)``, without making a Generator.

numpy's own algorithms, step by step, in 64-bit unsigned integers: SeedSequence's
hash mixing of the four 32-bit entropy words (pool of 4, no spawn key) and its
``generate_state(4, uint64)``; PCG64's seeding (``pcg_setseq_128_srandom``) and its
XSL-RR output; a double as ``(next64 >> 11) * 2**-53``.  The 128-bit state is two
64-bit halves.  ``tests/mavsearch/test_world.py`` compares the draws with numpy's
generator for many entropies, bit for bit.
"""

from __future__ import annotations

import numba
import numpy as np

_jit = numba.njit(cache=True, nogil=True)

_M32 = np.uint64(0xFFFFFFFF)
_INIT_A = np.uint64(0x43B0D7E5)
_MULT_A = np.uint64(0x931E8875)
_INIT_B = np.uint64(0x8B51F9DD)
_MULT_B = np.uint64(0x58F38DED)
_MIX_L = np.uint64(0xCA01F9DD)
_MIX_R = np.uint64(0x4973F715)
_S16 = np.uint64(16)
_S32 = np.uint64(32)
_S58 = np.uint64(58)
_S63 = np.uint64(63)
_S1 = np.uint64(1)
_S11 = np.uint64(11)
_S64M = np.uint64(63)
# PCG's default 128-bit multiplier, high and low halves.
_MUL_HI = np.uint64(2549297995355413924)
_MUL_LO = np.uint64(4865540595714422341)
_TO_DOUBLE = 1.0 / 9007199254740992.0


@_jit
def _mul_full(a, b):
    # (high, low) 64-bit halves of the 128-bit product of two 64-bit words.
    a_lo = a & _M32
    a_hi = a >> _S32
    b_lo = b & _M32
    b_hi = b >> _S32
    p0 = a_lo * b_lo
    p1 = a_lo * b_hi
    p2 = a_hi * b_lo
    p3 = a_hi * b_hi
    mid = (p0 >> _S32) + (p1 & _M32) + (p2 & _M32)
    hi = p3 + (p1 >> _S32) + (p2 >> _S32) + (mid >> _S32)
    lo = (mid << _S32) | (p0 & _M32)
    return hi, lo


@_jit
def _step(sh, sl, ih, il):
    # PCG's LCG step on the 128-bit state: state * multiplier + inc (mod 2**128).
    hi, lo = _mul_full(sl, _MUL_LO)
    hi = hi + sh * _MUL_LO + sl * _MUL_HI
    lo2 = lo + il
    carry = np.uint64(1) if lo2 < lo else np.uint64(0)
    return hi + ih + carry, lo2


@_jit
def _hashmix(value, h):
    # SeedSequence's hashmix on 32-bit words; returns (value, new hash constant).
    value = (value ^ h) & _M32
    h = (h * _MULT_A) & _M32
    value = (value * h) & _M32
    value ^= value >> _S16
    return value, h


@_jit
def _mix(x, y):
    r = (_MIX_L * x - _MIX_R * y) & _M32
    r ^= r >> _S16
    return r


@_jit
def _seed_words(entropy):
    # SeedSequence(entropy) (4 uint32 words) .generate_state(8) as uint32 words.
    pool = np.empty(4, dtype=np.uint64)
    h = _INIT_A
    for i in range(4):
        pool[i], h = _hashmix(np.uint64(entropy[i]), h)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                v, h = _hashmix(pool[i_src], h)
                pool[i_dst] = _mix(pool[i_dst], v)
    out = np.empty(8, dtype=np.uint64)
    hb = _INIT_B
    for i in range(8):
        v = pool[i % 4]
        v = (v ^ hb) & _M32
        hb = (hb * _MULT_B) & _M32
        v = (v * hb) & _M32
        v ^= v >> _S16
        out[i] = v
    return out


@_jit
def uniforms(entropy, out):
    # out[i, :] = default_rng(entropy[i]).random(out.shape[1]) for each row of uint32 words.
    n, s = out.shape
    for i in range(n):
        w = _seed_words(entropy[i])
        # generate_state(4, uint64): little-endian pairs of the 32-bit words.
        s_hi = w[0] | (w[1] << _S32)
        s_lo = w[2] | (w[3] << _S32)
        q_hi = w[4] | (w[5] << _S32)
        q_lo = w[6] | (w[7] << _S32)
        # pcg_setseq_128_srandom: inc = (initseq << 1) | 1; state = 0; step;
        # state += initstate; step.
        ih = (q_hi << _S1) | (q_lo >> _S63)
        il = (q_lo << _S1) | _S1
        sh, sl = _step(np.uint64(0), np.uint64(0), ih, il)
        lo = sl + s_lo
        carry = np.uint64(1) if lo < sl else np.uint64(0)
        sh, sl = sh + s_hi + carry, lo
        sh, sl = _step(sh, sl, ih, il)
        for c in range(s):
            sh, sl = _step(sh, sl, ih, il)
            x = sh ^ sl
            rot = sh >> _S58
            v = (x >> rot) | (x << ((np.uint64(64) - rot) & _S64M))
            out[i, c] = np.float64(v >> _S11) * _TO_DOUBLE
