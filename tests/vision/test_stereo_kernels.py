"""The depth pipeline's per-pixel kernels against float64 references of their formulas."""

import math

import numpy as np
import pytest

from impep.vision import stereo_kernels as K

# float32 carries 6e-8 relative; the polynomial (Cephes atanf's) adds ~1e-7 rad: 5e-7 rad
# is a few float32 roundings and 1/30,000 of the BVM's 1° azimuth cell
ANGLE_TOL = 5e-7


@pytest.fixture(scope="module")
def atan_grid():
    from numba import njit

    @njit
    def run(num, den, out):
        for i in range(num.size):
            out[i] = K.atan2_pos(num[i], den[i])
    return run


def test_atan2_pos_matches_atan2_across_the_reduction_boundaries(atan_grid):
    # ratios from 0 to 1e4 either sign, dense around tan(π/8) and tan(3π/8) where the
    # reduction switches, with denominators from 0.01 to 1000
    ratio = np.concatenate([np.linspace(0, 5, 200001), np.geomspace(5, 1e4, 2000),
                            math.tan(math.pi / 8) + np.linspace(-1e-4, 1e-4, 2001),
                            math.tan(3 * math.pi / 8) + np.linspace(-1e-4, 1e-4, 2001)])
    ratio = np.concatenate([ratio, -ratio])
    den = np.resize(np.array([0.01, 1.0, 350.0, 1000.0]), ratio.size)
    num = (ratio * den).astype(np.float32)
    den = den.astype(np.float32)
    out = np.empty(num.size, np.float32)
    atan_grid(num, den, out)
    exact = np.arctan2(num.astype(np.float64), den.astype(np.float64))
    assert np.max(np.abs(out - exact)) < ANGLE_TOL
    assert np.all(np.sign(out) == np.sign(exact))


def _reference(d, lam, u, v, min_conf, doff, cx, cy, f, b, smin, sig_d=None, rho_ref=1.0):
    """The docstring's formulas in float64, invalid pixels NaN (λ 0); with ``sig_d`` the
    predicted disparity error's relative depth error, floored at σmin/ρref, gives λ and σρ."""
    d64 = d.astype(np.float64)
    delta = d64 + doff
    with np.errstate(invalid="ignore", divide="ignore"):
        ok = np.isfinite(d64) & (lam >= min_conf) & (delta > 0)
        x = u[None, :] - cx - 0.5 * delta
        y = (v[:, None] - cy) * np.ones_like(x)
        hxz = np.sqrt(x * x + f * f)
        rho = np.sqrt(x * x + y * y + f * f) * b / delta
        th = np.arctan2(-x, f)
        ph = np.arctan2(-y, hxz)
        sig = smin / lam
        if sig_d is not None:
            rel = np.maximum(sig_d / delta, smin / rho_ref)
            lam = (smin / rho_ref) / rel
            sig = rel * rho
    nan = np.nan
    return (np.where(ok, th, nan), np.where(ok, ph, nan), np.where(ok, rho, nan),
            np.where(ok, sig, nan), np.where(ok, d64, nan), np.where(ok, lam, 0.0))


def test_reproject_matches_the_float64_formulas_and_marks_invalid_pixels():
    rng = np.random.default_rng(3)
    h, w = 60, 80
    d = rng.uniform(0.5, 120.0, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.2] = np.nan
    d[0, :4] = [np.inf, -np.inf, -3.0, 0.0]        # no depth: not finite, or δ ≤ 0
    lam = rng.random((h, w)).astype(np.float32)
    # a wide view: |x| / f beyond tan(3π/8) at the image edges
    u = np.linspace(-1500, 2100, w).astype(np.float32)
    v = np.linspace(-300, 800, h).astype(np.float32)
    params = (0.05, 0.0, 300.0, 240.0, 350.0, 0.22, 0.004)
    out = [np.empty((h, w), np.float32) for _ in range(6)]
    K.reproject(d, lam, u, v, *params, np.zeros((1, 1), np.float32), False, 1.0, *out)
    ref = _reference(d, lam, u, v, *params)
    _compare(out, ref)


def test_reproject_from_a_predicted_disparity_error_keeps_sigma_min_over_lambda_at_rho_ref():
    rng = np.random.default_rng(5)
    h, w = 40, 50
    d = rng.uniform(5.0, 120.0, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.2] = np.nan
    lam = np.ones((h, w), np.float32)
    sig_d = rng.uniform(0.01, 2.0, (h, w)).astype(np.float32)
    u = np.linspace(0, 640, w).astype(np.float32)
    v = np.linspace(0, 480, h).astype(np.float32)
    params = (1e-6, 1.5, 320.0, 240.0, 700.0, 0.3, 0.001)
    out = [np.empty((h, w), np.float32) for _ in range(6)]
    K.reproject(d, lam, u, v, *params, sig_d, True, 0.9, *out)
    ref = _reference(d, lam, u, v, *params, sig_d=sig_d.astype(np.float64), rho_ref=0.9)
    _compare(out, ref)
    rho, sigma, conf = out[2], out[3], out[5]
    fin = np.isfinite(rho)
    assert np.all((conf[fin] > 0) & (conf[fin] <= 1))
    # σρ = σmin/λ scaled by ρ/ρref: the relative error's floor is the rig's at ρref
    np.testing.assert_allclose(sigma[fin], 0.001 / conf[fin] * rho[fin] / 0.9, rtol=1e-5)


def _compare(out, ref):
    for name, got, want in zip(("theta", "phi", "rho", "sigma", "disparity", "lambda"),
                               out, ref):
        assert np.array_equal(np.isnan(got), np.isnan(want)), name
        fin = np.isfinite(want)
        if name in ("theta", "phi"):
            assert np.max(np.abs(got[fin] - want[fin])) < ANGLE_TOL, name
        else:
            np.testing.assert_allclose(got[fin], want[fin], rtol=1e-6, err_msg=name)
    assert np.all(out[5][~np.isfinite(ref[0])] == 0.0)


def test_confidence_combine_matches_the_float64_product_of_its_factors():
    rng = np.random.default_rng(4)
    h, w = 50, 70
    d = rng.uniform(5, 60, (h, w)).astype(np.float32)
    d[rng.random((h, w)) < 0.15] = np.nan
    mean = rng.uniform(20, 200, (h, w)).astype(np.float32)
    mean_sq = (mean.astype(np.float64) ** 2 + rng.uniform(0, 400, (h, w))).astype(np.float32)
    n_w = rng.uniform(0, 1, (h, w)).astype(np.float32)
    sum_d = (n_w * d).astype(np.float32)
    sum_d2 = (n_w * (np.nan_to_num(d) ** 2 + rng.uniform(0, 4, (h, w)))).astype(np.float32)
    sum_d = np.nan_to_num(sum_d)
    lr = rng.uniform(0, 2, (h, w)).astype(np.float32)
    lr[rng.random((h, w)) < 0.1] = np.inf          # no match in the right map
    res = rng.uniform(0, 2, (h, w)).astype(np.float32)
    sig, tdn, spx, r0 = 0.5, 3.0, 0.75, 0.1
    out = np.empty((h, w), np.float32)
    K.confidence_combine(d, lr, True, mean, mean_sq, n_w, sum_d, sum_d2, res, True, sig, tdn,
                         spx, r0, out)
    # the grey-level variance is a float32 difference in the kernel (as the images' window
    # means are float32): the same here; the rest in float64
    var_i = np.maximum(mean_sq - mean * mean, np.float32(0.0)).astype(np.float64)
    n = np.maximum(n_w.astype(np.float64), 1e-6)
    md = sum_d / n
    var_d = np.maximum(sum_d2 / n - md * md, 0.0)
    want = (var_i / (var_i + tdn ** 2) / (1.0 + var_d / spx ** 2) * np.minimum(n * 1.25, 1.0)
            * np.exp(-0.5 * (lr.astype(np.float64) / sig) ** 2) * np.exp(-res / r0))
    want = np.where(np.isfinite(d), want, 0.0)
    assert np.all(out[~np.isfinite(d)] == 0.0) and np.all(out[np.isinf(lr)] == 0.0)
    # float32 rational factors (~1e-6 relative) and the polynomial exp (2.3e-7)
    np.testing.assert_allclose(out, want, rtol=1e-5, atol=1e-12)
