"""Numba kernels of the entropy-based exploration (imported lazily by exploration.py).

They read the filter's buffer in its internal layout ``buf[i, v, o, k, j]`` (azimuth,
motion, occupancy, distance, elevation; see :mod:`impep.bvm.kernels`).

The joint entropy needs one logarithm per (cell, o, v): 17.5 million at the seed's 324,000
cells × 54 states. ``np.log`` is not vectorised by numba on this machine, so the logarithm
is computed from the float's bits: log2(p) = e + log2(m) with p = m·2^e, m ∈ [1, 2), and
log2(m) ≈ (m − 1)·P5(m), a degree-5 polynomial fitted on [1, 2] (max error 1.9e-5 in log2,
so the entropy is within 1.3e-5·Σp = 1.3e-5 nats of the exact value). Pure integer and float
arithmetic, which LLVM vectorises over the contiguous elevation axis.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

# log2(m)/(m-1) on [1, 2], Chebyshev fit converted to a power series (numpy.polynomial)
_C0, _C1, _C2 = np.float32(3.11075639), np.float32(-3.30890996), np.float32(2.58092798)
_C3, _C4, _C5 = np.float32(-1.22147409), np.float32(0.31554175), np.float32(-0.0341732)
_LN2 = np.float32(0.6931471805599453)


@njit(parallel=True, fastmath=True, cache=True)
def entropy_and_occupancy(buf, ent, occ):
    """ent[k, i, j] = −Σ_{o,v} p ln p (nats); occ[k, i, j] = Σ_v p(o=1, v)."""
    nt, V, _, n, npf = buf.shape
    for i in prange(nt):
        mant = np.empty(npf, np.int32)
        mf = mant.view(np.float32)
        acc = np.empty(npf, np.float32)
        p1 = np.empty(npf, np.float32)
        for k in range(n):
            acc[:] = 0.0
            p1[:] = 0.0
            for o in range(2):
                for v in range(V):
                    row = buf[i, v, o, k]
                    bits = row.view(np.int32)
                    for j in range(npf):
                        mant[j] = (bits[j] & 0x007FFFFF) | 0x3F800000
                    for j in range(npf):
                        e = np.float32(((bits[j] >> 23) & 0xFF) - 127)
                        m = mf[j]
                        poly = ((((_C5 * m + _C4) * m + _C3) * m + _C2) * m + _C1) * m + _C0
                        p = row[j]
                        acc[j] -= p * (e + (m - np.float32(1.0)) * poly) * _LN2
                    if o == 1:
                        for j in range(npf):
                            p1[j] += row[j]
            for j in range(npf):
                ent[k, i, j] = acc[j]
                occ[k, i, j] = p1[j]


@njit(parallel=True, cache=True)
def frontier_utility(ent, occ, wrap_theta, threshold, frontier, grad, free):
    """Per line of sight (i, j): the frontier cell (the one just before the first cell with
    P(O=1) > threshold; the farthest cell when there is none; −1 when the first cell is
    already occupied), the norm of the entropy gradient there (backward differences along ρ,
    θ, φ, in index units; 0 across a non-wrapping edge) and 1 − P(O=1) there."""
    n, nt, npf = ent.shape
    for i in prange(nt):
        ib = i - 1
        if ib < 0:
            ib = nt - 1 if wrap_theta else 0
        for j in range(npf):
            first = n
            for k in range(n):
                if occ[k, i, j] > threshold:
                    first = k
                    break
            if first == 0:
                frontier[i, j] = -1
                grad[i, j] = 0.0
                free[i, j] = 0.0
                continue
            f = first - 1 if first < n else n - 1
            h = ent[f, i, j]
            dr = h - ent[f - 1, i, j] if f > 0 else 0.0
            dt = h - ent[f, ib, j]
            dp = h - ent[f, i, j - 1] if j > 0 else 0.0
            frontier[i, j] = f
            grad[i, j] = np.sqrt(dr * dr + dt * dt + dp * dp)
            free[i, j] = 1.0 - occ[f, i, j]
