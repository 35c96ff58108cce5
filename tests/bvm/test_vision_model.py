"""The vision sensor model: closed form on a ray, the papers' simulation, column pooling,
ignored pixels, a whole frame through the filter."""

import itertools
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.integrate import quad

from impep.bvm import Grid, OccupancyFilter, VisionModel

DEG = math.pi / 180
GRID = Grid(10, 1.0, 2.5, 1 * DEG, 2 * DEG)


def depth_map(theta, phi, rho, sigma, conf=1.0):
    arr = [np.atleast_2d(np.asarray(x, float)) for x in (theta, phi, rho, sigma, conf)]
    arr = np.broadcast_arrays(*arr)
    return SimpleNamespace(theta=arr[0], phi=arr[1], rho=arr[2], sigma_rho=arr[3],
                           confidence=arr[4])


def column(grid, theta, phi):
    return int(grid.theta_index(theta)), int(grid.phi_index(phi))


@pytest.mark.parametrize("rho, sigma_rho", [(1.5, 0.02), (1.03, 0.01), (2.2, 0.3), (3.0, 0.05)])
def test_single_ray_equals_the_closed_form(rho, sigma_rho):
    m = VisionModel(GRID)
    th, ph = 0.3, -0.2
    l1, l0 = m(depth_map(th, ph, rho, sigma_rho))
    i, j = column(GRID, th, ph)
    z = None if rho > GRID.rho_max else float(GRID.log_index(rho))
    occ, free = m.ray_likelihoods(z, sigma_rho / (rho * GRID.log_base))
    assert np.allclose(l1[:, i, j], np.log(occ), atol=5e-5)
    assert np.allclose(l0[:, i, j], np.log(free), atol=5e-5)
    mask = np.ones(GRID.shape[1:], bool)
    mask[i, j] = False
    assert not l1[:, mask].any() and not l0[:, mask].any()        # 0 elsewhere
    assert m.last_pixels_used == 1


def test_occlusion_formula_by_enumerating_every_configuration():
    """P(Z | O_c) of the closed form = marginal over all 2^N independent configurations,
    the first occupied cell producing the reading (P_{N+1} when none is)."""
    g = Grid(6, 1.0, 3.0, 10 * DEG, 10 * DEG)
    m = VisionModel(g, prior=0.3, outlier=0.05)
    for z, s in ((2.4, 0.3), (None, 0.5), (5.9, 1.2)):
        p = m.elementary(z, s)
        occ, free = m.ray_likelihoods(z, s)
        u, n = m.prior, g.n
        for c in range(n):
            tot = {0: 0.0, 1: 0.0}
            for conf in itertools.product((0, 1), repeat=n):
                w = np.prod([u if o else 1 - u for k, o in enumerate(conf) if k != c])
                first = next((k for k, o in enumerate(conf) if o), n)
                tot[conf[c]] += w * p[first]
            assert tot[1] == pytest.approx(occ[c], rel=1e-12)
            assert tot[0] == pytest.approx(free[c], rel=1e-12)


def test_seed_000_simulation_cell_14_of_40():
    """The simulation of Ferreira et al., CogSys 2008: N = 40, ρ 1–11 m, cell 14, both states."""
    g = Grid(40, 1.0, 11.0, 1 * DEG, 2 * DEG)
    m = VisionModel(g, prior=0.1, outlier=0.01)
    sigma, c = 0.5, 14                                   # σ in log-index cells; 1-based cell

    def lik(z, o):
        occ, free = m.ray_likelihoods(z, sigma)
        return (occ if o else free)[c - 1]

    for o in (0, 1):
        # P(Z | O_14) is a distribution over readings: density over z, plus "no detection"
        mass = sum(quad(lambda z: lik(z, o), a, a + 1, limit=100)[0] for a in range(-6, 40))
        assert mass + lik(None, o) == pytest.approx(1.0, abs=2e-4)
    # occupied: the cells beyond C = 14 are occluded and give (almost) no readings
    beyond = {o: sum(quad(lambda z: lik(z, o), a, a + 1)[0] for a in range(16, 40))
              + lik(None, o) for o in (0, 1)}
    assert beyond[1] < 0.02 and beyond[0] > 0.1
    # the reading peaks in cell 14 when it is occupied
    zs = np.linspace(0.5, 39.5, 79)
    assert abs(zs[np.argmax([lik(z, 1) for z in zs])] - (c - 0.5)) <= 1.0
    # inference on a reading from cell 14: occupied there, free in front, prior behind
    post = m.posterior(c - 0.5, sigma)
    assert int(np.argmax(post)) == c - 1 and post[c - 1] > 0.5
    assert np.all(post[: c - 3] < 0.1 * m.prior)
    assert np.allclose(post[c + 2:], m.prior, atol=0.01)
    # and the fast kernel gives the same on that grid
    rho = g.rho_min * g.base ** (c - 0.5)
    l1, l0 = m(depth_map(0.0, 0.0, rho, sigma * rho * g.log_base))
    i, j = column(g, 0.0, 0.0)
    occ, free = m.ray_likelihoods(c - 0.5, sigma)
    assert np.allclose(l1[:, i, j] - l0[:, i, j], np.log(occ / free), atol=1e-4)


def test_many_pixels_in_one_column_count_as_one_reading():
    m = VisionModel(GRID)
    th, ph, rho, s = 0.1, 0.05, 1.6, 0.03
    one = m(depth_map(th, ph, rho, s))
    many = m(depth_map(np.full((15, 20), th), ph, rho, s))       # 300 copies of the pixel
    assert m.last_pixels_used == 300
    assert np.allclose(one[0], many[0], atol=1e-5) and np.allclose(one[1], many[1], atol=1e-5)
    # not ignored: one confident pixel moves the posterior far from the prior
    i, j = column(GRID, th, ph)
    k = int(GRID.rho_index(rho))
    r = one[0][:, i, j] - one[1][:, i, j]
    assert r[k] > math.log(5) and r[k - 2] < -math.log(5)
    # low confidence counts less: κ = Σλ
    weak = m(depth_map(th, ph, rho, s, conf=0.25))
    assert np.allclose(weak[0], 0.25 * one[0], atol=1e-5)
    four_weak = m(depth_map([[th] * 4], ph, rho, s, conf=0.25))
    assert np.allclose(four_weak[0], one[0], atol=1e-5)


def test_pixels_of_one_matching_window_count_as_one_reading():
    """κ = min(Σλ / m, 1) with m the depth map's pixels_per_match: the pixels of one window
    share their errors. A column full of doubtful pixels no longer counts as a confident
    one (with m = 1, 300 pixels of λ 0.03 saturated at a full reading)."""
    m = VisionModel(GRID)
    th, ph, rho, s = 0.1, 0.05, 1.6, 0.03
    one = m(depth_map(th, ph, rho, s))

    def window(n, lam, per_match):
        d = depth_map(np.full((1, n), th), ph, rho, s, conf=lam)
        d.pixels_per_match = per_match
        return d

    np.testing.assert_allclose(m(window(20, 1.0, 20.0))[0], one[0], atol=1e-5)
    doubtful = m(window(300, 0.03, 20.0))
    np.testing.assert_allclose(doubtful[0], 0.45 * one[0], atol=1e-5)   # 9 / 20 of a reading
    np.testing.assert_allclose(m(window(300, 0.03, 1.0))[0], one[0], atol=1e-5)
    # the model's own m, when given, overrides the map's
    own = VisionModel(GRID, pixels_per_reading=1.0)
    np.testing.assert_allclose(own(window(300, 0.03, 20.0))[0], one[0], atol=1e-5)
    with pytest.raises(ValueError, match="pixels_per_match"):
        m(window(3, 1.0, 0.0))


def test_two_surfaces_in_one_column_are_a_mixture():
    m = VisionModel(GRID)
    th, ph, s = -0.4, 0.3, 0.02
    l1, l0 = m(depth_map(th, ph, [[1.2, 2.0]], s))
    i, j = column(GRID, th, ph)
    za, zb = (float(GRID.log_index(r)) for r in (1.2, 2.0))
    sa, sb = (s / (r * GRID.log_base) for r in (1.2, 2.0))
    oa, fa = m.ray_likelihoods(za, sa)
    ob, fb = m.ray_likelihoods(zb, sb)
    assert np.allclose(l1[:, i, j], np.log((oa + ob) / 2), atol=5e-5)
    assert np.allclose(l0[:, i, j], np.log((fa + fb) / 2), atol=5e-5)
    r = l1[:, i, j] - l0[:, i, j]
    assert r[int(GRID.rho_index(1.2))] > 0 and r[int(GRID.rho_index(2.0))] > 0


def test_bad_and_out_of_range_pixels_are_ignored():
    m = VisionModel(GRID, far_as_free=False)
    part = Grid(10, 1.0, 2.5, 1 * DEG, 2 * DEG, theta_min=-30 * DEG, theta_max=30 * DEG)
    mp = VisionModel(part, far_as_free=False)
    bad = depth_map([0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, np.nan, 0.1],
                    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, np.inf, 0.0, 0.0],
                    [np.nan, np.inf, -1.0, 0.5, 1.0, 3.0, 1.5, 1.5, 1.5],
                    [0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.02, 0.0],
                    [1, 1, 1, 1, 1, 1, 1, 1, 1])
    for model in (m, mp):
        l1, l0 = model(bad)
        assert model.last_pixels_used == 0
        assert not l1.any() and not l0.any() and np.isfinite(l1).all()
    good = depth_map(0.1, 0.0, 1.5, 0.02)
    mixed = depth_map(np.concatenate([bad.theta, good.theta], 1),
                      np.concatenate([bad.phi, good.phi], 1),
                      np.concatenate([bad.rho, good.rho], 1),
                      np.concatenate([bad.sigma_rho, good.sigma_rho], 1),
                      np.concatenate([bad.confidence * 0 + 1, good.confidence], 1))
    assert np.array_equal(m(mixed)[0], m(good)[0]) and m.last_pixels_used == 1
    assert np.array_equal(m(depth_map(0.1, 0.0, 1.5, 0.02, conf=np.nan))[0], np.zeros(GRID.shape))
    out = mp(depth_map(40 * DEG, 0.0, 1.5, 0.02))                  # outside the partial grid
    assert not out[0].any() and mp.last_pixels_used == 0
    far = VisionModel(GRID, max_range=2.0)(depth_map(0.1, 0.0, 2.2, 0.02))
    assert not far[0].any()


def test_beyond_the_map_is_no_detection_the_column_is_free():
    m = VisionModel(GRID)                                         # far_as_free by default
    l1, l0 = m(depth_map(0.1, 0.0, 8.0, 0.05))
    i, j = column(GRID, 0.1, 0.0)
    assert np.all(l1[:, i, j] - l0[:, i, j] < -1.0)


def test_clear_lines_of_sight_past_the_map_free_their_columns():
    # a pixel with no depth whose line of sight is clear up to past ρmax (the matcher's far
    # edge, impep.vision.CyclopeanDepth.beyond) is a "no detection" reading of its column
    m = VisionModel(GRID)
    none = depth_map(np.nan, np.nan, np.nan, np.nan, 0.0)
    i, j = column(GRID, 0.1, 0.0)
    l1, l0 = m(SimpleNamespace(**vars(none), beyond=depth_map(0.1, 0.0, 4.6, 0.05)))
    assert np.all(l1[:, i, j] - l0[:, i, j] < -1.0)
    # pooled with the column's pixel that sees a surface, both count
    surf = depth_map(0.1, 0.0, 1.5, 0.02)
    l1s, l0s = m(surf)
    l1b, l0b = m(SimpleNamespace(**vars(surf), beyond=depth_map(0.1, 0.0, 4.6, 0.05)))
    k = int(GRID.rho_index(1.5))
    assert 0 < (l1b - l0b)[k, i, j] < (l1s - l0s)[k, i, j]
    # clear only up to within the map: that says nothing about the cells past it, ignored
    l1n, l0n = m(SimpleNamespace(**vars(none), beyond=depth_map(0.1, 0.0, 2.0, 0.05)))
    assert not l1n.any() and not l0n.any()


def test_errors_name_the_problem():
    with pytest.raises(TypeError, match="sigma_rho"):
        VisionModel(GRID)(SimpleNamespace(theta=np.zeros(2), phi=np.zeros(2), rho=np.zeros(2),
                                          confidence=np.zeros(2)))
    with pytest.raises(ValueError, match="shape"):
        VisionModel(GRID)(SimpleNamespace(theta=np.zeros(2), phi=np.zeros(3), rho=np.zeros(2),
                                          sigma_rho=np.zeros(2), confidence=np.zeros(2)))
    with pytest.raises(ValueError, match="outlier"):
        VisionModel(GRID, outlier=1.5)


def far_prior(filt, steps):
    """Occupancy of a cell that got no evidence for ``steps`` steps (the transition ε)."""
    p = filt.prior
    for _ in range(steps):
        p = p * (1 - filt.epsilon) + (1 - p) * filt.epsilon
    return p


def test_a_frame_of_a_wall_maps_through_the_filter():
    """A 160 × 120 view of a fronto-parallel wall at 1.8 m: after a few frames the wall's
    cells are occupied, the cells in front free and the cells behind near the prior."""
    f_px, w, h = 175.0, 160, 120
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    x, y, z = u / f_px, -v / f_px, np.ones_like(u)
    norm = np.sqrt(x * x + y * y + 1)
    depth = 1.8                                                   # wall at Z = 1.8 m
    rho = depth * norm
    theta = np.arctan2(x, z)
    phi = np.arctan2(y, np.hypot(x, z))
    frame = SimpleNamespace(theta=theta, phi=phi, rho=rho, sigma_rho=0.004 * rho ** 2,
                            confidence=np.full(rho.shape, 0.9))
    g = Grid(10, 1.0, 2.5, 2 * DEG, 2 * DEG)
    model = VisionModel(g)
    filt = OccupancyFilter(g, motions=1)
    for _ in range(4):
        filt.step(*model(frame))
    occ = filt.occupancy()
    i, j = column(g, 0.0, 0.0)
    k = int(g.rho_index(1.8))
    assert occ[k, i, j] > 0.9
    assert np.all(occ[:k - 1, i, j] < 0.02)
    assert np.allclose(occ[k + 2:, i, j], far_prior(filt, 4), atol=0.05)
    seen = (np.abs(g.theta_centres()) < 20 * DEG)[:, None] & (np.abs(g.phi_centres())
                                                               < 15 * DEG)[None, :]
    assert (occ.max(axis=0)[seen] > 0.5).mean() > 0.9
    unseen = np.abs(g.theta_centres()) > 60 * DEG
    far = occ[:, unseen]                    # unobserved: only the transition ε acted on them
    assert np.ptp(far) < 1e-6 and far.max() < 0.2


def test_a_model_used_frame_after_frame_gives_each_frame_what_a_fresh_one_does():
    """The model clears only the columns a frame wrote: a frame after another (and after
    one that failed half way) must see none of it."""
    rng = np.random.default_rng(5)

    def frame(n):
        return depth_map(rng.uniform(-20, 20, n) * DEG, rng.uniform(-10, 10, n) * DEG,
                         rng.uniform(1.0, 3.0, n), rng.uniform(0.01, 0.3, n),
                         rng.uniform(0.2, 1.0, n))

    frames = [frame(3000), frame(50), frame(0), frame(800)]
    reused = VisionModel(GRID)
    for k, d in enumerate(frames):
        if k == 2:   # a frame that fails between accumulating and finishing
            bad = frame(400)
            bad.pixels_per_match = -1.0
            with pytest.raises(ValueError, match="pixels_per_match"):
                reused(bad)
        got, want = reused(d), VisionModel(GRID)(d)
        for a, b in zip(got, want):
            np.testing.assert_array_equal(a, b)
