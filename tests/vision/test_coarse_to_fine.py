"""The census band search and the camera response against known shifts on synthetic
textures."""

import numpy as np
import pytest

from impep.fakes.sim.camera_response import DIFFERING_RIGHT, CameraResponse, apply_response
from impep.vision import coarse_to_fine as C


def _texture(h=200, w=320, seed=0):
    import cv2
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.uniform(0, 255, (h, w)).astype(np.float32), (0, 0), 1.5)
    return (base - base.mean()) * 4 + 128


def _shifted(img, s):
    import cv2
    h, w = img.shape
    x = np.arange(w, dtype=np.float32)[None, :] + np.float32(s) + np.zeros((h, 1), np.float32)
    y = np.arange(h, dtype=np.float32)[:, None] + np.zeros((1, w), np.float32)
    return cv2.remap(img, x, y, cv2.INTER_CUBIC)


@pytest.mark.parametrize("true", [12.0, 12.3, 12.5, 12.8])
def test_band_match_finds_a_known_shift_from_a_guess_most_of_a_pixel_off(true):
    base = _texture()
    left = np.clip(base, 0, 255).astype(np.uint8)
    right = np.clip(_shifted(base, true), 0, 255).astype(np.uint8)
    guess = np.full(left.shape, true + 0.8, np.float32)
    d, cost, curv, uniq = C.band_match(left, right, guess)
    inner = np.s_[10:-10, 30:-30]
    assert np.nanmedian(np.abs(d[inner] - true)) < 0.06
    assert np.mean(np.isfinite(d[inner])) > 0.95
    assert np.nanmedian(curv[inner]) > 0 and np.nanmedian(uniq[inner]) > 0


def test_census_cost_is_blind_to_gain_and_gamma():
    base = _texture(seed=1)
    left = np.clip(base, 0, 255).astype(np.uint8)
    right = np.clip(_shifted(base, 9.4), 0, 255).astype(np.uint8)
    dark = apply_response(right, CameraResponse(gain=0.7, gamma=1.2))
    guess = np.full(left.shape, 9.0, np.float32)
    d_same, *_ = C.band_match(left, right, guess)
    d_dark, *_ = C.band_match(left, dark, guess)
    inner = np.s_[10:-10, 30:-30]
    assert abs(np.nanmedian(d_dark[inner]) - 9.4) < 0.08
    assert abs(np.nanmedian(d_dark[inner]) - np.nanmedian(d_same[inner])) < 0.05


def test_pyramid_level_finds_a_known_shift_from_a_coarse_guess():
    base = _texture(seed=6)
    left = np.clip(base, 0, 255).astype(np.uint8)
    right = np.clip(_shifted(base, 12.3), 0, 255).astype(np.uint8)
    # the coarse grid is half this one's, its guess (in its own px) most of a pixel off here
    coarse = np.full((left.shape[0] // 2, left.shape[1] // 2), (12.3 + 0.9) / 2, np.float32)
    d = C.pyramid_level(left, right, coarse, 0.5, C.Workspace(False))
    inner = np.s_[10:-10, 30:-30]
    assert np.mean(np.isfinite(d[inner])) > 0.95
    assert np.nanmedian(np.abs(d[inner] - 12.3)) < 0.1


def _step_pair(d_far=8.0, d_near=20.0, x0=120, x1=200):
    """A rectified pair of two textured planes: the far one (disparity d_far) everywhere,
    the near one (d_near) in the left image's columns [x0, x1); and the true disparity."""
    import cv2
    far, near = _texture(seed=7), _texture(seed=8)
    h, w = far.shape
    xs = np.arange(w, dtype=np.float32)
    xr = np.zeros((h, w), np.float32) + xs           # right pixel xr sees …
    on_near = (xr + d_near >= x0) & (xr + d_near < x1)
    ys = np.zeros((h, w), np.float32) + np.arange(h, dtype=np.float32)[:, None]
    right = np.where(on_near, cv2.remap(near, xr + d_near, ys, cv2.INTER_CUBIC),
                     cv2.remap(far, xr + d_far, ys, cv2.INTER_CUBIC))
    left = np.where((xs >= x0) & (xs < x1), near, far)
    truth = np.where((xs >= x0) & (xs < x1), d_near, d_far) + np.zeros((h, 1))
    return (np.clip(left, 0, 255).astype(np.uint8), np.clip(right, 0, 255).astype(np.uint8),
            truth.astype(np.float32))


def test_pyramid_level_takes_the_far_surface_a_coarse_match_spread_over():
    left, right, truth = _step_pair()
    # the coarse map (half this grid) with the near surface spread 3 coarse px (6 of this
    # grid's) over the far one right of it, as a coarse window straddling the edge does
    coarse = truth[::2, ::2] / 2
    coarse[:, 100:103] = 10.0
    d = C.pyramid_level(left, right, coarse, 0.5, C.Workspace(False))
    spread = np.s_[10:-10, 204:206]     # beyond the census and box windows of the edge
    assert np.mean(np.abs(d[spread] - 8.0) < 0.5) > 0.9
    # and the far surface hidden from the right camera beside the near one is refused
    hidden = np.s_[10:-10, 110:118]
    assert np.mean(np.isfinite(d[hidden])) < 0.1


def test_refuse_occluded_leaves_no_match_the_right_camera_cannot_see():
    from impep.vision import stereo_kernels as K
    d = np.full((3, 60), 8.0, np.float32)
    d[:, 30:40] = 20.0                          # a near surface: columns 18..27 are hidden
    d[1, 5] = np.nan
    K.refuse_occluded(d, np.float32(1.0))
    assert np.all(np.isnan(d[:, 18:28])) and np.all(d[:, 30:40] == 20.0)
    assert np.all(d[:, 8:18] == 8.0) and np.all(d[:, 28:30] == 8.0) and np.all(d[:, 40:] == 8.0)
    assert np.isnan(d[1, 5])


def test_smoothing_keeps_a_depth_edge():
    d = np.full((40, 40), 10.0, np.float32)
    d[:, 20:] = 20.0
    d += np.random.default_rng(2).normal(0, 0.2, d.shape).astype(np.float32)
    out, dev = C.smooth_disparity(d)
    assert np.all(np.abs(out[:, :19] - 10) < 1) and np.all(np.abs(out[:, 21:] - 20) < 1)
    assert np.std(out[5:-5, 3:17] - 10) < 0.5 * np.std(d[5:-5, 3:17] - 10)


def test_camera_response_is_seeded_and_neutral_by_default():
    img = np.clip(_texture(seed=3), 0, 255).astype(np.uint8)
    assert apply_response(img, CameraResponse()) is img
    a = apply_response(img, DIFFERING_RIGHT, np.random.default_rng(4))
    b = apply_response(img, DIFFERING_RIGHT, np.random.default_rng(4))
    assert np.array_equal(a, b) and a.mean() < 0.8 * img.mean()
    with pytest.raises(ValueError):
        apply_response(img, CameraResponse(noise_dn=1.0))


def test_histogram_matching_undoes_a_gain_and_gamma():
    img = np.clip(_texture(seed=5), 0, 255).astype(np.uint8)
    dark = apply_response(img, CameraResponse(gain=0.7, gamma=1.2))
    back = C.match_histogram(dark, img)
    assert np.abs(dark.astype(float) - img).mean() > 20
    assert np.abs(back.astype(float) - img).mean() < 1.5


def _c2f_rig(renderer):
    from impep.vision import StereoRig
    cam = renderer.cameras[0]
    return StereoRig.from_rectified(cam.focal_px, renderer.baseline, cam.K[0, 2], cam.K[1, 2],
                                    cam.width, cam.height, matcher="c2f")


def _errors(rectified_scene, right=None):
    """c2f on the rendered test scene: the textured pixels between 1 and 2.5 m, the share
    of them with a depth, and per pixel with one |ρ̂ − ρ| (m), ρ (m), λ and σρ (m)."""
    from impep.vision import cyclopean_depth
    renderer, pair, truth = rectified_scene
    rig = _c2f_rig(renderer)
    d = cyclopean_depth(pair.left.image, pair.right.image if right is None else right, rig)
    rho = truth["rho"]
    region = (np.isfinite(rho) & (rho >= 1.0) & (rho <= 2.5) & (truth["object"] >= 0)
              & (truth["object"] != truth["plain"]))
    ok = region & d.valid
    return (ok.sum() / region.sum(), np.abs(d.rho[ok] - rho[ok]), rho[ok], d.confidence[ok],
            d.sigma_rho[ok], d, rig)


def _rank(lam, rel):
    m = np.median(lam)
    return np.median(rel[lam > m]) / np.median(rel[lam <= m])


def test_c2f_depth_is_accurate_and_lambda_ranks_its_errors(rectified_scene):
    coverage, err, rho, lam, sig, d, rig = _errors(rectified_scene)
    rel = err / rho
    assert coverage > 0.75 and np.median(rel) < 0.002
    assert _rank(lam, rel) <= 0.6                        # the goal
    # σρ = σmin/λ at the range σmin holds at; elsewhere the relative error's floor scales
    v = d.valid
    np.testing.assert_allclose(d.sigma_rho[v] * d.confidence[v] / d.rho[v],
                               rig.sigma_min / rig.sigma_range_m, rtol=1e-5)
    assert np.all((d.confidence[v] > 0) & (d.confidence[v] <= 1))


def test_c2f_calibration_curve_rises_monotonically_on_the_fake(rectified_scene):
    """Per λ decile (highest λ first), the observed error's robust σ (1.4826 × median
    |ρ̂ − ρ|) rises from decile to decile, and the predicted σρ stays within a factor of 2
    of it."""
    _, err, _, lam, sig, _, _ = _errors(rectified_scene)
    order = np.argsort(-lam, kind="stable")
    deciles = np.array_split(order, 10)
    observed = np.array([1.4826 * np.median(err[q]) for q in deciles])
    predicted = np.array([np.median(sig[q]) for q in deciles])
    assert np.all(np.diff(observed) > 0), observed
    assert np.all((observed / predicted > 0.5) & (observed / predicted < 2.0)), \
        observed / predicted


def test_c2f_with_cameras_that_differ(rectified_scene):
    """The right camera 30 % darker, gamma 1.2, blur σ 1 px, noise σ 2 DN: the issue's
    coverage ≥ 65 % and median error ≤ 1.5 %."""
    _, pair, _ = rectified_scene
    right = apply_response(pair.right.image, DIFFERING_RIGHT, np.random.default_rng(1))
    coverage, err, rho, *_ = _errors(rectified_scene, right)
    assert coverage >= 0.65 and np.median(err / rho) <= 0.015


def test_c2f_reuses_its_arrays_but_returns_fresh_depth_maps(rectified_scene):
    """The rig keeps c2f's full-resolution arrays from pair to pair: a second pair must not
    change the depth map returned for the first, and the same pair gives the same map."""
    from impep.vision import cyclopean_depth
    renderer, pair, _ = rectified_scene
    rig = _c2f_rig(renderer)
    first = cyclopean_depth(pair.left.image, pair.right.image, rig)
    kept = first.rho.copy()
    grid = cyclopean_depth(pair.left.image, pair.right.image, rig, full_resolution=False)
    kept_grid = grid.rho.copy()
    shifted = np.ascontiguousarray(np.roll(pair.right.image, 3, axis=1))
    cyclopean_depth(pair.left.image, shifted, rig)
    cyclopean_depth(pair.left.image, shifted, rig, full_resolution=False)
    np.testing.assert_array_equal(first.rho, kept)
    np.testing.assert_array_equal(grid.rho, kept_grid)
    again = cyclopean_depth(pair.left.image, pair.right.image, rig)
    np.testing.assert_array_equal(again.rho, kept)


def test_depth_maps_say_how_many_pixels_one_match_spans(rectified_scene):
    """pixels_per_match is the matcher's window area on the map's own grid: c2f's 9 × 9
    full-resolution pixels (5 × 5 census over a 5 × 5 box), the coarse SGBM's 5 × 5 block
    on the half-size grid; a quarter of that on the half-size grid, four times it
    interpolated to the full image."""
    from impep.vision import cyclopean_depth
    renderer, pair, _ = rectified_scene
    c2f = _c2f_rig(renderer)
    coarse = c2f.with_settings(matcher="coarse")
    a, b = pair.left.image, pair.right.image
    assert cyclopean_depth(a, b, c2f).pixels_per_match == 81.0
    assert cyclopean_depth(a, b, c2f, full_resolution=False).pixels_per_match == 20.25
    assert cyclopean_depth(a, b, coarse, full_resolution=False).pixels_per_match == 25.0
    assert cyclopean_depth(a, b, coarse).pixels_per_match == 100.0


def test_c2f_on_the_matcher_grid_in_one_pass_equals_the_halved_full_map(rectified_scene):
    """The grid map (smoothing, predicted error and 2 × 2 means in one pass) is the
    full-resolution map halved over its valid pixels, and so is its clear lines of sight."""
    from impep.vision import stereo as S
    renderer, pair, _ = rectified_scene
    rig = _c2f_rig(renderer)
    a, b = pair.left.image, pair.right.image
    fused = S.coarse_to_fine_disparity(a, b, rig, grid=True)
    halved = S._to_matcher_grid(S.coarse_to_fine_disparity(a, b, rig), rig)
    assert fused.scale == halved.scale == 0.5
    for k in ("disparity", "confidence", "sigma_px"):
        np.testing.assert_array_equal(getattr(fused, k), getattr(halved, k), err_msg=k)
    assert (fused.beyond is None) == (halved.beyond is None)
    if fused.beyond is not None:
        np.testing.assert_array_equal(fused.beyond, halved.beyond)


def test_band_kernels_match_a_direct_evaluation():
    """The plane-per-offset costs and their exact window sums against a direct numpy
    evaluation of the census band (guess spread from a half-size map)."""
    import cv2
    from impep.vision import stereo_kernels as K
    rng = np.random.default_rng(7)
    left = np.clip(_texture(60, 80, seed=6), 0, 255).astype(np.uint8)
    right = np.clip(_shifted(_texture(60, 80, seed=6), 7.3), 0, 255).astype(np.uint8)
    coarse = (3.6 + rng.normal(0, 0.4, (30, 40))).astype(np.float32)
    coarse[:5, :5] = np.nan
    d, cost, curv, uniq, _ = C._band(left, right, coarse, 0.5, 2, 5, C.Workspace(False))
    h, w = left.shape
    cl, cr = np.empty((h, w), np.uint32), np.empty((h, w), np.uint32)
    K.census5(cv2.copyMakeBorder(left, 2, 2, 2, 2, cv2.BORDER_REPLICATE), cl)
    K.census5(cv2.copyMakeBorder(right, 2, 2, 2, 2, cv2.BORDER_REPLICATE), cr)
    guess = np.repeat(np.repeat(coarse * 2, 2, 0), 2, 1)
    base = np.where(np.isfinite(guess), np.floor(np.nan_to_num(guess) + 0.5), -10 ** 6)
    cols = np.arange(w)[None, :]
    planes = []
    for k in range(5):
        jr = (cols - base - k + 2).astype(np.int64)
        inside = (jr >= 0) & (jr < w)
        x = cl ^ np.take_along_axis(cr, np.clip(jr, 0, w - 1), 1)
        bits = np.unpackbits(x.view(np.uint8).reshape(h, w, 4), axis=2).sum(2)
        planes.append(np.where(inside, bits, 12).astype(np.float64))
    agg = np.stack([cv2.boxFilter(p, -1, (5, 5), normalize=False) for p in planes])
    kb = np.argmin(agg, 0)
    ok = np.isfinite(guess)
    np.testing.assert_allclose(cost[ok], np.take_along_axis(agg, kb[None], 0)[0][ok] / 25,
                               rtol=1e-6)
    inner = ok & (kb > 0) & (kb < 4)
    assert np.array_equal(np.isfinite(d), inner)
    np.testing.assert_array_less(np.abs(d[inner] - (base + kb - 2)[inner]), 0.5 + 1e-6)
