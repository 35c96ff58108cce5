"""Numba kernels of the auditory sensor model (imported lazily, like every kernel of the map).

The equations are documented in :mod:`impep.bvm.auditory_model`. ``cache=True``, parallel over
azimuth columns.
"""

from __future__ import annotations


import numpy as np
from numba import njit, prange

from impep.kernel_math import exp_neg_run, ln1p_run

# fast-math without "no NaN / no inf" (the kernels test for non-finite inputs)
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
_INF = np.float32(np.inf)


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def auditory_loglik(x, mu, inv_sigma, lognorm, d0, d1, wd, log_ps, log_1ps, weight,
                    out0, out1):
    """x: (Q,) cues [τ, ΔL_1..ΔL_M]; mu, inv_sigma: (D, 2, Q, nT, nP) normal parameters per
    calibration distance d, S (0: source elsewhere, 1: source here) and cue channel q,
    already interpolated in angle onto the BVM columns; lognorm: (D, 2, nT, nP) =
    −Σ_q log(σ_q √(2π)); d0, d1, wd: (N,) the two calibration distances around each BVM
    distance and the weight of d1 (linear in log-distance): log P(Z | O) per calibration
    distance is interpolated. out0, out1: (N, nT, nP).

    The columns in 16 runs of consecutive ones, handed to the threads one at a time; in a run
    each channel is one contiguous pass (float32 sums of squared z-scores), and the
    log-sum-exp of the source term is one vectorised pass (impep.kernel_math)."""
    D, _, Q, nT, nP = mu.shape
    N = d0.size
    C = nT * nP
    muf = mu.reshape(D, 2, Q, C)
    ivf = inv_sigma.reshape(D, 2, Q, C)
    lnf = lognorm.reshape(D, 2, C)
    o0 = out0.reshape(N, C)
    o1 = out1.reshape(N, C)
    nch = 16
    for c in prange(nch):
        a = c * C // nch
        b = (c + 1) * C // nch
        L = b - a
        ll = np.empty((D, 2, L), np.float32)
        hi = np.empty(L, np.float32)
        mant = np.empty(L, np.int32)
        for d in range(D):
            for s in range(2):
                acc = ll[d, s]
                acc[:] = 0.0
                for q in range(Q):
                    xq = np.float32(x[q])
                    m = muf[d, s, q, a:b]
                    iv = ivf[d, s, q, a:b]
                    for j in range(L):
                        t = (xq - m[j]) * iv[j]
                        acc[j] += t * t
                ln = lnf[d, s, a:b]
                for j in range(L):
                    acc[j] = ln[j] - np.float32(0.5) * acc[j]
            # O = 1: P(S=1|O=1) P(Z | S=1) + P(S=0|O=1) P(Z | S=0), in logs: hi + ln(1 + e^−Δ)
            # (exp and ln1p from the floats' bits, within 1.3e-5 nats; a library call each
            # kept the loop scalar)
            l0 = ll[d, 0]
            l1 = ll[d, 1]
            ps = np.float32(log_ps)
            qs = np.float32(log_1ps)
            for j in range(L):
                hi[j] = max(ps + l1[j], qs + l0[j])
            for j in range(L):
                l1[j] = min(ps + l1[j], qs + l0[j]) - hi[j]
            exp_neg_run(l1, mant)
            ln1p_run(l1, mant)
            for j in range(L):
                l1[j] += hi[j]
        for k in range(N):
            w = np.float32(wd[k])
            wa = np.float32(weight) * (np.float32(1.0) - w)
            wb = np.float32(weight) * w
            la0 = ll[d0[k], 0]
            lb0 = ll[d1[k], 0]
            la1 = ll[d0[k], 1]
            lb1 = ll[d1[k], 1]
            r0 = o0[k, a:b]
            r1 = o1[k, a:b]
            for j in range(L):
                r0[j] = wa * la0[j] + wb * lb0[j]
            for j in range(L):
                r1[j] = wa * la1[j] + wb * lb1[j]


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def add_audition(l1, l0, s1, s0, occ, ceiling, step_max, masked):
    """The auditory log-likelihoods added to the step's evidence, in one pass (the live loop;
    runtime.py says why each rule is there): where ``masked`` and the map's P(O = 1) ``occ``
    is above ``ceiling`` nothing is added; elsewhere l0 += s0 and l1 += min(s1, s0 +
    step_max), so one step moves a cell's log-odds by at most ``step_max`` nats.
    l1, l0, s1, s0: (N, nT, nP) float32; occ the same shape (read only when ``masked``)."""
    N, nT, nP = l1.shape
    for i in prange(nT):
        for k in range(N):
            for j in range(nP):
                if masked and occ[k, i, j] > ceiling:
                    continue
                a0 = s0[k, i, j]
                l1[k, i, j] += min(s1[k, i, j], a0 + step_max)
                l0[k, i, j] += a0
