"""The Bayesian occupancy filter: the kernels against the equations (memory and uniform
models), normalisation, static convergence, motion inference, the working memory (a static
object persists out of view, a moving one is carried by its motion, a cell seen free clears),
egomotion shift, errors."""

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
    """The uniform model written out with loops: state (n, nT, nP, 2, V) → new state."""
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


def reference_step_memory(state, ll1, ll0, motions, eps, mix, prior, wrap, pi):
    """The memory model written out with loops (docs/bvm.md): state (n, nT, nP, 2, V) → new
    state. Nothing moving enters from outside the grid (the prior holds no motion)."""
    n, nt, npf, _, nv = state.shape
    rest = int(np.flatnonzero((motions == 0).all(axis=1))[0])
    out = np.empty_like(state, dtype=float)
    for k in range(n):
        for i in range(nt):
            for j in range(npf):
                F, S = state[k, i, j, 0, rest], state[k, i, j, 1, rest]
                leaving = sum(state[k, i, j, 1, v] for v in range(nv) if v != rest)
                arriving = np.zeros(nv)
                for v, (dk, di, dj) in enumerate(motions):
                    if v == rest:
                        continue
                    ak, ai, aj = k - dk, i - di, j - dj
                    if wrap:
                        ai %= nt
                    inside = 0 <= ak < n and 0 <= ai < nt and 0 <= aj < npf
                    arriving[v] = state[ak, ai, aj, 1, v] if inside else 1e-30
                born = eps * F + prior * leaving
                # new occupancy is moving where the cells are seen, static where not
                seen = ll1[k, i, j] != ll0[k, i, j] and pi[rest] < 1
                alpha = np.zeros((2, nv))
                alpha[0, rest] = (1 - eps) * F + eps * (S + arriving.sum()) \
                    + (1 - prior) * leaving
                alpha[1] = (1 - eps) * arriving + (pi / (1 - pi[rest]) * born if seen else 0.0)
                alpha[1, rest] = (1 - eps) * S + (0.0 if seen else 1.0) * born
                moving = alpha[1].sum() - alpha[1, rest]
                mixed = (1 - mix) * alpha[1] + mix * pi * moving
                mixed[rest] = alpha[1, rest] + mix * pi[rest] * moving
                alpha[1] = mixed
                lik = np.exp(np.array([ll0[k, i, j], ll1[k, i, j]]))
                beta = alpha * lik[:, None]
                beta /= beta.sum()
                out[k, i, j] = np.maximum(beta, 1e-30)
    return out


WIDE = np.array([[0, 0, 0], [0, 2, -1], [1, -1, 0]])       # |di| > 1: double-buffered


@pytest.mark.parametrize("model", ["memory", "uniform"])
@pytest.mark.parametrize("wrap, motions", [(True, 27), (False, 27), (True, 9), (True, 7),
                                           (False, WIDE)])
def test_kernel_equals_the_equations(wrap, motions, model):
    g = small_grid(wrap)
    f = OccupancyFilter(g, motions=motions, epsilon=0.05, motion_mix=0.1, prior=0.2,
                        model=model, memory_s=1.0, motion_prior=(0.7, 0.3))
    rng = np.random.default_rng(1)
    ref = f.state.astype(float)
    for _ in range(3):
        ll1 = rng.normal(0, 2, g.shape).astype(np.float32)
        ll0 = rng.normal(0, 2, g.shape).astype(np.float32)
        blind = rng.random(g.shape) < 0.3                # cells with no evidence
        ll1[blind] = ll0[blind] = 0.0
        if model == "uniform":
            ref = reference_step(ref, ll1, ll0, f.motions, 0.05, 0.1, 0.2, g.wraps_theta)
        else:
            ref = reference_step_memory(ref, ll1, ll0, f.motions, f.epsilon, 0.1, 0.2,
                                        g.wraps_theta, f.motion_prior.astype(float))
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


def test_the_uniform_model_forgets_within_a_few_steps():
    g = small_grid()
    f = OccupancyFilter(g, epsilon=0.05, model="uniform")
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
    prior_joint = f.prior_joint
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
    assert f.model == "memory" and f.memory_s == BvmConfig().memory
    assert f.epsilon == pytest.approx((1 - math.exp(-0.1 / BvmConfig().memory)) / 3)
    assert f.prior == BvmConfig().prior_occupancy
    assert OccupancyFilter.from_config(BvmConfig(n=3, model="uniform")).epsilon == \
        BvmConfig().epsilon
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
    with pytest.raises(ValueError, match="memory_s"):
        OccupancyFilter(g, memory_s=0.0)
    with pytest.raises(ValueError, match="model"):
        OccupancyFilter(g, model="static")
    for bad in ((0.5, 0.6), (-0.1, 1.1), (0.0, 1.0), (0.5, 0.25, 0.25)):
        with pytest.raises(ValueError, match="motion_prior"):
            OccupancyFilter(g, motion_prior=bad)
    with pytest.raises(ValueError, match="rest motion"):
        OccupancyFilter(g, motions=np.array([[0, 1, 0], [0, -1, 0]]))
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
    f = OccupancyFilter(g, epsilon=0.05, motion_mix=0.1, prior=0.2, model="uniform")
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


# ------------------------------------------------------------------------------------------
# the working memory (default model, τ = 30 s at 10 Hz)

def surface(g, cells_theta, cells_phi, k, strength=4.0):
    """Evidence of a surface at distance cell k over the given columns, free in front of it
    and along every other column; nothing behind it (occluded)."""
    ll1 = np.full(g.shape, -strength, np.float32)
    ll0 = np.zeros(g.shape, np.float32)
    for i in cells_theta:
        for j in cells_phi:
            ll1[k, i, j] = strength
            ll1[k + 1:, i, j] = 0.0
    return ll1, ll0


def test_a_static_object_out_of_view_is_remembered_with_the_time_constant():
    g = Grid(6, 1.0, 3.0, 5 * DEG, 10 * DEG)                          # (6, 72, 18)
    f = OccupancyFilter(g, memory_s=30.0, step_s=0.1)
    obj = (3, slice(30, 34), slice(8, 11))
    ev = surface(g, range(30, 34), range(8, 11), 3)
    for _ in range(30):                                               # seen 3 s at 10 Hz
        f.step(*ev)
    p0 = float(f.occupancy()[obj].min())
    assert p0 > 0.99
    for _ in range(100):                                              # 10 s without evidence
        f.step()
    p10 = float(f.occupancy()[obj].min())
    assert p10 > 0.75
    # never towards 1/2 faster than τ: P − 1/2 decays by at most e^(−t/τ)
    assert p10 - 0.5 >= (p0 - 0.5) * math.exp(-10.0 / 30.0) - 1e-3
    for _ in range(200):
        f.step()
    assert float(f.occupancy()[obj].min()) > 0.5                      # and after 30 s
    # the free space around it drifts no faster either
    occ = f.occupancy()
    assert occ[0].max() < 0.5


def test_an_unobserved_cell_is_one_with_no_evidence():
    g = small_grid()
    twins = OccupancyFilter(g), OccupancyFilter(g)
    for f in twins:
        for _ in range(20):
            f.step(*evidence(g, [(3, 5, 2)]))
    ll1, ll0 = evidence(g, [(3, 5, 2)])
    ll1[3, 5, 2] = ll0[3, 5, 2] = 0.0                                 # no evidence there
    before = twins[0].occupancy()[3, 5, 2]
    twins[0].step(ll1, ll0)
    assert twins[0].occupancy()[3, 5, 2] == pytest.approx(before, abs=0.01)
    seen = ll1.copy()
    seen[3, 5, 2] = -3.0                                              # seen free
    twins[1].step(seen, ll0)

    def logit(p):
        return math.log(p / (1 - p))
    # the evidence moves the log-odds by its own amount, on top of the same prediction
    assert logit(twins[1].occupancy()[3, 5, 2]) == pytest.approx(
        logit(twins[0].occupancy()[3, 5, 2]) - 3.0, abs=0.05)


def test_a_cell_seen_free_after_occupied_clears_within_five_steps():
    g = small_grid()
    f = OccupancyFilter(g)
    for _ in range(30):
        f.step(*evidence(g, [(3, 5, 2)]))
    assert f.occupancy()[3, 5, 2] > 0.99
    trace = []
    for _ in range(5):
        f.step(*evidence(g, []))                                      # the object left
        trace.append(float(f.occupancy()[3, 5, 2]))
    assert trace[-1] < 0.25, trace


def test_a_moving_object_unobserved_for_a_step_is_predicted_one_cell_ahead():
    g = Grid(8, 1.0, 3.0, 2 * DEG, 10 * DEG)                          # (8, 180, 18)
    f = OccupancyFilter(g)
    k, j = 4, range(8, 11)
    i = 40
    for _ in range(12):                                               # one azimuth cell a step
        f.step(*surface(g, range(i, i + 3), j, k))
        i += 1
    seen = f.occupancy()[k, :, 9].copy()
    md = f.motion_distribution(occupied=True)[k, i - 1:i + 2, 9].sum(0)   # its three cells
    assert tuple(f.motions[md.argmax()]) == (0, 1, 0)                # its motion is learnt
    f.step()                                                          # unobserved
    pred = f.occupancy()[k, :, 9]
    assert int(np.argmax(seen)) + 1 == int(np.argmax(pred)) or \
        pred[i] > pred[i - 3]                                         # the front moved on
    front = np.flatnonzero(pred > 0.5 * pred.max())
    back = np.flatnonzero(seen > 0.5 * seen.max())
    assert front.mean() - back.mean() == pytest.approx(1.0, abs=0.5)


def test_the_memory_model_keeps_every_state_normalised_and_the_free_space_still():
    g = small_grid()
    f = OccupancyFilter(g)
    rng = np.random.default_rng(9)
    for _ in range(20):
        f.step(rng.normal(0, 4, g.shape), rng.normal(0, 4, g.shape))
    s = f.state
    assert np.allclose(s.sum(axis=(-1, -2)), 1.0, atol=1e-5)
    rest = f.rest
    free_moving = np.delete(s[..., 0, :], rest, axis=-1)
    assert free_moving.max() <= 1e-29                                 # free space has no motion


@pytest.mark.parametrize("text, key, allowed", [
    ("[bvm]\nmemory_s = 0\n", "bvm.memory_s", "seconds > 0"),
    ("[bvm]\nmemory_s = -30\n", "bvm.memory_s", "seconds > 0"),
    ("[bvm]\nmotion_prior = [0.5, 0.6]\n", "bvm.motion_prior", "summing to 1"),
    ("[bvm]\nmotion_prior = [1.2, -0.2]\n", "bvm.motion_prior", ">= 0"),
    ("[bvm]\nmotion_prior = [0.0, 1.0]\n", "bvm.motion_prior", "P(rest)"),
    ("[bvm]\nmotion_prior = [0.2, 0.3, 0.5]\n", "bvm.motion_prior", "one per motion"),
])
def test_bad_memory_keys_are_one_line_naming_file_and_key_exit_2(tmp_path, text, key, allowed):
    import subprocess
    import sys
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    proc = subprocess.run([sys.executable, "-m", "impep.cli.run", "--config", str(bad),
                           "--check"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert str(bad) in lines[0] and key in lines[0] and allowed in lines[0], lines[0]
