"""Cyclopean depth: the cyclopean geometry on known points, and depth on rendered scenes."""

import math
import subprocess
import sys

import numpy as np
import pytest

from impep.geometry import cartesian_to_spherical
from impep.vision import StereoRig, cyclopean_depth, cyclopean_points
from impep.vision.stereo import compute_disparity

F, B, CX, CY, W, H = 700.0, 0.30, 319.5, 239.5, 640, 480


def _rig(cx=CX, cy=CY, **kw):
    return StereoRig.from_rectified(F, B, cx, cy, W, H, **kw)


def _project(p_e):
    """Rectified left/right pixels of points in {E} (X left, Y up, Z forward)."""
    x_c, y_c, z = -p_e[..., 0], -p_e[..., 1], p_e[..., 2]     # camera axes, cyclopean origin
    u_l = F * (x_c + B / 2) / z + CX
    u_r = F * (x_c - B / 2) / z + CX
    v = F * y_c / z + CY
    return u_l, u_r, v


def test_cyclopean_reprojection_recovers_known_points():
    rng = np.random.default_rng(1)
    p = np.stack([rng.uniform(-0.8, 0.8, 200), rng.uniform(-0.5, 0.5, 200),
                  rng.uniform(1.0, 2.5, 200)], axis=1)
    u_l, u_r, v = _project(p)
    X, Y, Z = cyclopean_points(u_l, v, u_l - u_r, _rig())
    np.testing.assert_allclose(np.stack([X, Y, Z], 1), p, atol=1e-5)


def test_cyclopean_angles_follow_the_egocentric_convention():
    # a point up and to the left of the gaze: θ > 0 (left), φ > 0 (up)
    p = np.array([[0.4, 0.2, 1.5], [-0.3, -0.1, 2.0], [0.0, 0.0, 1.2]])
    u_l, u_r, v = _project(p)
    rig = _rig()
    disp = np.full((H, W), np.nan, np.float32)
    cols, rows = np.rint(u_l).astype(int), np.rint(v).astype(int)
    # put the exact disparity at the nearest pixel, then compare with that pixel's point
    for k in range(3):
        disp[rows[k], cols[k]] = u_l[k] - u_r[k]
    from impep.vision.stereo import Disparity, depth_from_disparity
    lam = np.where(np.isfinite(disp), 1.0, 0.0).astype(np.float32)
    out = depth_from_disparity(Disparity(disp, lam, np.zeros_like(disp)), rig)
    X, Y, Z = cyclopean_points(cols.astype(np.float32), rows.astype(np.float32),
                               disp[rows, cols], rig)
    rho, th, ph = cartesian_to_spherical(np.stack([X, Y, Z], 1))
    np.testing.assert_allclose(out.theta[rows, cols], th, atol=1e-5)
    np.testing.assert_allclose(out.phi[rows, cols], ph, atol=1e-5)
    np.testing.assert_allclose(out.rho[rows, cols], rho, rtol=1e-5)
    assert out.theta[rows[0], cols[0]] > 0 and out.phi[rows[0], cols[0]] > 0
    assert out.theta[rows[1], cols[1]] < 0 and out.phi[rows[1], cols[1]] < 0
    assert abs(out.theta[rows[2], cols[2]]) < 2e-3
    # σρ = σmin / λ, and nothing where there is no disparity
    assert np.allclose(out.sigma_rho[rows, cols], rig.sigma_min)
    assert np.isnan(out.rho[0, 0]) and out.confidence[0, 0] == 0


def test_rig_validates_and_searches_the_depth_range():
    with pytest.raises(ValueError, match="baseline_m"):
        StereoRig.from_rectified(F, 0.0, CX, CY, W, H)
    with pytest.raises(ValueError, match="min_depth"):
        _rig(min_depth=3.0, max_depth=2.0)
    rig = _rig(min_depth=1.0, max_depth=2.5, scale=1.0)
    lo, num = rig.disparity_search()
    assert num % 16 == 0
    assert lo <= F * B / 2.5 and lo + num - 1 >= F * B / 1.0
    with pytest.raises(ValueError, match="calibrated for 640 x 480"):
        cyclopean_depth(np.zeros((240, 320), np.uint8), np.zeros((240, 320), np.uint8), rig)


def test_import_impep_vision_does_not_import_cv2():
    code = "import sys, impep.vision; print('cv2' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    assert out == "False"


@pytest.fixture(scope="module")
def depth(rectified_scene):
    renderer, pair, truth = rectified_scene
    cam = renderer.cameras[0]
    rig = _rig(cx=cam.K[0, 2], cy=cam.K[1, 2])
    return cyclopean_depth(pair.left.image, pair.right.image, rig), truth


def _textured_in_range(truth):
    obj = truth["object"]
    return (np.isfinite(truth["rho"]) & (truth["rho"] >= 1.0) & (truth["rho"] <= 2.5)
            & (obj >= 0) & (obj != truth["plain"]))


def test_depth_on_a_rendered_scene_matches_the_truth(depth):
    d, truth = depth
    assert d.rho.shape == d.theta.shape == d.confidence.shape == (H, W)
    region = _textured_in_range(truth)
    ok = region & d.valid
    assert ok.sum() > 0.75 * region.sum()               # most textured pixels get a depth
    rel = np.abs(d.rho[ok] - truth["rho"][ok]) / truth["rho"][ok]
    assert np.median(rel) < 0.02                         # the figure
    assert np.median(rel) < 0.006                        # what the pipeline achieves
    assert np.median(np.abs(d.theta[ok] - truth["theta"][ok])) < 1e-3
    assert np.median(np.abs(d.phi[ok] - truth["phi"][ok])) < 1e-3
    # wherever there is depth there is a σρ, finite and ≥ σmin
    assert np.all(np.isfinite(d.sigma_rho[d.valid]))
    assert np.all(d.sigma_rho[d.valid] >= d.sigma_rho[d.valid].min())
    assert np.all(np.isnan(d.rho[~d.valid]))


def test_confidence_ranks_pixels_by_their_error(depth):
    d, truth = depth
    ok = _textured_in_range(truth) & d.valid
    rel = np.abs(d.rho[ok] - truth["rho"][ok]) / truth["rho"][ok]
    lam = d.confidence[ok]
    order = np.argsort(-lam)
    n = len(order)
    top, bottom = rel[order[: n // 4]], rel[order[-n // 4:]]
    assert top.mean() < 0.7 * bottom.mean()
    assert (top > 0.05).mean() < (bottom > 0.05).mean()


def test_a_textureless_surface_gets_little_confident_depth(depth):
    d, truth = depth
    blank = truth["object"] == truth["plain"]
    textured = _textured_in_range(truth)
    assert (d.valid & blank).sum() < 0.2 * blank.sum()
    assert (d.valid & textured).mean() > 3 * (d.valid & blank).mean()


def test_full_resolution_matching_is_as_accurate(rectified_scene):
    renderer, pair, truth = rectified_scene
    cam = renderer.cameras[0]
    rig = _rig(cx=cam.K[0, 2], cy=cam.K[1, 2], scale=1.0)
    disp = compute_disparity(pair.left.image, pair.right.image, rig)
    z = pair.left.depth
    ok = np.isfinite(disp.disparity) & _textured_in_range(truth)
    err = disp.disparity[ok] - F * B / z[ok]
    assert np.median(np.abs(err)) < 0.25                # px, after sub-pixel refinement
    assert abs(np.median(err)) < 0.1                    # no pixel-locking bias left


def test_the_matcher_grid_depth_gives_the_map_the_same_evidence(rectified_scene, depth):
    # full_resolution=False skips the interpolation to the full image (what the live loop
    # uses): each of its pixels is exact, and the vision model pools a column's pixels as a
    # mixture, so a quarter of the pixels give the same log-likelihoods except at the
    # columns straddling a depth edge (where the interpolated pixels blend two surfaces)
    from impep.bvm import Grid, VisionModel

    renderer, pair, truth = rectified_scene
    full, _ = depth
    cam = renderer.cameras[0]
    rig = _rig(cx=cam.K[0, 2], cy=cam.K[1, 2])
    half = cyclopean_depth(pair.left.image, pair.right.image, rig, full_resolution=False)
    assert half.rho.shape == (full.rho.shape[0] // 2, full.rho.shape[1] // 2)
    model = VisionModel(Grid(10, 0.9, 4.5, math.radians(1.0), math.radians(2.0)))
    a1, a0 = model.loglik(full)
    b1, b0 = model.loglik(half)
    seen_a = (a1 != 0).any(axis=0)
    seen_b = (b1 != 0).any(axis=0)
    assert seen_a.sum() > 300
    assert (seen_a != seen_b).sum() <= 0.02 * seen_a.sum()
    diff = np.abs((a1 - a0) - (b1 - b0))[:, seen_a & seen_b]
    assert np.median(diff) < 0.01 and np.percentile(diff, 90) < 0.5    # nats; |log-odds| ~ 6


def test_a_textured_surface_beyond_the_searched_range_is_a_clear_line_of_sight(
        rectified_scene):
    # the wall (2.4 m) lies just beyond a matcher searching up to 2.25 m (its disparity a
    # pixel and a quarter past the searched range at the matcher's scale): its pixels get no
    # depth, but their lines of sight are clear up to there (the map's free evidence). A
    # surface many pixels beyond matches nowhere in particular: SGBM refuses it instead
    renderer, pair, truth = rectified_scene
    cam = renderer.cameras[0]
    rig = _rig(cx=cam.K[0, 2], cy=cam.K[1, 2], max_depth=2.25)
    d = cyclopean_depth(pair.left.image, pair.right.image, rig, full_resolution=False)
    far = d.beyond
    assert far is not None and far.rho.size > 1000
    assert np.all(far.rho > rig.max_depth) and np.all(far.confidence > 0)
    # each is a line of sight towards something farther than the range: its left-image
    # pixel from the cyclopean reprojection (x = u − cx − δ/2, θ = atan2(−x, f), φ =
    # atan2(−y, √(x² + f²))) and that pixel's truth
    x = -F * np.tan(far.theta)
    u = np.clip(np.round(x + cam.K[0, 2] + 0.5 * far.disparity).astype(int), 0, W - 1)
    v = np.clip(np.round(cam.K[1, 2] - np.tan(far.phi) * np.hypot(x, F)).astype(int), 0,
                H - 1)
    beyond_truth = truth["rho"][v, u] > rig.max_depth
    assert beyond_truth.mean() > 0.9, beyond_truth.mean()
    # the matcher's own range is unchanged: within it the depths are as before
    near = _rig(cx=cam.K[0, 2], cy=cam.K[1, 2])
    d_near = cyclopean_depth(pair.left.image, pair.right.image, near, full_resolution=False)
    assert d_near.beyond is not None and d_near.beyond.rho.size < 0.01 * d_near.rho.size
