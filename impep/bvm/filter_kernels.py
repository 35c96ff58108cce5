"""Numba kernels of the Bayesian occupancy filter (imported lazily: ``import impep.bvm`` does not import numba).
The filter's state buffer has the memory layout ``(n_theta, V, 2, n, n_phi)`` (float32,
C order), its azimuth rows rotated: on a full turn of azimuth the grid's row g is held in
buffer row (g + rot) mod n_theta, so that a pan (a whole-cell θ shift) only changes ``rot``
and moves no data. The kernels take ``rot`` and index the grid-shaped arrays (observations,
outputs) by g. Within a row every motion, occupancy state and distance is a contiguous run
over elevation, so the prediction through the antecedent cells c − v reads shifted
contiguous runs (SIMD-friendly) and the three azimuth rows a row needs stay in cache: each
state value crosses the memory bus once per step. The public view is :attr:`OccupancyFilter.state`.

Every kernel is ``cache=True`` (compiled once per machine) and ``parallel=True`` over azimuth
rows or pixel chunks. The equations are documented in :mod:`impep.bvm.filter`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from impep.kernel_math import exp_neg_run, neg_plogp_add

# fast-math without "no NaN / no inf" (the kernels test for non-finite inputs)
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
_INF = np.float32(np.inf)


# --------------------------------------------------------------------------------------------
# Bayesian occupancy filter (Tay et al. 2008; Ferreira et al. 2011, sec. 4.1.1)

@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def bof_step(src4, dst4, ll0, ll1, mot, eps, mix, prior1, wrap, floor, rot):
    """One prediction + estimation step, ``src4`` → ``dst4`` (both ``(nT, V, 2, N, nP)``,
    rows rotated by ``rot``, see the module docstring).

    ``ll0``, ``ll1``: (N, nT, nP) log-likelihoods of the observations for O = 0 and O = 1;
    ``mot``: (V, 3) int64 displacements (dk, di, dj) per step. Each (row, motion, o) block is
    handled as one contiguous run of N·nP values (the ρ shift is a shift by nP, the φ shift by
    1, the cells whose antecedent leaves the grid are then set to the prior), so the loops are
    long enough to vectorise. Returns the number of non-finite log-likelihoods met (treated
    as no evidence).
    """
    nT, V, _, N, nP = src4.shape
    M = N * nP
    src = src4.reshape(nT, V, 2, M)
    dst = dst4.reshape(nT, V, 2, M)
    p1v = prior1 / V
    p0v = (1.0 - prior1) / V
    e = np.float32(eps)
    pa0 = np.float32(p0v + eps * (p1v - p0v))
    pa1 = np.float32(p1v - eps * (p1v - p0v))
    keep = np.float32(1.0 - mix)
    share = np.float32(mix / V)
    fl = np.float32(floor)
    bad = np.zeros(nT, np.int64)
    for i in prange(nT):
        A0 = np.zeros(M, np.float32)
        A1 = np.zeros(M, np.float32)
        S0 = np.empty(M, np.float32)
        S1 = np.empty(M, np.float32)
        mant = np.empty(M, np.int32)
        for v in range(V):
            dk = mot[v, 0]
            di = mot[v, 1]
            dj = mot[v, 2]
            ai = i - di
            rowok = True
            if ai < 0 or ai >= nT:
                if wrap:
                    ai = ai % nT
                else:
                    rowok = False
            d0 = dst[i, v, 0]
            d1 = dst[i, v, 1]
            klo = max(0, dk)
            khi = min(N, N + dk)
            if not rowok or khi <= klo:
                for f in range(M):
                    d0[f] = pa0
                for f in range(M):
                    d1[f] = pa1
            else:
                off = dk * nP + dj
                lo = max(klo * nP, off)
                hi = min(khi * nP, M + off)
                s0 = src[ai, v, 0, lo - off:hi - off]
                s1 = src[ai, v, 1, lo - off:hi - off]
                t0 = d0[lo:hi]
                t1 = d1[lo:hi]
                for f in range(hi - lo):
                    t0[f] = s0[f] + e * (s1[f] - s0[f])
                for f in range(hi - lo):
                    t1[f] = s1[f] - e * (s1[f] - s0[f])
                for f in range(0, klo * nP):
                    d0[f] = pa0
                    d1[f] = pa1
                for f in range(khi * nP, M):
                    d0[f] = pa0
                    d1[f] = pa1
                if dj != 0:
                    j0 = max(0, dj)
                    j1 = min(nP, nP + dj)
                    for k in range(klo, khi):
                        for j in range(0, j0):
                            d0[k * nP + j] = pa0
                            d1[k * nP + j] = pa1
                        for j in range(j1, nP):
                            d0[k * nP + j] = pa0
                            d1[k * nP + j] = pa1
            for f in range(M):
                A0[f] += d0[f]
            for f in range(M):
                A1[f] += d1[f]
        g = (i - rot) % nT
        nbad = _update_factors(ll0, ll1, g, A0, A1, S0, S1, keep, share, N, nP, mant)
        bad[i] = nbad
        for v in range(V):
            d0 = dst[i, v, 0]
            for f in range(M):
                d0[f] = max(d0[f] * S0[f] + A0[f], fl)
            d1 = dst[i, v, 1]
            for f in range(M):
                d1[f] = max(d1[f] * S1[f] + A1[f], fl)
    return bad.sum()


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _ratio_and_exp(ll0, ll1, g, N, nP, d, x, mant):
    """For grid row g of the observations (N, nT, nP): the log-likelihood ratio
    log P(Z|O=1) − log P(Z|O=0) into ``d`` and exp(−|d|) into ``x`` (both N·nP). A
    non-finite ratio counts as no evidence (0); returns how many there were."""
    nbad = 0
    for k in range(N):
        r0 = ll0[k, g]
        r1 = ll1[k, g]
        dk = d[k * nP:(k + 1) * nP]
        for j in range(nP):
            v = r1[j] - r0[j]
            ok = abs(v) < _INF            # False for NaN and ±inf, in either term
            nbad += 0 if ok else 1
            dk[j] = v if ok else np.float32(0.0)
    for f in range(N * nP):
        x[f] = -abs(d[f])
    exp_neg_run(x, mant)
    return nbad


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _update_factors(ll0, ll1, g, A0, A1, S0, S1, keep, share, N, nP, mant):
    """The update's factors for grid row g, from the predicted sums A0, A1 (N·nP) over v and
    the observations: S0, S1 (the share kept) and A0, A1 (the share mixed over the motions)
    overwritten so that p ← max(p·S + A, floor). Three branch-free runs that LLVM vectorises
    (a scalar exp and a branch per cell kept the loop scalar): the log-likelihood ratio d in
    S1, exp(−|d|) in S0, then the factors from both. Non-finite observations count as no
    evidence; returns how many there were."""
    M = N * nP
    nbad = _ratio_and_exp(ll0, ll1, g, N, nP, S1, S0, mant)
    for f in range(M):
        x = S0[f]
        pos = S1[f] > 0
        l0 = x if pos else np.float32(1.0)
        l1 = np.float32(1.0) if pos else x
        x0 = l0 * A0[f]
        x1 = l1 * A1[f]
        inv = np.float32(1.0) / (x0 + x1)
        S0[f] = keep * l0 * inv
        S1[f] = keep * l1 * inv
        A0[f] = share * x0 * inv
        A1[f] = share * x1 * inv
    return nbad


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _bof_row(i, g, prev, save, tmp, nxt, okp, okn, out, A0, A1, S0, S1, ll0, ll1, mot, e, pa0,
             pa1, keep, share, fl, N, nP, stats, ent, occ, mant):
    """Row i of the in-place step, written over ``out`` (= row i, (V, 2, N·nP)); ``g`` the
    grid row it holds (the observations' and the statistics' index).

    Motion slice v of the new row only depends on slice v of the old rows i − di: for
    di = −1 it reads ``nxt`` (old row i + 1, not yet overwritten); for di = 0 its own old
    slice, copied to ``tmp`` (2, N·nP) first; for di = +1 the old row i − 1 kept in ``prev``,
    and it saves its own old slice into ``save`` for row i + 1. So only 2/3 of a row is copied,
    in cache. With ``stats`` ≥ 1 the last pass also sums, per cell of the new row, P(O = 1)
    into ``occ``, and with ``stats`` = 2 the joint entropy −Σ p ln p into ``ent`` (both
    (N, nT, nP), row g), while
    the values are in cache (``S0``, ``S1`` are reused as accumulators; ``mant`` scratch)."""
    V = out.shape[0]
    M = N * nP
    for f in range(M):
        A0[f] = 0.0
        A1[f] = 0.0
    for v in range(V):
        dk = mot[v, 0]
        di = mot[v, 1]
        dj = mot[v, 2]
        if di == 1:
            save[v] = out[v]            # old row i, slice v: the antecedent of row i + 1
            src = prev[v]
            rowok = okp
        elif di == 0:
            tmp[:] = out[v]
            src = tmp
            rowok = True
        else:
            src = nxt[v]
            rowok = okn
        d0 = out[v, 0]
        d1 = out[v, 1]
        klo = max(0, dk)
        khi = min(N, N + dk)
        if not rowok or khi <= klo:
            for f in range(M):
                d0[f] = pa0
            for f in range(M):
                d1[f] = pa1
        else:
            off = dk * nP + dj
            lo = max(klo * nP, off)
            hi = min(khi * nP, M + off)
            s0 = src[0, lo - off:hi - off]
            s1 = src[1, lo - off:hi - off]
            t0 = d0[lo:hi]
            t1 = d1[lo:hi]
            for f in range(hi - lo):
                t0[f] = s0[f] + e * (s1[f] - s0[f])
            for f in range(hi - lo):
                t1[f] = s1[f] - e * (s1[f] - s0[f])
            for f in range(0, lo):
                d0[f] = pa0
                d1[f] = pa1
            for f in range(hi, M):
                d0[f] = pa0
                d1[f] = pa1
            if dj != 0:
                j0 = max(0, dj)
                j1 = min(nP, nP + dj)
                for k in range(klo, khi):
                    for j in range(0, j0):
                        d0[k * nP + j] = pa0
                        d1[k * nP + j] = pa1
                    for j in range(j1, nP):
                        d0[k * nP + j] = pa0
                        d1[k * nP + j] = pa1
        for f in range(M):
            A0[f] += d0[f]
        for f in range(M):
            A1[f] += d1[f]
    nbad = _update_factors(ll0, ll1, g, A0, A1, S0, S1, keep, share, N, nP, mant)
    for v in range(V):
        d0 = out[v, 0]
        for f in range(M):
            d0[f] = max(d0[f] * S0[f] + A0[f], fl)
        d1 = out[v, 1]
        for f in range(M):
            d1[f] = max(d1[f] * S1[f] + A1[f], fl)
    if stats > 0:
        # S0, S1 are free now: entropy and occupancy accumulators over the row's cells
        _row_stats(out, g, N, nP, stats, S1, S0, occ, ent, mant)
    return nbad


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _row_stats(out, g, N, nP, stats, acc1, acc0, occ, ent, mant):
    """The statistics of row ``g`` just updated in ``out`` (V, 2, N·nP): P(O = 1) into
    ``occ[:, g]`` (through ``acc1``, which keeps it), and when ``stats`` > 1 the joint
    entropy into ``ent[:, g]`` (through ``acc0``); ``acc1``, ``acc0`` (N·nP) are scratch."""
    V = out.shape[0]
    M = N * nP
    for f in range(M):
        acc1[f] = 0.0
    for v in range(V):
        d1 = out[v, 1]
        for f in range(M):
            acc1[f] += d1[f]
    for k in range(N):
        for j in range(nP):
            occ[k, g, j] = acc1[k * nP + j]
    if stats > 1:
        for f in range(M):
            acc0[f] = 0.0
        for v in range(V):
            neg_plogp_add(out[v, 0], acc0, mant)
            neg_plogp_add(out[v, 1], acc0, mant)
        for k in range(N):
            for j in range(nP):
                ent[k, g, j] = acc0[k * nP + j]


@njit(error_model="numpy", inline="always", nogil=True)
def frontier_cell(occ, g, j, n, threshold):
    """The frontier cell of line of sight (g, j) of ``occ`` (n, nT, nP): the one just before
    the first cell with P(O = 1) > ``threshold``; n − 1 when there is none (the edge of what
    was explored); −1 when the first cell already is (no frontier)."""
    for k in range(n):
        if occ[k, g, j] > threshold:
            return k - 1
    return n - 1


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _run_entropy(row, k0, k1, nP, out, mant):
    """out[k0·nP : k1·nP] = the joint entropy of the cells (k0 … k1 − 1, ·) of ``row``
    (V, 2, N·nP), summed over v then o like :func:`impep.bvm.explore_kernels.
    entropy_and_occupancy`; consecutive distances are one contiguous run per plane."""
    acc = out[k0 * nP:k1 * nP]
    acc[:] = 0.0
    for v in range(row.shape[0]):
        neg_plogp_add(row[v, 0, k0 * nP:k1 * nP], acc, mant)
        neg_plogp_add(row[v, 1, k0 * nP:k1 * nP], acc, mant)


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _needed_runs(row, need, have, N, nP, out, mant):
    """The entropy runs of the distances flagged in ``need`` and not yet in ``have``, each
    span of consecutive ones in one go; ``have`` updated. Returns how many were summed."""
    k = 0
    done = 0
    while k < N:
        if need[k] and not have[k]:
            k1 = k + 1
            while k1 < N and need[k1] and not have[k1]:
                k1 += 1
            _run_entropy(row, k, k1, nP, out, mant)
            for q in range(k, k1):
                have[q] = True
            done += k1 - k
            k = k1
        else:
            k += 1
    return done


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _frontier_row(g, row, prow, dt_mode, S1, thr, N, nP, E, Ep, have, havep, mant, frontier,
                  grad, free, part):
    """The exploration's terms for grid row g, from its new values ``row`` (V, 2, N·nP) and
    their P(O = 1) ``S1`` (N·nP), while they are in cache: per line of sight j the frontier
    cell f (the one before the first cell with P(O = 1) > ``thr``; N − 1 when none; −1 when
    the first one is), 1 − P(O = 1) there, and ‖∇H‖ there from backward differences along
    ρ, θ, φ (as :func:`impep.bvm.explore_kernels.frontier_utility`). Entropies are summed for
    the distance runs the differences read only, into ``E`` (N·nP; ``have`` flags them).
    The θ difference reads the previous row ``prow`` (``dt_mode`` 1; its runs already in
    ``Ep``/``havep`` are reused), is 0 at a non-wrapping edge (``dt_mode`` 0), or is left to
    :func:`bof_step_inplace`'s fix-up when the previous row belongs to another thread
    (``dt_mode`` 2: ``part`` (2, nT, nP) keeps ρ²+φ² and H for it)."""
    need = np.zeros(N, np.bool_)
    for k in range(N):
        have[k] = False
    occ = S1.reshape(N, 1, nP)
    for j in range(nP):
        f = frontier_cell(occ, 0, j, N, thr)
        if f < 0:
            frontier[g, j] = -1
            free[g, j] = 0.0
            grad[g, j] = 0.0
            continue
        frontier[g, j] = f
        free[g, j] = 1.0 - S1[f * nP + j]
        need[f] = True
        if f > 0:
            need[f - 1] = True
    runs = _needed_runs(row, need, have, N, nP, E, mant)
    if dt_mode == 1:                 # the previous row's runs at this row's frontier distances
        for k in range(N):
            need[k] = False
        for j in range(nP):
            if frontier[g, j] >= 0:
                need[frontier[g, j]] = True
        runs += _needed_runs(prow, need, havep, N, nP, Ep, mant)
    for j in range(nP):
        f = frontier[g, j]
        if f < 0:
            continue
        h = E[f * nP + j]
        dr = h - E[(f - 1) * nP + j] if f > 0 else np.float32(0.0)
        dp = h - E[f * nP + j - 1] if j > 0 else np.float32(0.0)
        q = dr * dr + dp * dp
        if dt_mode == 1:
            dt = h - Ep[f * nP + j]
            grad[g, j] = math.sqrt(q + dt * dt)
        elif dt_mode == 0:
            grad[g, j] = math.sqrt(q)
        else:
            part[0, g, j] = q
            part[1, g, j] = h
    return runs


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _touch(row):
    """The sum of one float per 64-byte cache line of the contiguous float32 ``row``: one
    sequential sweep that brings the next state row from memory into cache at the full
    streaming rate, before the step reads it as 54 separate motion slices (each a short run
    the hardware prefetcher starts over on; ``benchmarks/bench_bvm.py`` times the step)."""
    t = np.float32(0.0)
    for f in range(0, row.size, 16):
        t += row[f]
    return t


# --------------------------------------------------------------------------------------------
# The memory model: free space and static occupancy stay in their cell, only moving occupancy
# is carried by its motion (after Rummelhard, Nègre and Laugier, "Conditional Monte Carlo
# Dense Occupancy Tracker", ITSC 2015). Slot (0, rest) holds P(free), (1, rest) P(static),
# (1, v ≠ rest) P(moving with v); the slots (0, v ≠ rest) hold the floor. The equations are
# in :mod:`impep.bvm.filter`.

@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _memory_factors(ll0, ll1, g, F, S, IN, OUT, K, Q, e, prior1, pr, mix, N, nP, mant):
    """The memory model's update for grid row g, from the row's old free and static masses
    ``F``, ``S`` (overwritten with the new ones), the moving mass arriving ``IN`` and leaving
    ``OUT`` (all N·nP): ``K``, ``Q`` get the factors of the moving slots, new = old·K + π_v·Q.
    New occupancy draws its motion from π where there is evidence, and is static where there
    is none (nothing was seen moving there). Non-finite observations count as no evidence;
    returns how many there were."""
    M = N * nP
    nbad = _ratio_and_exp(ll0, ll1, g, N, nP, K, Q, mant)
    one = np.float32(1.0)
    ke = one - e
    kp = one - prior1
    kr = one - pr
    km = one - mix
    zero = np.float32(0.0)
    # new occupancy where the sensors see the cell is all moving, drawn from π over the
    # moving motions (π_v / (1 − π_rest)); none when rest is the only motion
    mv = one if kr > zero else zero
    kri = one / kr if kr > zero else zero
    for f in range(M):
        x = Q[f]
        pos = K[f] > 0
        ob = one if K[f] != 0 else zero         # evidence here: new occupancy may move
        l0 = x if pos else one
        l1 = one if pos else x
        fr = F[f]
        st = S[f]
        inn = IN[f]
        ou = OUT[f]
        born = e * fr + prior1 * ou            # new occupancy here, before its motion is drawn
        a0 = ke * fr + e * (st + inn) + kp * ou
        bm = mv * born * ob                    # of which moving: all, where seen
        dyn = ke * inn + bm
        ast = ke * st + born - bm
        inv = one / (l0 * a0 + l1 * (ast + dyn))
        F[f] = l0 * a0 * inv
        S[f] = l1 * (ast + mix * pr * dyn) * inv
        K[f] = km * ke * l1 * inv
        Q[f] = l1 * (km * kri * bm + mix * dyn) * inv
    return nbad


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _shift_run(src, d, dk, dj, rowok, pv, N, nP):
    """d (N·nP) = the run ``src`` (N·nP) moved by dk distance and dj elevation cells, ``pv``
    where the antecedent lies outside the grid (or the whole run when ``rowok`` is False)."""
    M = N * nP
    klo = max(0, dk)
    khi = min(N, N + dk)
    if not rowok or khi <= klo:
        for f in range(M):
            d[f] = pv
        return
    off = dk * nP + dj
    lo = max(klo * nP, off)
    hi = min(khi * nP, M + off)
    s = src[lo - off:hi - off]
    t = d[lo:hi]
    for f in range(hi - lo):
        t[f] = s[f]
    for f in range(0, lo):
        d[f] = pv
    for f in range(hi, M):
        d[f] = pv
    if dj != 0:
        j0 = max(0, dj)
        j1 = min(nP, nP + dj)
        for k in range(klo, khi):
            for j in range(0, j0):
                d[k * nP + j] = pv
            for j in range(j1, nP):
                d[k * nP + j] = pv


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _memory_finish(out, rest, pim, K, Q, fl, M):
    """The moving slots from their predictions and the factors; the free slots v ≠ rest to
    the floor; the rest slots floored."""
    V = out.shape[0]
    for v in range(V):
        d0 = out[v, 0]
        d1 = out[v, 1]
        if v == rest:
            for f in range(M):
                d0[f] = max(d0[f], fl)
            for f in range(M):
                d1[f] = max(d1[f], fl)
            continue
        p = pim[v]
        for f in range(M):
            d1[f] = max(d1[f] * K[f] + p * Q[f], fl)
        for f in range(M):
            d0[f] = fl


@njit(error_model="numpy", fastmath=_FAST, inline="always", nogil=True)
def _bof_row_memory(g, prev, save, tmp, nxt, okp, okn, out, IN, OUT, K, Q, ll0, ll1, mot, e,
                    pri1, pim, rest, prior1, mix, fl, N, nP, stats, ent, occ, mant):
    """Row i of the in-place step in the memory model, written over ``out`` (row i,
    (V, 2, N·nP)); ``prev``, ``save``, ``tmp``, ``nxt`` as in :func:`_bof_row` (only the
    moving slots travel, so only their occupied halves are saved). ``pri1`` (V): the prior
    moving mass P(O = 1)·π_v entering from outside the grid; ``pim`` (V): π_v. Leaves
    P(O = 1) of the row in ``Q`` when ``stats`` ≥ 1 (the caller's S1)."""
    V = out.shape[0]
    M = N * nP
    for f in range(M):
        IN[f] = 0.0
        OUT[f] = 0.0
    for v in range(V):
        if v == rest:
            continue
        dk = mot[v, 0]
        di = mot[v, 1]
        dj = mot[v, 2]
        old = out[v, 1]
        for f in range(M):
            OUT[f] += old[f]
        if di == 1:
            save[v, 1] = old            # old row i, slice v: the antecedent of row i + 1
            src = prev[v, 1]
            rowok = okp
        elif di == 0:
            tmp[1] = old
            src = tmp[1]
            rowok = True
        else:
            src = nxt[v, 1]
            rowok = okn
        d1 = out[v, 1]
        _shift_run(src, d1, dk, dj, rowok, pri1[v], N, nP)
        for f in range(M):
            IN[f] += d1[f]
    nbad = _memory_factors(ll0, ll1, g, out[rest, 0], out[rest, 1], IN, OUT, K, Q, e, prior1,
                           pim[rest], mix, N, nP, mant)
    _memory_finish(out, rest, pim, K, Q, fl, M)
    if stats > 0:
        _row_stats(out, g, N, nP, stats, Q, K, occ, ent, mant)
    return nbad


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def bof_step_memory(src4, dst4, ll0, ll1, mot, eps, mix, prior1, wrap, floor, rot, pri1, pim,
                    rest):
    """The memory model's step, ``src4`` → ``dst4`` (double-buffered: any motion set; the
    reference of :func:`bof_step_inplace` with ``memory``). Returns the number of non-finite
    log-likelihoods met (treated as no evidence)."""
    nT, V, _, N, nP = src4.shape
    M = N * nP
    src = src4.reshape(nT, V, 2, M)
    dst = dst4.reshape(nT, V, 2, M)
    e = np.float32(eps)
    fl = np.float32(floor)
    bad = np.zeros(nT, np.int64)
    for i in prange(nT):
        IN = np.zeros(M, np.float32)
        OUT = np.zeros(M, np.float32)
        K = np.empty(M, np.float32)
        Q = np.empty(M, np.float32)
        mant = np.empty(M, np.int32)
        out = dst[i]
        for v in range(V):
            if v == rest:
                out[v, 0] = src[i, v, 0]
                out[v, 1] = src[i, v, 1]
                continue
            ii = np.int64(i)
            ai = ii - mot[v, 1]
            rowok = True
            if ai < 0 or ai >= nT:
                if wrap:
                    ai = ai % nT
                else:
                    rowok = False
                    ai = ii
            own = src[i, v, 1]
            for f in range(M):
                OUT[f] += own[f]
            d1 = out[v, 1]
            _shift_run(src[ai, v, 1], d1, mot[v, 0], mot[v, 2], rowok, pri1[v], N, nP)
            for f in range(M):
                IN[f] += d1[f]
        g = (i - rot) % nT
        bad[i] = _memory_factors(ll0, ll1, g, out[rest, 0], out[rest, 1], IN, OUT, K, Q, e,
                                 np.float32(prior1), pim[rest], np.float32(mix), N, nP, mant)
        _memory_finish(out, rest, pim, K, Q, fl, M)
    return bad.sum()


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def bof_step_inplace(buf4, edge6, ll0, ll1, mot, eps, mix, prior1, wrap, floor, rot, stats, ent,
                     occ, thr, frontier, grad, free, part, memory, pri1, pim, rest):
    """The step of :func:`bof_step` done in place (motions with |di| <= 1 only); with
    ``stats`` = 1 it also writes each cell's P(O = 1) into ``occ``, with ``stats`` = 2 its
    joint entropy (nats) into ``ent`` too ((N, nT, nP), grid order; see :func:`_bof_row`);
    with ``stats`` = 3 P(O = 1) and the exploration's frontier terms for the threshold
    ``thr`` into ``frontier``, ``grad``, ``free`` ((nT, nP), grid order; ``part`` (2, nT, nP)
    scratch; see :func:`_frontier_row`), the entropy summed only where those read it.
    Returns (non-finite observations, and NaN state values should there ever be any (the
    read-ahead sums them), distance runs summed for the frontier terms).

    ``memory`` True: the memory model (:func:`_bof_row_memory`; ``pri1`` (V) the prior moving
    mass entering from outside the grid, ``pim`` (V) the motion prior π, ``rest`` the index
    of the motion (0, 0, 0)); False: the uniform model of :func:`bof_step` (``pri1``, ``pim``,
    ``rest`` unused), the kernel the memory model is benchmarked against.

    The rows are split into ``edge6.shape[0]`` chunks, one per thread; each thread keeps the
    old slices it still needs in a small scratch (in cache, see :func:`_bof_row`), and the old
    rows just outside its chunk (which the neighbouring thread overwrites) are saved in
    ``edge6`` (chunks, 2, V, 2, N, nP) first. So the state crosses the memory bus once in and
    once out, with no second state buffer to fill (no write-allocate traffic).
    """
    nT, V, _, N, nP = buf4.shape
    M = N * nP
    buf = buf4.reshape(nT, V, 2, M)
    nch = edge6.shape[0]
    edge = edge6.reshape(nch, 2, V, 2, M)
    p1v = prior1 / V
    p0v = (1.0 - prior1) / V
    e = np.float32(eps)
    pa0 = np.float32(p0v + eps * (p1v - p0v))
    pa1 = np.float32(p1v - eps * (p1v - p0v))
    keep = np.float32(1.0 - mix)
    share = np.float32(mix / V)
    fl = np.float32(floor)
    p1f = np.float32(prior1)
    mixf = np.float32(mix)
    for c in prange(nch):
        a = c * nT // nch
        b = (c + 1) * nT // nch
        edge[c, 0] = buf[(a - 1) % nT]
        edge[c, 1] = buf[b % nT]
    bad = 0                 # reductions: an array here would be a parallel region of its own
    runs = 0                # distance runs whose entropy the frontier terms summed
    for c in prange(nch):
        a = c * nT // nch
        b = (c + 1) * nT // nch
        scratch = np.empty((2, V, 2, M), np.float32)
        tmp = np.empty((2, M), np.float32)
        A0 = np.empty(M, np.float32)
        A1 = np.empty(M, np.float32)
        S0 = np.empty(M, np.float32)
        S1 = np.empty(M, np.float32)
        mant = np.empty(M, np.int32)
        E = np.empty((2, M), np.float32)          # entropy runs: this row, the previous one
        have = np.zeros((2, N), np.bool_)
        nbad = 0
        for i in range(a, b):
            slot = (i - a) % 2
            save = scratch[slot]
            prev = edge[c, 0] if i == a else scratch[1 - slot]
            nxt = edge[c, 1] if i == b - 1 else buf[i + 1]
            okp = wrap or i > 0
            okn = wrap or i < nT - 1
            g = (i - rot) % nT
            if i + 1 < b:
                # the sum is used (a NaN state value would count) so the reads are kept
                t = _touch(buf[i + 1].reshape(V * 2 * M))
                nbad += 1 if t != t else 0
            st = 1 if stats == 3 else stats
            if memory:
                nbad += _bof_row_memory(g, prev, save, tmp, nxt, okp, okn, buf[i], A0, A1, S0,
                                        S1, ll0, ll1, mot, e, pri1, pim, rest, p1f, mixf, fl,
                                        N, nP, st, ent, occ, mant)
            else:
                nbad += _bof_row(i, g, prev, save, tmp, nxt, okp, okn, buf[i], A0, A1,
                                 S0, S1, ll0, ll1, mot, e, pa0, pa1, keep, share, fl, N, nP,
                                 st, ent, occ, mant)
            if stats == 3:
                # the previous row's new values are in cache if this thread made them
                dt_mode = 0 if not okp else (1 if i > a else 2)
                if i == a:
                    have[1 - slot, :] = False
                runs += _frontier_row(g, buf[i], buf[(i - 1) % nT], dt_mode, S1, thr, N, nP,
                                      E[slot], E[1 - slot], have[slot], have[1 - slot], mant,
                                      frontier, grad, free, part)
        bad += nbad
    if stats == 3:
        _frontier_chunk_starts(buf, nch, wrap, rot, frontier, grad, part)
    return bad, runs


@njit(error_model="numpy", fastmath=_FAST, cache=True, nogil=True)
def _frontier_chunk_starts(buf, nch, wrap, rot, frontier, grad, part):
    """The θ differences of each chunk's first row, whose previous row another thread made
    (all rows are new now). Serial, and a function of its own: inside the parallel kernel
    numba would turn each array expression here into a parallel region of its own."""
    nT, V, _, M = buf.shape
    nP = frontier.shape[1]
    N = M // nP
    E = np.empty(M, np.float32)
    mant = np.empty(M, np.int32)
    need = np.zeros(N, np.bool_)
    done = np.zeros(N, np.bool_)
    for c in range(nch):
        a = c * nT // nch
        if not (wrap or a > 0):
            continue
        g = (a - rot) % nT
        need[:] = False
        done[:] = False
        for j in range(nP):
            if frontier[g, j] >= 0:
                need[frontier[g, j]] = True
        _needed_runs(buf[(a - 1) % nT], need, done, N, nP, E, mant)
        for j in range(nP):
            f = frontier[g, j]
            if f < 0:
                continue
            dt = part[1, g, j] - E[f * nP + j]
            grad[g, j] = math.sqrt(part[0, g, j] + dt * dt)


@njit(error_model="numpy", parallel=True, cache=True, nogil=True)
def shift_state(src, dst, si, sj, pv, wrap):
    """``dst`` = ``src`` moved by (si, sj) whole cells in (θ, φ); cells coming from outside
    the grid get the prior ``pv`` (2, V) (P(o, v) of a cell with no history)."""
    nT, V, _, N, nP = src.shape
    for i in prange(nT):
        ai = i - si
        ok = True
        if wrap:
            ai = ai % nT
        elif ai < 0 or ai >= nT:
            ok = False
        for v in range(V):
            for o in range(2):
                p = pv[o, v]
                for k in range(N):
                    d = dst[i, v, o, k]
                    if ok:
                        s = src[ai, v, o, k]
                        for j in range(nP):
                            aj = j - sj
                            d[j] = s[aj] if (aj >= 0 and aj < nP) else p
                    else:
                        for j in range(nP):
                            d[j] = p


@njit(error_model="numpy", parallel=True, cache=True, nogil=True)
def fill_prior(dst, pv):
    """Every cell to the prior joint ``pv`` (2, V)."""
    nT, V, _, N, nP = dst.shape
    for i in prange(nT):
        for v in range(V):
            for k in range(N):
                for j in range(nP):
                    dst[i, v, 0, k, j] = pv[0, v]
                    dst[i, v, 1, k, j] = pv[1, v]


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def occupancy(src, out, rot):
    """``out`` (N, nT, nP) = Σ_v P(O = 1, v), in grid order (buffer rows rotated by ``rot``)."""
    nT, V, _, N, nP = src.shape
    for i in prange(nT):
        g = (i - rot) % nT
        for k in range(N):
            for j in range(nP):
                out[k, g, j] = 0.0
            for v in range(V):
                s = src[i, v, 1, k]
                for j in range(nP):
                    out[k, g, j] += s[j]


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def motion_marginal(src, out, occupied_only, rot):
    """``out`` (N, nT, nP, V) = Σ_o P(o, v), or P(v | O = 1) when ``occupied_only``, in grid
    order (buffer rows rotated by ``rot``)."""
    nT, V, _, N, nP = src.shape
    for i in prange(nT):
        g = (i - rot) % nT
        for k in range(N):
            for j in range(nP):
                tot = 0.0
                for v in range(V):
                    x = src[i, v, 1, k, j]
                    if not occupied_only:
                        x += src[i, v, 0, k, j]
                    out[k, g, j, v] = x
                    tot += x
                for v in range(V):
                    out[k, g, j, v] /= tot
