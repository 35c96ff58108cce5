"""Numba kernels of the entropy-based exploration (imported lazily by exploration.py).

They read the filter's buffer in its internal layout ``buf[i, v, o, k, j]`` (azimuth row,
rotated by ``rot``; motion, occupancy, distance, elevation; see :mod:`impep.bvm.kernels`).

The joint entropy needs one logarithm per (cell, o, v): 17.5 million at the paper's 324,000
cells × 54 states; it is computed from the float's bits (:func:`impep.bvm.kernels.
neg_plogp_add`). The live loop's filter step finds the exploration's terms itself in its last
pass, summing only the entropy runs the frontier's gradient reads
(:meth:`impep.bvm.OccupancyFilter.frontier_terms`, :func:`impep.bvm.kernels._frontier_row`).
Here: :func:`entropy_and_occupancy`, the whole map's entropy as a pass of its own (the status
line, a state that did not come from a step); :func:`frontier_utility` from a whole entropy;
:func:`frontier_utility_from_state`, the frontier-only entropy read from the buffer (a filter
without ``frontier_threshold``).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from impep.kernel_math import atan2_f32, exp_neg_run, neg_plogp_add

from .filter_kernels import frontier_cell


@njit(error_model="numpy", parallel=True, fastmath=True, cache=True, nogil=True)
def entropy_and_occupancy(buf, ent, occ, rot):
    """ent[k, g, j] = −Σ_{o,v} p ln p (nats); occ[k, g, j] = Σ_v p(o=1, v); g = i − rot."""
    nt, V, _, n, npf = buf.shape
    for i in prange(nt):
        g = (i - rot) % nt
        mant = np.empty(npf, np.int32)
        acc = np.empty(npf, np.float32)
        p1 = np.empty(npf, np.float32)
        for k in range(n):
            acc[:] = 0.0
            p1[:] = 0.0
            for v in range(V):
                neg_plogp_add(buf[i, v, 0, k], acc, mant)
                row = buf[i, v, 1, k]
                neg_plogp_add(row, acc, mant)
                for j in range(npf):
                    p1[j] += row[j]
            for j in range(npf):
                ent[k, g, j] = acc[j]
                occ[k, g, j] = p1[j]


@njit(error_model="numpy", inline="always", nogil=True)
def _gradient_norm(ent, f, g, gb, j):
    """‖∇H‖ at cell (f, g, j) from backward differences along ρ, θ (to row ``gb``) and φ, in
    index units; 0 across the grid's first distance or elevation."""
    h = ent[f, g, j]
    dr = h - ent[f - 1, g, j] if f > 0 else 0.0
    dt = h - ent[f, gb, j]
    dp = h - ent[f, g, j - 1] if j > 0 else 0.0
    return np.sqrt(dr * dr + dt * dt + dp * dp)


@njit(error_model="numpy", parallel=True, cache=True, nogil=True)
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
            f = frontier_cell(occ, i, j, n, threshold)
            if f < 0:
                frontier[i, j] = -1
                grad[i, j] = 0.0
                free[i, j] = 0.0
                continue
            frontier[i, j] = f
            grad[i, j] = _gradient_norm(ent, f, i, ib, j)
            free[i, j] = 1.0 - occ[f, i, j]


@njit(error_model="numpy", parallel=True, fastmath=True, cache=True, nogil=True)
def frontier_utility_from_state(buf, rot, occ, wrap_theta, threshold, frontier, grad, free,
                                ent):
    """:func:`frontier_utility` with the entropies taken from the filter's buffer, only where
    the gradients read them: per azimuth row g, the distances k = f and f − 1 of its own
    frontier cells and k = f of the next row's (its backward θ neighbour), each summed over
    a whole run of elevations (vectorised as in :func:`entropy_and_occupancy`). The other
    cells of ``ent`` (N, nT, nP) are left as they were: scratch, not a result.

    On an unexplored map every frontier is at the farthest cell, so two or three of the N
    distances per row are summed instead of N."""
    n, nt, npf = occ.shape
    V = buf.shape[1]
    for g in prange(nt):
        for j in range(npf):
            f = frontier_cell(occ, g, j, n, threshold)
            frontier[g, j] = f
            free[g, j] = 1.0 - occ[f, g, j] if f >= 0 else 0.0
    for g in prange(nt):
        need = np.zeros(n, np.bool_)
        gn = g + 1
        if gn == nt:
            gn = 0 if wrap_theta else -1
        for j in range(npf):
            f = frontier[g, j]
            if f >= 0:
                need[f] = True
                if f > 0:
                    need[f - 1] = True
            if gn >= 0:
                f = frontier[gn, j]
                if f >= 0:
                    need[f] = True
        i = (g + rot) % nt
        mant = np.empty(npf, np.int32)
        acc = np.empty(npf, np.float32)
        for k in range(n):
            if not need[k]:
                continue
            acc[:] = 0.0
            for v in range(V):
                neg_plogp_add(buf[i, v, 0, k], acc, mant)
                neg_plogp_add(buf[i, v, 1, k], acc, mant)
            for j in range(npf):
                ent[k, g, j] = acc[j]
    for g in prange(nt):
        gb = g - 1
        if gb < 0:
            gb = nt - 1 if wrap_theta else 0
        for j in range(npf):
            f = frontier[g, j]
            grad[g, j] = _gradient_norm(ent, f, g, gb, j) if f >= 0 else 0.0


@njit(error_model="numpy", cache=True, nogil=True)
def gaze_terms(dirs, R, pan_lo, pan_hi, sin_lo, sin_hi, G, amp, inv_w2, ok, inhib):
    """Per line of sight (the gaze chooser's, :class:`impep.bvm.exploration.GazeChooser`):
    whether the head can look along it, and its inhibition of return.

    dirs (nT, nP, 3) float32 unit vectors in the map's frame; R (3, 3) float32 = head_rotation
    (into {PT}); a direction d = R·dir is reachable when its pan atan2(d_x, d_z) is in
    [pan_lo, pan_hi] and its tilt asin(d_y) in the limits, i.e. d_y in [sin_lo, sin_hi].
    inhib = Π_f (1 − amp_f exp((min(d·G_f, 1) − 1) · inv_w2)) over the fixations G (F, 3)
    (angle² ≈ 2(1 − cos), so the exponent is −angle²/2w²). ok (nT, nP) bool, inhib (nT, nP)
    float32 written. One pass, no matrix product (OpenBLAS's threads spin after one) and
    the exponentials a row at a time (impep.kernel_math.exp_neg_run)."""
    nT, nP, _ = dirs.shape
    F = G.shape[0]
    arg = np.empty(max(F, 1) * nP, np.float32)
    scale = np.empty(max(F, 1) * nP, np.int32)
    one = np.float32(1.0)
    for i in range(nT):
        for j in range(nP):
            a = dirs[i, j, 0]
            b = dirs[i, j, 1]
            c = dirs[i, j, 2]
            x = R[0, 0] * a + R[0, 1] * b + R[0, 2] * c
            y = R[1, 0] * a + R[1, 1] * b + R[1, 2] * c
            z = R[2, 0] * a + R[2, 1] * b + R[2, 2] * c
            p = atan2_f32(x, z)
            ok[i, j] = (p >= pan_lo) & (p <= pan_hi) & (y >= sin_lo) & (y <= sin_hi)
            for f in range(F):
                cs = min(x * G[f, 0] + y * G[f, 1] + z * G[f, 2], one)
                arg[f * nP + j] = (cs - one) * inv_w2
        if F:
            exp_neg_run(arg, scale)
        for j in range(nP):
            k = one
            for f in range(F):
                k *= one - amp[f] * arg[f * nP + j]
            inhib[i, j] = k
