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
from numba.extending import intrinsic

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


@intrinsic
def _ctpop32(typingctx, x):
    """The population count of a uint32 (LLVM's ctpop: one POPCNT instruction)."""
    def codegen(context, builder, signature, args):
        return builder.ctpop(args[0])
    return x(x), codegen


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def band_costs(cl, cr, coarse, inv_scale, costs, base):
    """Census Hamming costs in a band around each of m coarse disparity guesses: with D =
    round(δc / scale) (px), δc guess g's value at the pixel (coarse (m, h_c, w_c), nearest:
    row i·h_c // H, column j·w_c // W; NaN none), costs[g·n + k, i, j] = popcount(cl[i, j]
    ^ cr[i, j − D − k + R]) for k = 0..2R (n = 2R + 1 = costs.shape[0] / m), uint8, and
    base[g, i, j] = D (int32, below −2¹⁹ where δc is NaN). Where there is no guess, or the
    right pixel falls outside the image, the cost is that of unrelated patches (12 of 24
    bits), so that the window sums around such pixels are not pulled either way. One plane
    per offset: each row's offsets are found once and the costs made an offset at a time,
    a loop of the same gather that vectorises, and each plane is one image to OpenCV's box
    filter."""
    m, ch, cw = coarse.shape
    n = costs.shape[0] // m
    h, w = cl.shape
    rad = (n - 1) // 2
    cols = np.empty(w, np.int64)       # the coarse columns once, not a division per pixel
    for j in range(w):
        cols[j] = (j * cw) // w
    for i in prange(h):
        ci = (i * ch) // h
        for g in range(m):
            for j in range(w):
                d = coarse[g, ci, cols[j]] * inv_scale
                base[g, i, j] = np.int32(math.floor(d + np.float32(0.5))) \
                    if math.isfinite(d) else np.int32(-(1 << 20))
            for k in range(n):
                for j in range(w):
                    jr = j - base[g, i, j] - k + rad
                    p = np.uint8(_ctpop32(cl[i, j] ^ cr[i, min(max(jr, 0), w - 1)]))
                    costs[g * n + k, i, j] = p if (jr >= 0) & (jr < w) else np.uint8(12)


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


@njit(inline="always")
def _lut(table, x, inv_step):
    """table[round(x / step)], the index clamped to the table (x ≥ 0 expected)."""
    k = int(x * inv_step + np.float32(0.5))
    return table[min(max(k, 0), table.shape[0] - 1)]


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


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def band_select(agg, base, inv_area, out, cmin, curv, unique, dz_m):
    """Winner of the banded window sums ``agg`` (2R + 1, H, W) uint16 (Hamming distances
    summed over the window, ``inv_area`` = 1 / its pixels) and its sub-pixel offset by the
    symmetric V fit (equiangular line fit, Shimizu & Okutomi 2005: less pixel locking than
    a parabola for absolute-difference-like costs). out = base + k* − R + offset (px), NaN
    where there is no guess (base below −2¹⁹) or the winner is on the band's edge (a
    surface outside the band: the coarse match was wrong). cmin = the winning cost (mean
    bits per window pixel), curv = the mean rise to its two neighbours (bits), unique = the
    lowest cost at least two steps from the winner minus cmin (bits); ties go to the lower
    offset. dz_m (H, W, 2): out with 0 for NaN, and 1 where out is finite (else 0), the
    smoothing's window sums' input. Each row runs offset by offset over row buffers, so
    that every loop is branch-free and vectorises."""
    n, h, w = agg.shape
    rad = (n - 1) // 2
    nan = np.float32(np.nan)
    zero = np.float32(0.0)
    for i in prange(h):
        cb = np.empty(w, np.int32)
        kb = np.empty(w, np.int32)
        c2 = np.empty(w, np.int32)
        cm = np.empty(w, np.int32)
        cp = np.empty(w, np.int32)
        for j in range(w):
            cb[j] = np.int32(agg[0, i, j])
            kb[j] = 0
            c2[j] = np.int32(1 << 30)
            cm[j] = 0
            cp[j] = 0
        for k in range(1, n):
            for j in range(w):
                c = np.int32(agg[k, i, j])
                better = c < cb[j]
                cb[j] = c if better else cb[j]
                kb[j] = k if better else kb[j]
        for k in range(n):
            for j in range(w):
                c = np.int32(agg[k, i, j])
                far = (abs(k - kb[j]) >= 2) & (c < c2[j])
                c2[j] = c if far else c2[j]
                cm[j] = c if kb[j] == k + 1 else cm[j]
                cp[j] = c if kb[j] == k - 1 else cp[j]
        for j in range(w):
            ok = base[i, j] > np.int32(-(1 << 19))
            inner = ok & (kb[j] > 0) & (kb[j] < n - 1)
            b = cb[j]
            slope = max(cm[j], cp[j]) - b
            off = np.float32(0.5) * np.float32(cm[j] - cp[j]) / np.float32(max(slope, 1))
            off = off if slope > 0 else zero
            x = np.float32(base[i, j] + kb[j] - rad) + off
            cmin[i, j] = np.float32(b) * inv_area if ok else nan
            unique[i, j] = np.float32(c2[j] - b) * inv_area if ok else nan
            curv[i, j] = (np.float32(0.5) * np.float32(cm[j] + cp[j] - 2 * b) * inv_area
                          if inner else zero) if ok else nan
            out[i, j] = x if inner else nan
            dz_m[i, j, 0] = x if inner else zero
            dz_m[i, j, 1] = np.float32(1.0) if inner else zero


@njit(inline="always")
def _smooth_sigma_at(d, sums, i, j, tolerance, cost, curv, uniq, t_bits, inv_bits, t_spread,
                     inv_spread, scale, floor_sq, max_sigma):
    """(smoothed disparity, departure, kept, σ̂δ) of pixel (i, j): see :func:`smooth_sigma`."""
    x = d[i, j]
    mean = sums[i, j, 0] / max(sums[i, j, 1], np.float32(1e-6))
    e = abs(mean - x)
    y = mean if e < tolerance else x
    m = (scale * _lut(t_bits[0], cost[i, j], inv_bits)
         * _lut(t_bits[1], curv[i, j], inv_bits)
         * _lut(t_spread, e, inv_spread)
         * _lut(t_bits[2], uniq[i, j], inv_bits))
    s = math.sqrt(m * m + floor_sq)
    return y, e, math.isfinite(y) & (s <= max_sigma), s


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def smooth_sigma(d, sums, tolerance, cost, curv, uniq, t_bits, inv_bits, t_spread, inv_spread,
                 scale, floor_sq, max_sigma, sigma_ref, smoothed, dev, d_out, sig, lam):
    """The smoothing (:func:`smooth_select`) and the predicted error in one pass.

    ``sums`` (H, W, 2): the window sums of the disparity (0 where NaN) and of its validity;
    smoothed, dev as :func:`smooth_select`. sig = σ̂δ = √(m² + ``floor_sq``), m = scale ·
    t_bits[0](cost) · t_bits[1](curv) · t_spread(dev) · t_bits[2](uniq) (px), each factor a
    table of the log-linear model's powers (coarse_to_fine.SIGMA_MODEL) read at the nearest
    step (1 / ``inv_bits`` bits, 1 / ``inv_spread`` px): no logarithm per pixel. d_out = the smoothed
    disparity and lam = min(1, sigma_ref / σ̂δ), NaN (λ 0) where it is NaN or σ̂δ >
    ``max_sigma``."""
    h, w = d.shape
    nan = np.float32(np.nan)
    one = np.float32(1.0)
    for i in prange(h):
        for j in range(w):
            y, e, ok, s = _smooth_sigma_at(d, sums, i, j, tolerance, cost, curv, uniq, t_bits,
                                           inv_bits, t_spread, inv_spread, scale, floor_sq,
                                           max_sigma)
            dev[i, j] = e
            smoothed[i, j] = y
            sig[i, j] = s if ok else nan
            d_out[i, j] = y if ok else nan
            lam[i, j] = min(one, sigma_ref / s) if ok else np.float32(0.0)


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def smooth_sigma_halved(d, sums, tolerance, cost, curv, uniq, t_bits, inv_bits, t_spread,
                        inv_spread, scale, floor_sq, max_sigma, sigma_ref, d_out, lam_out,
                        sig_out):
    """:func:`smooth_sigma` followed by :func:`halve_valid` in one pass, for a map wanted on
    the half-size grid: d_out, lam_out, sig_out (H // 2, W // 2) are the means of the
    smoothed disparity, λ and σ̂δ over the kept pixels of each 2 × 2 block (NaN, λ 0, with
    fewer than two), without the full-resolution maps."""
    h, w = d_out.shape
    nan = np.float32(np.nan)
    one = np.float32(1.0)
    for i in prange(h):
        for j in range(w):
            n = 0
            sd = np.float32(0.0)
            sl = np.float32(0.0)
            ss = np.float32(0.0)
            for di in range(2):
                for dj in range(2):
                    y, e, ok, s = _smooth_sigma_at(d, sums, 2 * i + di, 2 * j + dj, tolerance,
                                                   cost, curv, uniq, t_bits, inv_bits,
                                                   t_spread, inv_spread, scale, floor_sq,
                                                   max_sigma)
                    if ok:
                        n += 1
                        sd += y
                        sl += min(one, sigma_ref / s)
                        ss += s
            if n >= 2:
                inv = one / np.float32(n)
                d_out[i, j] = sd * inv
                lam_out[i, j] = sl * inv
                sig_out[i, j] = ss * inv
            else:
                d_out[i, j] = nan
                lam_out[i, j] = np.float32(0.0)
                sig_out[i, j] = nan



@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def neighbour_range(d, out):
    """out (2, H, W) float32 = the smallest and the largest finite d (px) of each pixel's
    3 × 3 neighbourhood (NaN where it has none): the farther and the nearer surface a pixel
    next to a depth edge may belong to, both its own elsewhere."""
    h, w = d.shape
    nan = np.float32(np.nan)
    for i in prange(h):
        for j in range(w):
            a = np.float32(np.inf)
            b = -np.float32(np.inf)
            for di in range(max(i - 1, 0), min(i + 2, h)):
                for dj in range(max(j - 1, 0), min(j + 2, w)):
                    x = d[di, dj]
                    if math.isfinite(x):
                        a = min(a, x)
                        b = max(b, x)
            ok = a <= b
            out[0, i, j] = a if ok else nan
            out[1, i, j] = b if ok else nan


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def band_hypotheses(agg, base, out):
    """A pyramid level's band search over m guesses: for each, the winner of its banded
    window sums agg[g·n:(g + 1)·n] ((m·n, H, W) uint16, n = 2R + 1) around base[g] (int32
    px, below −2¹⁹ for none) with its V-fit sub-pixel offset (as :func:`band_select`),
    base + k* − R + offset (px); out (H, W) float32 = the cheapest of those off their
    band's edge (ties to the lower offset and the earlier guess), NaN where none is."""
    m = base.shape[0]
    n = agg.shape[0] // m
    h, w = out.shape
    rad = (n - 1) // 2
    for i in prange(h):
        cb = np.empty(w, np.int32)
        kb = np.empty(w, np.int32)
        cm = np.empty(w, np.int32)
        cp = np.empty(w, np.int32)
        best = np.empty(w, np.int32)
        for j in range(w):
            best[j] = np.int32(1 << 30)
            out[i, j] = np.float32(np.nan)
        for g in range(m):
            for j in range(w):
                cb[j] = np.int32(agg[g * n, i, j])
                kb[j] = 0
            for k in range(1, n):
                for j in range(w):
                    c = np.int32(agg[g * n + k, i, j])
                    better = c < cb[j]
                    cb[j] = c if better else cb[j]
                    kb[j] = k if better else kb[j]
            for k in range(n):
                for j in range(w):
                    c = np.int32(agg[g * n + k, i, j])
                    cm[j] = c if kb[j] == k + 1 else cm[j]
                    cp[j] = c if kb[j] == k - 1 else cp[j]
            for j in range(w):
                ok = (base[g, i, j] > np.int32(-(1 << 19))) & (kb[j] > 0) & (kb[j] < n - 1)
                b = cb[j]
                slope = max(cm[j], cp[j]) - b
                off = np.float32(0.5) * np.float32(cm[j] - cp[j]) / np.float32(max(slope, 1))
                off = off if slope > 0 else np.float32(0.0)
                take = ok & (b < best[j])
                out[i, j] = np.float32(base[g, i, j] + kb[j] - rad) + off if take else out[i, j]
                best[j] = b if take else best[j]


@njit(error_model="numpy", cache=True, nogil=True, parallel=True)
def refuse_occluded(d, tolerance):
    """d (H, W) float32 px, in place: NaN where the right view's pixel this one matches is
    also matched by a pixel of larger disparity by more than ``tolerance`` (px): a nearer
    surface hides this one from the right camera (the visibility constraint, as a z-buffer
    of the left map forward-warped to the right view)."""
    h, w = d.shape
    nan = np.float32(np.nan)
    for i in prange(h):
        top = np.full(w, -np.inf, np.float32)
        for j in range(w):
            x = d[i, j]
            if math.isfinite(x):
                jr = int(math.floor(np.float32(j) - x + np.float32(0.5)))
                if (jr >= 0) & (jr < w):
                    top[jr] = max(top[jr], x)
        for j in range(w):
            x = d[i, j]
            if math.isfinite(x):
                jr = int(math.floor(np.float32(j) - x + np.float32(0.5)))
                if (jr >= 0) & (jr < w):
                    if top[jr] > x + tolerance:
                        d[i, j] = nan
