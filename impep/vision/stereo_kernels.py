"""Numba kernels of the depth pipeline's per-pixel arithmetic (imported lazily by stereo.py).

The window sums (box filters), the Sobel derivative and the warps stay with OpenCV, which does
them fastest; these fuse the element-wise steps between them, which numpy did as one pass
(and one temporary array) per operation: a dozen ``np.where``/``np.exp`` passes over the
matcher's image cost more than all the window sums together (bench_vision). Each kernel
is one pass over (H, W) float32 arrays without fast-math (NaN is data here); those the
coarse-to-fine matcher runs at full resolution, and the reprojection, split their rows over
the threads (prange).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from impep.kernel_math import atan2_pos, exp_neg_run  # noqa: F401  (also K.atan2_pos)


@njit(error_model="numpy", cache=True, nogil=True)
def valid_disparity(raw, lo, hi, out):
    """out = raw / 16 (SGBM's fixed point → px), NaN outside ]lo + 1, hi − 1[ (a best match
    on the edge of the searched range is a surface beyond it). raw (H, W) int16."""
    h, w = raw.shape
    for i in range(h):
        for j in range(w):
            d = np.float32(raw[i, j]) / np.float32(16.0)
            out[i, j] = d if (d >= lo + 1) and (d <= hi - 1) else np.nan


@njit(error_model="numpy", cache=True, nogil=True)
def zero_nan(disparity, out):
    """out = the disparity with 0 where it is NaN (the warps need a number everywhere)."""
    h, w = disparity.shape
    for i in range(h):
        for j in range(w):
            d = disparity[i, j]
            out[i, j] = d if math.isfinite(d) else np.float32(0.0)


@njit(error_model="numpy", cache=True, nogil=True)
def refine_products(lf, rw, gw, disparity, p_gr, p_gg):
    """Inputs of one Gauss-Newton step's window sums: with m = 1 where ``disparity`` is
    finite (0 elsewhere), p_gr = (gw·m)·((lf − rw)·m) and p_gg = (gw·m)²."""
    h, w = lf.shape
    for i in range(h):
        for j in range(w):
            if math.isfinite(disparity[i, j]):
                g = gw[i, j]
                p_gr[i, j] = g * (lf[i, j] - rw[i, j])
                p_gg[i, j] = g * g
            else:
                p_gr[i, j] = 0.0
                p_gg[i, j] = 0.0


@njit(error_model="numpy", cache=True, nogil=True)
def refine_update(d, num, den, out):
    """out = d + clip(−num / den, ±0.5) (0 where den ≤ 1e-3): the step along the line."""
    h, w = d.shape
    for i in range(h):
        for j in range(w):
            dn = den[i, j]
            step = -num[i, j] / dn if dn > 1e-3 else np.float32(0.0)
            out[i, j] = d[i, j] + min(max(step, np.float32(-0.5)), np.float32(0.5))


@njit(error_model="numpy", cache=True, nogil=True)
def masked(d, valid_from, out):
    """out = d where ``valid_from`` is finite, NaN elsewhere."""
    h, w = d.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = d[i, j] if math.isfinite(valid_from[i, j]) else np.nan


@njit(error_model="numpy", cache=True, nogil=True)
def residual_products(lf, rw, q, ll, rr):
    """q = (lf − rw)², ll = lf², rr = rw²: the residual's window sums' inputs."""
    h, w = lf.shape
    for i in range(h):
        for j in range(w):
            a = lf[i, j]
            b = rw[i, j]
            q[i, j] = (a - b) * (a - b)
            ll[i, j] = a * a
            rr[i, j] = b * b


@njit(error_model="numpy", cache=True, nogil=True)
def residual_ratio(num, den_l, den_r, out):
    """out = num / (den_l + den_r + 1e-3)."""
    h, w = num.shape
    for i in range(h):
        for j in range(w):
            out[i, j] = num[i, j] / (den_l[i, j] + den_r[i, j] + np.float32(1e-3))


@njit(error_model="numpy", cache=True, nogil=True)
def confidence_inputs(img, disparity, img2, wv, dd, dd2):
    """img2 = img², wv = 1 where the disparity is finite, dd = the disparity (0 for NaN),
    dd2 = dd²: what the confidence's 5×5 window statistics sum."""
    h, w = img.shape
    for i in range(h):
        for j in range(w):
            x = img[i, j]
            img2[i, j] = x * x
            d = disparity[i, j]
            if math.isfinite(d):
                wv[i, j] = 1.0
                dd[i, j] = d
                dd2[i, j] = d * d
            else:
                wv[i, j] = 0.0
                dd[i, j] = 0.0
                dd2[i, j] = 0.0


@njit(error_model="numpy", cache=True, nogil=True)
def confidence_combine(disparity, lr_error, use_lr, mean, mean_sq, n_w, sum_d, sum_d2,
                       residual, use_residual, lr_sigma, texture_dn, smooth_px, r0, out):
    """λ per pixel from the window statistics (see :func:`impep.vision.stereo.confidence`):
    the left-right, texture, smoothness, coverage and matching-residual factors; 0 where the
    disparity is NaN. ``use_lr`` False: no left-right residual (the factor is 1).

    Branch-free in two vectorised passes: the rational factors and the sum of the two
    exponents, then one exp per pixel (:func:`impep.kernel_math.exp_neg_run`, 2.3e-7
    relative; a library exp a pixel kept the loop scalar: 1.0 ms at 320 × 240)."""
    h, w = disparity.shape
    zero = np.float32(0.0)
    t2 = np.float32(texture_dn * texture_dn)
    inv_s2 = np.float32(1.0 / (smooth_px * smooth_px))
    inv_lr = np.float32(1.0 / lr_sigma)
    inv_r0 = np.float32(1.0 / r0)
    inf = np.float32(np.inf)
    arg = np.empty((h, w), np.float32)
    scale = np.empty(h * w, np.int32)
    for i in range(h):
        for j in range(w):
            ok = abs(disparity[i, j]) < inf                 # False for NaN
            m = mean[i, j]
            var_i = max(mean_sq[i, j] - m * m, zero)
            # the disparity's window moments in float64: d² ~ 10⁴ px² would leave a
            # float32 variance of a few px² with 1e-4 of cancellation error
            n = max(np.float64(n_w[i, j]), 1e-6)
            md = sum_d[i, j] / n
            var_d = max(sum_d2[i, j] / n - md * md, 0.0)
            lam = (var_i / (var_i + t2) / (np.float32(1.0) + np.float32(var_d) * inv_s2)
                   * min(np.float32(n) * np.float32(1.25), np.float32(1.0)))
            a = zero
            if use_lr:
                e = lr_error[i, j] * inv_lr
                a -= np.float32(0.5) * e * e
            if use_residual:
                a -= residual[i, j] * inv_r0
            # an infinite left-right residual (no match in the right map) is λ = 0
            ok2 = ok & (a > -inf)
            out[i, j] = lam if ok2 else zero
            arg[i, j] = a if ok2 else zero
    flat = arg.reshape(h * w)
    exp_neg_run(flat, scale)
    for i in range(h):
        for j in range(w):
            out[i, j] *= arg[i, j]


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def reproject(disparity, confidence, u, v, min_conf, doff, cx, cy, f, baseline, sigma_min,
              sigma_disp, use_sigma_disp, range_ref, theta, phi, rho, sigma, disp_out,
              lam_out):
    """The cyclopean reprojection per pixel (see :func:`impep.vision.stereo.
    depth_from_disparity`): pixel (u[j], v[i]) (full-resolution px) with disparity δ' and
    confidence λ ≥ ``min_conf`` → θ = atan2(−x, f), φ = atan2(−y, √(x² + f²)),
    ρ = (b/δ) √(x² + y² + f²), σρ = σmin/λ, with δ = δ' + doff, x = u − cx − δ/2,
    y = v − cy; NaN (λ 0) where there is no depth or δ ≤ 0. float32 throughout; every
    pixel is computed and the invalid ones then replaced (selects, not branches: the loop
    vectorises)."""
    h, w = disparity.shape
    nan = np.float32(np.nan)
    inf = np.float32(np.inf)
    zero = np.float32(0.0)
    mc, do = np.float32(min_conf), np.float32(doff)
    cx_, cy_ = np.float32(cx), np.float32(cy)
    f_, b_, s_ = np.float32(f), np.float32(baseline), np.float32(sigma_min)
    ff = f_ * f_
    rel_min = s_ / np.float32(range_ref)
    for i in prange(h):
        y = v[i] - cy_
        yy = y * y
        for j in range(w):
            d = disparity[i, j]
            lam = confidence[i, j]
            rel = np.float32(0.0)
            delta = d + do
            ok = (abs(d) < inf) & (lam >= mc) & (delta > zero)     # False for NaN too
            x = u[j] - cx_ - np.float32(0.5) * delta
            hxz = math.sqrt(x * x + ff)
            r = math.sqrt(hxz * hxz + yy) * (b_ / delta)
            if use_sigma_disp:
                rel = max(sigma_disp[i, j] / delta, rel_min)
                lam = rel_min / rel
                ok = ok & (rel < inf)
            th = atan2_pos(-x, f_)
            ph = atan2_pos(-y, hxz)
            theta[i, j] = th if ok else nan
            phi[i, j] = ph if ok else nan
            rho[i, j] = r if ok else nan
            sigma[i, j] = (rel * r if use_sigma_disp else s_ / lam) if ok else nan
            disp_out[i, j] = d if ok else nan
            lam_out[i, j] = lam if ok else zero


# --------------------------------------------------------------------------------------------
# Coarse-to-fine: census transform, banded census costs, winner and sub-pixel fit


@njit(cache=True, nogil=True, parallel=True)
def census5(padded, out):
    """5 × 5 census transform (Zabih & Woodfill 1994): bit k of out[i, j] (uint32) is set
    when the k-th neighbour (row-major, centre skipped) is darker than the centre.
    ``padded`` is the image with 2 px of replicated border on every side, out (H, W). A
    cost on the order of the grey levels, not their values, is unchanged by any monotonic
    change of brightness (gain, exposure, gamma)."""
    h, w = out.shape
    for i in prange(h):
        for j in range(w):
            c = padded[i + 2, j + 2]
            code = np.uint32(0)
            for di in range(5):
                for dj in range(5):
                    if di != 2 or dj != 2:
                        code = (code << np.uint32(1)) | np.uint32(padded[i + di, j + dj] < c)
            out[i, j] = code


@njit(inline="always")
def _popcount32(x):
    x = x - ((x >> np.uint32(1)) & np.uint32(0x55555555))
    x = (x & np.uint32(0x33333333)) + ((x >> np.uint32(2)) & np.uint32(0x33333333))
    x = (x + (x >> np.uint32(4))) & np.uint32(0x0F0F0F0F)
    # numba widens the product: keep its low 32 bits' top byte
    return ((x * np.uint32(0x01010101)) >> np.uint32(24)) & np.uint32(0xFF)


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def band_costs(cl, cr, d0, costs, base):
    """Census Hamming costs in a band around a disparity guess: with D = round(d0[i, j]),
    costs[i, j, k] = popcount(cl[i, j] ^ cr[i, j − D − k + R]) for k = 0..2R (R =
    (costs.shape[2] − 1) / 2); base[i, j] = D (int32). Where d0 is NaN, or the right pixel
    falls outside the image, the cost is that of unrelated patches (12 of 24 bits), so that
    the window sums around such pixels are not pulled either way. Pixel-major (H, W, 2R + 1)
    so that the winner's search reads one run per pixel."""
    h, w, n = costs.shape
    rad = (n - 1) // 2
    far = np.int32(-(1 << 20))
    for i in prange(h):
        for j in range(w):
            d = d0[i, j]
            b = np.int32(math.floor(d + 0.5)) if math.isfinite(d) else far
            base[i, j] = b
            c = cl[i, j]
            for k in range(n):
                jr = j - b - k + rad
                if 0 <= jr < w:
                    costs[i, j, k] = np.float32(_popcount32(c ^ cr[i, jr]))
                else:
                    costs[i, j, k] = np.float32(12.0)


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def valid_and_zeroed(d, m, dz):
    """m = 1 where d is finite (else 0), dz = d (0 where NaN)."""
    h, w = d.shape
    for i in prange(h):
        for j in range(w):
            x = d[i, j]
            ok = math.isfinite(x)
            m[i, j] = np.float32(1.0) if ok else np.float32(0.0)
            dz[i, j] = x if ok else np.float32(0.0)


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def smooth_select(d, sum_d, sum_m, tolerance, out, dev):
    """out = the window mean sum_d / sum_m where within ``tolerance`` of d, else d;
    dev = |mean − d| (NaN where d is NaN)."""
    h, w = d.shape
    for i in prange(h):
        for j in range(w):
            x = d[i, j]
            mean = sum_d[i, j] / max(sum_m[i, j], np.float32(1e-6))
            e = abs(mean - x)
            dev[i, j] = e
            out[i, j] = mean if e < tolerance else x


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def band_select(agg, base, d0, out, cmin, curv, unique):
    """Winner of the banded window costs ``agg`` (H, W, 2R + 1) (mean Hamming distance per
    pixel of the window) and its sub-pixel offset by the symmetric V fit (equiangular
    line fit, Shimizu & Okutomi 2005: less pixel locking than a parabola for absolute-
    difference-like costs). out = base + k* − R + offset (px), NaN where d0 is NaN or the
    winner is on the band's edge (a surface outside the band: the coarse match was wrong).
    cmin = the winning cost (bits), curv = the mean rise to its two neighbours (bits),
    unique = the lowest cost at least two steps from the winner minus cmin (bits)."""
    h, w, n = agg.shape
    rad = (n - 1) // 2
    nan = np.float32(np.nan)
    for i in prange(h):
        for j in range(w):
            if not math.isfinite(d0[i, j]):
                out[i, j] = nan
                cmin[i, j] = nan
                curv[i, j] = nan
                unique[i, j] = nan
                continue
            kb = 0
            cb = agg[i, j, 0]
            for k in range(1, n):
                c = agg[i, j, k]
                if c < cb:
                    cb = c
                    kb = k
            c2 = np.float32(1e9)
            for k in range(n):
                if abs(k - kb) >= 2 and agg[i, j, k] < c2:
                    c2 = agg[i, j, k]
            cmin[i, j] = cb
            unique[i, j] = c2 - cb
            if kb == 0 or kb == n - 1:
                out[i, j] = nan
                curv[i, j] = np.float32(0.0)
                continue
            cm = agg[i, j, kb - 1]
            cp = agg[i, j, kb + 1]
            slope = max(cm, cp) - cb
            off = np.float32(0.0)
            if slope > np.float32(1e-6):
                off = np.float32(0.5) * (cm - cp) / slope
            curv[i, j] = np.float32(0.5) * (cm + cp) - cb
            out[i, j] = np.float32(base[i, j] + kb - rad) + off


@njit(inline="always")
def _lut(table, x, inv_step):
    """table[round(x / step)], the index clamped to the table (x ≥ 0 expected)."""
    k = int(x * inv_step + np.float32(0.5))
    return table[min(max(k, 0), table.shape[0] - 1)]


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def sigma_model(d, cost, curv, spread, uniq, t_bits, inv_bits, t_spread, inv_spread, scale,
                max_sigma, sigma_ref, d_out, out, lam):
    """out = σ̂δ = scale · t_bits[0](cost) · t_bits[1](curv) · t_spread(spread) ·
    t_bits[2](uniq) (px), each factor a table of the log-linear model's powers
    (coarse_to_fine.SIGMA_MODEL) read at the nearest step (1 / ``inv_bits`` bits, 1 /
    ``inv_spread`` px): no logarithm per pixel. d_out = d and the disparity's
    λ = min(1, sigma_ref / σ̂δ); NaN (λ 0) where d is NaN or σ̂δ > max_sigma."""
    h, w = d.shape
    nan = np.float32(np.nan)
    one = np.float32(1.0)
    for i in prange(h):
        for j in range(w):
            x = d[i, j]
            s = (scale * _lut(t_bits[0], cost[i, j], inv_bits)
                 * _lut(t_bits[1], curv[i, j], inv_bits)
                 * _lut(t_spread, spread[i, j], inv_spread)
                 * _lut(t_bits[2], uniq[i, j], inv_bits))
            ok = math.isfinite(x) & (s <= max_sigma)
            out[i, j] = s if ok else nan
            d_out[i, j] = x if ok else nan
            lam[i, j] = min(one, sigma_ref / s) if ok else np.float32(0.0)


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def halve_valid(d, lam, sig, d_out, lam_out, sig_out):
    """The means over each 2 × 2 block's valid pixels (d finite) of d, λ and σ: (H, W) →
    (H // 2, W // 2); a block keeps them when at least two of its four pixels are valid
    (NaN, λ 0 otherwise)."""
    h, w = d_out.shape
    nan = np.float32(np.nan)
    for i in prange(h):
        for j in range(w):
            n = 0
            sd = np.float32(0.0)
            sl = np.float32(0.0)
            ss = np.float32(0.0)
            for di in range(2):
                for dj in range(2):
                    x = d[2 * i + di, 2 * j + dj]
                    if math.isfinite(x):
                        n += 1
                        sd += x
                        sl += lam[2 * i + di, 2 * j + dj]
                        ss += sig[2 * i + di, 2 * j + dj]
            if n >= 2:
                inv = np.float32(1.0) / np.float32(n)
                d_out[i, j] = sd * inv
                lam_out[i, j] = sl * inv
                sig_out[i, j] = ss * inv
            else:
                d_out[i, j] = nan
                lam_out[i, j] = np.float32(0.0)
                sig_out[i, j] = nan
