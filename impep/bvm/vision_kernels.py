"""Numba kernels of the vision sensor model (imported lazily, like every kernel of the map).

The equations are documented in :mod:`impep.bvm.vision_model`. ``cache=True``, parallel over
pixel chunks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


# fast-math without "no NaN / no inf" (the kernels test for non-finite inputs)
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
_INF = np.float32(np.inf)


@njit(error_model="numpy", inline="always", fastmath=_FAST)
def _table(tab, lo, inv_h, x, below, slope_above):
    """Linear interpolation in a tabulated function on [lo, −lo]; constant ``below`` under
    the table, and past it either 1 (Φ) or x itself (ψ) as ``slope_above`` says."""
    t = (x - lo) * inv_h
    if t <= 0.0:
        return below
    n = tab.size - 1
    if t >= n:
        return x if slope_above else 1.0
    m = int(t)
    f = t - m
    return tab[m] + f * (tab[m + 1] - tab[m])


@njit(error_model="numpy", inline="always", fastmath=_FAST)
def _clamped(tab, lo, inv_h, x):
    """Branch-free linear interpolation in ``tab`` sampled on [lo, −lo], held at its ends."""
    t = min(max((x - lo) * inv_h, 0.0), tab.size - 1.000001)
    m = int(t)
    f = t - m
    return tab[m] + f * (tab[m + 1] - tab[m])


@njit(error_model="numpy", parallel=True, fastmath=_FAST, cache=True, nogil=True)
def vision_accumulate(theta, phi, rho, sigma, conf, acc, wsum, used,
                      n, rho_min, log_b, theta_min, dtheta, n_theta, phi_min, dphi, n_phi,
                      wrap, u, eta, far_free, max_range, sigma_min,
                      phi_tab, psi_tab, tab_lo, tab_inv_h):
    """Per pixel: the ray likelihoods P(Z | O_c = 0/1) (c = 1..N), confidence-weighted,
    summed into the pixel's (θ, φ) column.

    With P_j = e0 + δ_j (e0 = η/(N+1) the outlier floor, δ_j = (1 − η) G_j non-zero only in
    the window of cells within 8.5 σ of the reading), the occlusion sums reduce to

        L1_c − e0 = Σ_{j<c} u v^{j−1} δ_j + v^{c−1} δ_c
        L0_c − e0 = Σ_{j<c} u v^{j−1} δ_j + Σ_{c<j≤N} u v^{j−2} δ_j + v^{N−1} δ_{N+1}

    (v = 1 − u): constant before the window and constant after it. So each pixel adds w·(L − e0)
    to a difference array over the column's cells in O(window) work; :func:`vision_finish`
    integrates it and adds e0 Σw back.

    theta, phi, rho, sigma, conf: flat (P,) arrays; acc: (chunks, nT·nP, 2, N + 1) float64 and
    wsum: (chunks, nT·nP) float64, zeroed by the caller; used: (chunks,) pixel counts.
    """
    P = theta.size
    nch = acc.shape[0]
    two_pi = 2.0 * math.pi
    reach = -tab_lo                                # |x| beyond which Φ is 0 or 1
    log_rmin = math.log(rho_min)
    inv_log_b = 1.0 / log_b
    keep = 1.0 - eta
    v1 = 1.0 - u
    vp = np.empty(n + 2)                           # vp[c] = v^(c − 1), c = 0..N+1
    vp[0] = 1.0 / v1
    for c in range(1, n + 2):
        vp[c] = vp[c - 1] * v1
    stride = 2 * (n + 1)
    af = acc.reshape(nch, acc.shape[1] * stride)
    for ch in prange(nch):
        start = ch * P // nch
        stop = (ch + 1) * P // nch
        F = np.empty(n + 2)
        dl = np.zeros(n + 2)
        fs = np.empty(n + 2)
        cnt = 0
        for p in range(start, stop):
            th = theta[p]
            ph = phi[p]
            r = rho[p]
            s = sigma[p]
            w = conf[p]
            if not (math.isfinite(th) and math.isfinite(ph) and math.isfinite(r)
                    and math.isfinite(s) and math.isfinite(w)):
                continue
            if w <= 0.0 or s <= 0.0 or r <= 0.0 or r > max_range:
                continue
            if w > 1.0:
                w = 1.0
            # column (far-corner indexing: cell i is ]θmin + iΔθ, θmin + (i+1)Δθ])
            t = th - theta_min
            if wrap:
                if t <= 0.0:
                    t += two_pi
                elif t > two_pi:
                    t -= two_pi
            ci = int(math.ceil(t / dtheta)) - 1
            cj = int(math.ceil((ph - phi_min) / dphi)) - 1
            if ci < 0 or ci >= n_theta or cj < 0 or cj >= n_phi:
                continue
            z = (math.log(r) - log_rmin) * inv_log_b
            if z <= 0.0:
                continue                           # nearer than ρmin: occludes the whole ray
            nd = z > n
            if nd and not far_free:
                continue
            sz = s / (r * log_b)
            if sz < sigma_min:
                sz = sigma_min
            isz = 1.0 / sz
            # window [ja, jb] (1-based, within 1..N+1) where the Gaussian part δ_j is non-zero
            if nd:
                ja = max(1, int(math.floor(n - reach * sz)))
                jb = n + 1
                for j in range(ja, jb + 1):
                    hi = _table(psi_tab, tab_lo, tab_inv_h, (j - n) * isz, 0.0, True)
                    lo = _table(psi_tab, tab_lo, tab_inv_h, (j - 1 - n) * isz, 0.0, True)
                    dl[j] = keep * sz * (hi - lo)
            elif reach * sz < 1.0:
                # common case, a sharp reading: only the two boundaries around z are inside
                # the table's reach (F = 0 below them, 1 above)
                m0 = int(z)                                    # z ∈ [m0, m0 + 1[
                f0 = _clamped(phi_tab, tab_lo, tab_inv_h, (m0 - z) * isz)
                f1 = _clamped(phi_tab, tab_lo, tab_inv_h, (m0 + 1 - z) * isz)
                ja = max(1, m0)
                jb = min(n + 1, m0 + 2)
                if m0 >= 1:
                    dl[m0] = keep * f0
                dl[m0 + 1] = keep * (f1 - f0)
                if m0 + 2 <= n + 1:
                    dl[m0 + 2] = keep * (1.0 - f1)
            else:
                m_lo = int(math.floor(z - reach * sz)) + 1     # F[m] = 0 below m_lo
                m_hi = int(math.ceil(z + reach * sz))          # F[m] = 1 from m_hi on
                ja = max(1, m_lo)
                jb = min(n + 1, max(m_hi, ja))
                for m in range(ja - 1, jb + 1):
                    if m < m_lo:
                        F[m] = 0.0
                    elif m >= m_hi:
                        F[m] = 1.0
                    else:
                        F[m] = _table(phi_tab, tab_lo, tab_inv_h, (m - z) * isz, 0.0, False)
                for j in range(ja, jb + 1):
                    dl[j] = keep * (F[j] - F[j - 1])
            tail = vp[n] * dl[n + 1] if jb == n + 1 else 0.0     # v^(N−1) δ_{N+1}
            top = min(jb, n)
            run = tail
            for c in range(top, ja - 1, -1):
                fs[c] = run
                run += u * vp[c - 1] * dl[c]
            f_all = run
            # difference array of the piecewise ray: constant, window, constant
            col = ci * n_phi + cj
            b0 = col * stride
            b1 = b0 + n + 1
            if ja > 1:
                p0 = w * f_all                     # L0 − e0 before the window (L1 − e0 = 0)
                af[ch, b0] += p0
            else:
                p0 = 0.0
            p1 = 0.0
            E = 0.0
            for c in range(ja, top + 1):
                x1 = w * (E + vp[c] * dl[c])
                x0 = w * (E + fs[c])
                af[ch, b1 + c - 1] += x1 - p1
                af[ch, b0 + c - 1] += x0 - p0
                p1 = x1
                p0 = x0
                E += u * vp[c] * dl[c]
            if top < n:                            # after the window
                af[ch, b1 + top] += w * E - p1
                af[ch, b0 + top] += w * (E + tail) - p0
            wsum[ch, col] += w
            cnt += 1
        used[ch] = cnt


@njit(error_model="numpy", parallel=True, cache=True, nogil=True)
def vision_finish(acc, wsum, out0, out1, e0, pixels_per_reading, readings_per_frame):
    """Columns → log-likelihoods: ll_o = κ log(Σ w L_o / Σ w), κ = min(Σ w / m, r);
    0 where no pixel fell. acc holds difference arrays of w·(L − e0); out0, out1: (N, nT, nP)
    float32. Leaves acc and wsum zero for the next frame: only the columns a pixel fell in
    (Σ w > 0) were written, and only those are cleared, not the whole arrays."""
    nch = acc.shape[0]
    N, nT, nP = out0.shape
    for i in prange(nT):
        for j in range(nP):
            col = i * nP + j
            W = 0.0
            for ch in range(nch):
                W += wsum[ch, col]
            if W <= 0.0:
                for k in range(N):
                    out0[k, i, j] = 0.0
                    out1[k, i, j] = 0.0
                continue
            kappa = min(W / pixels_per_reading, readings_per_frame)
            base = e0 * W
            s0 = 0.0
            s1 = 0.0
            for k in range(N):
                for ch in range(nch):
                    s0 += acc[ch, col, 0, k]
                    s1 += acc[ch, col, 1, k]
                out0[k, i, j] = kappa * math.log((base + s0) / W)
                out1[k, i, j] = kappa * math.log((base + s1) / W)
            for ch in range(nch):
                wsum[ch, col] = 0.0
                for k in range(acc.shape[3]):
                    acc[ch, col, 0, k] = 0.0
                    acc[ch, col, 1, k] = 0.0
