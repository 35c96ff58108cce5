"""The Bayesian occupancy filter: the kernel against the equations, normalisation, static
convergence, motion inference, egomotion shift, errors."""

import math

import numpy as np
import pytest

from impep.bvm import Grid, OccupancyFilter, motion_set
from impep.config import BvmConfig

DEG = math.pi / 180


def small_grid(wrap=True):
    if wrap:
        return Grid(6, 1.0, 3.0, 30 * DEG, 30 * DEG)                     # (6, 12, 6)
    return Grid(6, 1.0, 3.0, 15 * DEG, 30 * DEG, theta_min=-60 * DEG, theta_max=60 * DEG)


def reference_step(state, ll1, ll0, motions, eps, mix, prior, wrap):
    """docs/design.md's filter step written out with loops: state (n, nT, nP, 2, V) → new state."""
    n, nt, npf, _, nv = state.shape
    out = np.empty_like(state, dtype=float)
    T = np.array([[1 - eps, eps], [eps, 1 - eps]])            # T[o, o'] = P(o | o')
    pri = np.array([1 - prior, prior]) / nv
    for k in range(n):
        for i in range(nt):
            for j in range(npf):
                alpha = np.empty((2, nv))
                for v, (dk, di, dj) in enumerate(motions):
                    ak, ai, aj = k - dk, i - di, j - dj
                    if wrap:
                        ai %= nt
                    inside = 0 <= ak < n and 0 <= ai < nt and 0 <= aj < npf
                    prev = state[ak, ai, aj, :, v] if inside else pri
                    alpha[:, v] = T @ prev
                alpha = (1 - mix) * alpha + mix * alpha.sum(axis=1, keepdims=True) / nv
                lik = np.exp(np.array([ll0[k, i, j], ll1[k, i, j]]))
                beta = alpha * lik[:, None]
                out[k, i, j] = beta / beta.sum()
    return out


@pytest.mark.parametrize("wrap, motions", [(True, 27), (False, 27), (True, 9), (True, 7),
                                           (False, np.array([[0, 0, 0], [0, 2, -1], [1, -1, 0]]))])
def test_kernel_equals_the_equations(wrap, motions):
    g = small_grid(wrap)
    f = OccupancyFilter(g, motions=motions, epsilon=0.05, motion_mix=0.1, prior=0.2)
    rng = np.random.default_rng(1)
    ref = f.state.astype(float)
    for _ in range(3):
        ll1 = rng.normal(0, 2, g.shape).astype(np.float32)
        ll0 = rng.normal(0, 2, g.shape).astype(np.float32)
        ref = reference_step(ref, ll1, ll0, f.motions, 0.05, 0.1, 0.2, g.wraps_theta)
        f.step(ll1, ll0)
        assert np.allclose(f.state, ref, atol=2e-6)
    assert f.steps == 3


@pytest.mark.parametrize("motions", [1, 7, 9, 27])
def test_probabilities_stay_normalised(motions):
    g = small_grid()
    f = OccupancyFilter(g, motions=motions)
    rng = np.random.default_rng(2)
    for _ in range(20):
        f.step(rng.normal(0, 8, g.shape), rng.normal(0, 8, g.shape))  # strong, float64 input
    s = f.state
    assert s.shape == g.shape + (2, motions)
    assert np.all(s >= 0)
    assert np.allclose(s.sum(axis=(-1, -2)), 1.0, atol=1e-5)
    occ = f.occupancy()
    assert np.allclose(occ, s[..., 1, :].sum(-1), atol=1e-6)
    md = f.motion_distribution()
    assert np.allclose(md.sum(-1), 1.0, atol=1e-5)
    assert np.allclose(f.motion_distribution(occupied=True).sum(-1), 1.0, atol=1e-5)


def evidence(g, occupied_cells, strength=3.0):
    """Log-likelihoods: the listed cells look occupied, every other cell looks free."""
    ll1 = np.full(g.shape, -strength / 2, np.float32)
    ll0 = np.zeros(g.shape, np.float32)
    for c in occupied_cells:
        ll1[c] = strength
    return ll1, ll0


def test_static_scene_converges():
    g = small_grid()
    f = OccupancyFilter(g)
    cell = (3, 5, 2)
    history = []
    for _ in range(30):
        f.step(*evidence(g, [cell]))
        history.append(f.occupancy().copy())
    occ = history[-1]
    assert occ[cell] > 0.95
    others = np.delete(occ.ravel(), np.ravel_multi_index(cell, g.shape))
    assert others.max() < 0.05
    assert np.abs(history[-1] - history[-2]).max() < 1e-3          # converged, not drifting
    md = f.motion_distribution(occupied=True)[cell]
    rest = int(np.flatnonzero((f.motions == 0).all(axis=1))[0])
    assert md.argmax() == rest and md[rest] > 0.5                  # a static object rests


def test_without_observations_the_memory_fades():
    g = small_grid()
    f = OccupancyFilter(g, epsilon=0.05)
    for _ in range(5):
        f.step(*evidence(g, [(2, 2, 2)]))
    trace = [f.occupancy()[2, 2, 2]]
    for _ in range(100):
        f.step()                                    # prediction only
        trace.append(f.occupancy()[2, 2, 2])
    after = f.occupancy()
    assert trace[0] > 0.9
    assert trace[1] < trace[0] and max(trace[1:]) < 0.5   # the evidence decays (the object
    # may have moved anywhere: its mass spreads over the antecedents' neighbours)
    assert after.max() - after.min() < 0.05         # and the map forgets where it was
    assert np.allclose(f.state.sum(axis=(-1, -2)), 1.0, atol=1e-5)


@pytest.mark.parametrize("true_motion", [(0, 1, 0), (0, -1, 0), (1, 0, 0), (0, 1, 1)])
def test_moving_object_motion_distribution_peaks_on_the_true_motion(true_motion):
    g = Grid(8, 1.0, 3.0, 10 * DEG, 20 * DEG)                          # (8, 36, 9), wraps
    f = OccupancyFilter(g)
    dk, di, dj = true_motion
    pos = np.array([1, 10, 2])
    steps_to_peak = None
    for t in range(6):
        cell = (int(pos[0]), int(pos[1]) % g.n_theta, int(pos[2]))
        f.step(*evidence(g, [cell], strength=4.0))
        md = f.motion_distribution()[cell]
        if steps_to_peak is None and tuple(f.motions[md.argmax()]) == true_motion:
            steps_to_peak = t + 1
        pos += (dk, di, dj)
    assert steps_to_peak is not None and steps_to_peak <= 4
    md_occ = f.motion_distribution(occupied=True)[cell]
    assert tuple(f.motions[md_occ.argmax()]) == true_motion
    assert md_occ.max() > 0.5
    assert f.occupancy()[cell] > 0.9


def test_egomotion_whole_cells_are_exact():
    g = small_grid()
    f = OccupancyFilter(g)
    rng = np.random.default_rng(3)
    for _ in range(3):
        f.step(rng.normal(0, 2, g.shape), rng.normal(0, 2, g.shape))
    before = f.state.copy()
    assert f.shift(2 * g.dtheta, 0.0) == (2, 0)
    assert np.array_equal(f.state, np.roll(before, 2, axis=1))       # θ wraps, exactly
    assert f.remainder == pytest.approx((0.0, 0.0), abs=1e-12)
    assert f.shift(0.0, -g.dphi) == (0, -1)
    expect = np.roll(before, 2, axis=1)
    prior_joint = np.array([1 - f.prior, f.prior], np.float32)[:, None] / f.n_motions
    assert np.array_equal(f.state[:, :, :-1], expect[:, :, 1:])
    assert np.allclose(f.state[:, :, -1], prior_joint)               # φ filled with the prior
    # a full turn is the identity
    f2 = OccupancyFilter(g)
    f2.step(rng.normal(0, 2, g.shape), rng.normal(0, 2, g.shape))
    s = f2.state.copy()
    f2.shift(2 * math.pi)
    assert np.array_equal(f2.state, s)


def test_egomotion_carries_the_sub_cell_remainder():
    g = small_grid()
    f = OccupancyFilter(g)
    f.step(*evidence(g, [(1, 0, 2)]))
    moved = 0
    for n in range(1, 11):
        di, _ = f.shift(0.4 * g.dtheta)
        moved += di
        assert moved == math.floor(0.4 * n + 0.5 + 1e-9)              # never lost, never doubled
        assert abs(f.remainder[0]) <= g.dtheta / 2 + 1e-12
        assert moved * g.dtheta + f.remainder[0] == pytest.approx(0.4 * n * g.dtheta)
    assert moved == 4
    assert f.occupancy()[1, 4, 2] == pytest.approx(f.occupancy().max())
    # rotate_head is the opposite shift
    f.rotate_head(g.dtheta + f.remainder[0])
    assert f.occupancy()[1, 3, 2] == pytest.approx(f.occupancy().max())


def test_partial_azimuth_range_fills_with_the_prior():
    g = small_grid(wrap=False)
    f = OccupancyFilter(g)
    f.step(*evidence(g, [(2, 7, 3)]))
    before = f.state.copy()
    f.shift(-3 * g.dtheta)
    assert np.array_equal(f.state[:, :-3], before[:, 3:])
    assert np.allclose(f.state[:, -3:, :, 1, :].sum(-1), f.prior, atol=1e-7)


def test_reset_and_config():
    f = OccupancyFilter.from_config(BvmConfig(n=3))
    assert f.n_motions == 27 and f.grid.shape == (3, 360, 90)
    assert f.epsilon == BvmConfig().epsilon and f.prior == BvmConfig().prior_occupancy
    f.step(*evidence(f.grid, [(1, 100, 40)]))
    f.shift(0.3)
    f.reset()
    assert np.allclose(f.occupancy(), f.prior) and f.steps == 0 and f.remainder == (0.0, 0.0)
    assert f.state.dtype == np.float32


def test_bad_input_is_refused_and_leaves_the_map_alone():
    g = small_grid()
    f = OccupancyFilter(g)
    f.step(*evidence(g, [(1, 1, 1)]))
    s = f.state.copy()
    with pytest.raises(ValueError, match="grid's shape"):
        f.step(np.zeros((2, 2, 2)), np.zeros(g.shape))
    bad = np.zeros(g.shape)
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        f.step(bad, np.zeros(g.shape))
    assert np.array_equal(f.state, s)
    with pytest.raises(ValueError, match="epsilon"):
        OccupancyFilter(g, epsilon=0.0)
    with pytest.raises(ValueError, match="motions"):
        OccupancyFilter(g, motions=5)
    with pytest.raises(ValueError, match="distinct"):
        motion_set(np.array([[0, 0, 0], [0, 0, 0]]))
    with pytest.raises(ValueError, match="finite"):
        f.shift(float("nan"))


def test_a_pan_relabels_the_rows_exactly():
    g = small_grid()
    rng = np.random.default_rng(5)
    a, b = OccupancyFilter(g), OccupancyFilter(g)
    for f in (a, b):
        f.step(*evidence(g, [(2, 3, 1), (4, 9, 4)]))
    l1, l0 = rng.normal(0, 2, g.shape), rng.normal(0, 2, g.shape)
    a.shift(3 * g.dtheta)
    a.step(l1, l0)                         # stepped with its rows rotated
    b.shift(3 * g.dtheta)
    _ = b.state                            # rows put back in grid order on reading
    b.step(l1, l0)
    assert a.rotated_buffer[1] != 0 and b.rotated_buffer[1] == 0
    # every output is in grid order whatever the rotation
    assert np.allclose(a.occupancy(), b.occupancy(), atol=1e-7)
    assert np.allclose(a.motion_distribution(), b.motion_distribution(), atol=1e-6)
    ea, oa = (x.copy() for x in a.marginals())
    eb, ob = b.marginals()
    assert np.allclose(ea, eb, atol=1e-6) and np.allclose(oa, ob, atol=1e-7)
    assert np.allclose(a.state, b.state, atol=1e-7)
    assert a.shift(-g.dtheta) == (-1, 0)
    raw = a.buffer                         # internal layout, rows in grid order
    assert np.array_equal(raw.transpose(3, 0, 4, 2, 1), np.roll(b.state, -1, axis=1))
    assert np.array_equal(a.occupancy(), np.roll(b.occupancy(), -1, axis=1))


def test_fused_marginals_equal_the_separate_pass_and_the_exact_sums():
    g = small_grid()
    rng = np.random.default_rng(8)
    fused = OccupancyFilter(g, fused_entropy=True)
    occ_only, plain = OccupancyFilter(g), OccupancyFilter(g, marginals=False)
    for k in range(3):
        l1, l0 = rng.normal(0, 2, g.shape), rng.normal(0, 2, g.shape)
        for f in (fused, occ_only, plain):
            f.rotate_head(2 * g.dtheta)     # rows rotated: the outputs still in grid order
            f.step(l1, l0)
    assert fused._stats_wanted() == 2 and occ_only._stats_wanted() == 1
    occ_o = occ_only.occupancy(copy=False)                     # summed by the step
    assert occ_only.occupancy(copy=False) is occ_o             # not summed again
    ent_f, occ_f = (x.copy() for x in fused.marginals())     # summed by the step
    ent_p, occ_p = plain.marginals()                           # a separate pass
    np.testing.assert_allclose(ent_f, ent_p, atol=1e-6)
    np.testing.assert_allclose(occ_f, occ_p, atol=1e-7)
    np.testing.assert_allclose(occ_o, occ_p, atol=1e-7)
    np.testing.assert_allclose(occ_only.marginals()[0], ent_p, atol=1e-6)
    p = fused.state.astype(np.float64)
    exact = -(p * np.log(p)).sum(axis=(3, 4))
    # the bit-level log is accurate to 1.9e-5 in log2: 1.3e-5 nats per unit of probability
    assert np.abs(ent_f - exact).max() < 5e-5
    np.testing.assert_allclose(occ_f, p[..., 1, :].sum(-1), atol=1e-6)
    # a tilt moves the data: the marginals are recomputed, not stale
    fused.rotate_head(0.0, 3 * g.dphi)
    ent_t, occ_t = fused.marginals()
    np.testing.assert_allclose(occ_t, fused.occupancy(), atol=1e-7)
    assert not np.allclose(occ_t, occ_f)


@pytest.mark.parametrize("n_theta, wrap", [(1, True), (3, True), (1, False)])
def test_tiny_azimuth_ranges_follow_the_equations(n_theta, wrap):
    span = 2 * math.pi if wrap else math.pi / 6
    g = Grid(3, 1.0, 2.0, span / n_theta, math.pi / 3, theta_min=-math.pi if wrap else 0.0,
             theta_max=-math.pi + span if wrap else span)
    f = OccupancyFilter(g, epsilon=0.05, motion_mix=0.1, prior=0.2)
    rng = np.random.default_rng(4)
    ref = f.state.astype(float)
    for _ in range(3):
        ll1, ll0 = rng.normal(0, 2, g.shape), rng.normal(0, 2, g.shape)
        ref = reference_step(ref, ll1, ll0, f.motions, 0.05, 0.1, 0.2, g.wraps_theta)
        f.step(ll1, ll0)
    assert np.allclose(f.state, ref, atol=2e-6)


def test_the_kernels_exp_is_float32_accurate():
    from impep.bvm import filter_kernels as kernels
    t = np.concatenate([-np.geomspace(1e-8, 87.0, 20001), [0.0, -0.0, -90.0, -1e4, -np.inf]])
    x = t.astype(np.float32)
    kernels.exp_neg_run(x, np.empty(x.size, np.int32))
    exact = np.exp(t.astype(np.float32).astype(np.float64))
    ok = t >= -87.0
    # the polynomial's 2.3e-7, plus the rounding of t·log2(e) in float32, which grows with |t|
    rel = np.abs(x[ok] / exact[ok] - 1.0)
    assert np.all(rel <= 4e-7 + 1.5e-7 * np.abs(t[ok])), rel.max()
    # below 2^-126 the result is ~1e-38: zero as far as the filter's likelihood ratio goes
    assert np.all((x[~ok] >= 0) & (x[~ok] < 2e-38))
