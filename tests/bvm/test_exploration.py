"""Entropy-based exploration: entropy, frontier, utility and the gaze choice (ICIAR 2008 eq. 1)."""

import math

import numpy as np
import pytest

from impep.bvm import Grid, OccupancyFilter
from impep.bvm.exploration import Explorer, GazeChooser

DEG = math.pi / 180
LIMITS = ((-159 * DEG, 159 * DEG), (-46 * DEG, 31 * DEG))


@pytest.fixture(scope="module")
def grid():
    return Grid(10, 1.0, 2.5, 2 * DEG, 4 * DEG)     # 10 x 180 x 45: quick, same code


def evidence(grid, k, theta, phi, strength=4.0, half=(3, 2)):
    l1 = np.zeros(grid.shape, np.float32)
    i, j = int(grid.theta_index(theta)), int(grid.phi_index(phi))
    l1[k, i - half[0]:i + half[0] + 1, j - half[1]:j + half[1] + 1] = strength
    return l1, np.zeros_like(l1), (i, j)


def test_entropy_matches_the_exact_sum(grid):
    f = OccupancyFilter(grid, motions=27)
    l1, l0, _ = evidence(grid, 5, 20 * DEG, 0.0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        f.step(l1 + rng.normal(0, 0.5, grid.shape).astype(np.float32), l0)
    m = Explorer(grid).evaluate(f)
    p = f.state.astype(np.float64)
    exact = -(p * np.log(np.where(p > 0, p, 1.0))).sum(axis=(3, 4))
    # the vectorised log is accurate to 1.9e-5 in log2: 1.3e-5 nats per unit of probability
    assert np.abs(m.entropy - exact).max() < 5e-5
    assert np.allclose(m.occupancy, f.occupancy(), atol=1e-6)


def test_frontier_is_the_cell_before_the_first_occupied(grid):
    f = OccupancyFilter(grid)
    l1, l0, (i, j) = evidence(grid, 5, 20 * DEG, 0.0)
    near, _, (i2, j2) = evidence(grid, 0, -60 * DEG, 0.0, half=(0, 0))
    for _ in range(3):
        f.step(l1 + near, l0)
    m = Explorer(grid).evaluate(f)
    assert m.occupancy[5, i, j] > 0.5
    assert m.frontier[i, j] == 4
    assert m.frontier[i2, j2] == -1                    # first cell occupied: no frontier
    assert m.frontier[0, 0] == grid.n - 1              # nothing seen: the edge of the map
    assert np.all(m.utility[m.frontier < 0] == 0)
    assert 0 <= m.utility.min() and 0 < m.utility.max() <= 1.0


@pytest.mark.parametrize("theta_half_range", [math.pi, math.pi / 2])
def test_frontier_only_entropy_gives_the_same_utility(theta_half_range):
    """The live loop's evaluation (entropy only around the frontier, read from the rotated
    buffer) against the whole map's entropy: same frontier, same utility; on a full turn
    after pans (rows relabelled) and on a partial turn (no wrap)."""
    g = Grid(10, 1.0, 2.5, 2 * DEG, 4 * DEG, theta_min=-theta_half_range,
             theta_max=theta_half_range)
    plain = OccupancyFilter(g)
    fused = OccupancyFilter(g, frontier_threshold=0.5)    # the step finds the frontier terms
    rng = np.random.default_rng(3)
    l1, l0, _ = evidence(g, 5, 20 * DEG, 0.0)
    near, _, _ = evidence(g, 0, -60 * DEG, 8 * DEG, half=(1, 1))
    mid, _, _ = evidence(g, 2, 40 * DEG, -12 * DEG, half=(2, 1))
    for step in range(4):
        z = l1 + near + mid + rng.normal(0, 0.3, g.shape).astype(np.float32)
        for f in (plain, fused):
            f.rotate_head(5 * DEG if step % 2 else 0.0)    # pans: rows relabelled
            f.step(z, l0)
    assert plain.frontier_terms(0.5) is None and fused.frontier_terms(0.4) is None
    assert fused.frontier_terms(0.5) is not None
    full = Explorer(g).evaluate(plain)
    assert set(np.unique(full.frontier)) >= {-1, 1, 4, g.n - 1}    # varied frontiers
    for f in (plain, fused):
        part = Explorer(g).evaluate(f, full_entropy=False)
        assert part.entropy is None
        with pytest.raises(ValueError, match="full_entropy"):
            part.mean_entropy()
        np.testing.assert_array_equal(part.frontier, full.frontier)
        np.testing.assert_allclose(part.utility, full.utility, atol=1e-6)
        np.testing.assert_allclose(part.occupancy, full.occupancy, atol=1e-7)
    # a pan after the step: the terms are no longer the map's, and are not used
    fused.rotate_head(4 * DEG)
    assert fused.frontier_terms(0.5) is None


def test_frontiers_everywhere_switch_the_step_to_the_whole_entropy():
    """Noisy evidence puts a frontier at every distance: summing the runs the differences
    read costs more than the whole map's entropy, so the step switches to that for a while
    (filter.FRONTIER_SWITCH, RECHECK_STEPS), with the same utility, then tries again."""
    from impep.bvm import filter as F
    g = Grid(10, 1.0, 2.5, 2 * DEG, 4 * DEG)
    f = OccupancyFilter(g, frontier_threshold=0.5)
    ref = OccupancyFilter(g)
    rng = np.random.default_rng(11)
    modes = []
    for _ in range(F.RECHECK_STEPS + 4):
        z = rng.normal(0, 2.0, g.shape).astype(np.float32)
        modes.append(f._stats_wanted())
        for x in (f, ref):
            x.step(z, np.zeros_like(z))
        m = Explorer(g).evaluate(f, full_entropy=False)
        full = Explorer(g).evaluate(ref)
        np.testing.assert_array_equal(m.frontier, full.frontier)
        np.testing.assert_allclose(m.utility, full.utility, atol=1e-6)
    assert modes[0] == 3 and modes[1] == 2        # frontiers everywhere: whole entropy next
    assert 3 in modes[2:]                          # and the frontier terms tried again


def test_gaze_goes_to_the_evidence_within_the_limits(grid):
    f = OccupancyFilter(grid)
    l1, l0, _ = evidence(grid, 5, 40 * DEG, 5 * DEG)
    for _ in range(2):
        f.step(l1, l0)
    m = Explorer(grid).evaluate(f)
    g = GazeChooser(grid, LIMITS)
    pan, tilt = g.choose(1.0, m.utility, 0.0, 0.0)
    assert abs(pan - 40 * DEG) < 10 * DEG and abs(tilt - 5 * DEG) < 10 * DEG
    # the map is egocentric: the same map seen from a head already panned by 20° points
    # 20° further
    g2 = GazeChooser(grid, LIMITS)
    pan2, _ = g2.choose(1.0, m.utility, 20 * DEG, 0.0)
    assert pan2 - pan == pytest.approx(20 * DEG, abs=2 * DEG)


def test_targets_beyond_the_limits_are_never_chosen(grid):
    # the uniform model spreads the object's entropy over the view, so that there is some
    # utility inside the limits too (the memory model keeps it to the object, out of reach)
    f = OccupancyFilter(grid, model="uniform")
    l1, l0, _ = evidence(grid, 5, 0.0, -80 * DEG, half=(3, 1))   # far below the tilt range
    for _ in range(2):
        f.step(l1, l0)
    m = Explorer(grid).evaluate(f)
    assert m.utility.max() > 0
    g = GazeChooser(grid, LIMITS)
    ok, tp, tt = g.reachable(0.0, 0.0)
    best = np.unravel_index(np.argmax(m.utility), m.utility.shape)
    assert not ok[best]                                  # the unconstrained argmax is out
    target = g.choose(1.0, m.utility, 0.0, 0.0)          # the best site inside instead
    assert target is not None
    pan, tilt = target
    assert LIMITS[1][0] <= tilt <= LIMITS[1][1] and LIMITS[0][0] <= pan <= LIMITS[0][1]


def test_damping_dwell_hysteresis_and_dead_zone(grid):
    u = np.zeros((grid.n_theta, grid.n_phi), np.float32)
    i1, j = int(grid.theta_index(30 * DEG)), int(grid.phi_index(0.0))
    i2 = int(grid.theta_index(-30 * DEG))
    u[i1, j] = 1.0
    u[i2, j] = 0.9
    g = GazeChooser(grid, LIMITS, dwell=0.5, hysteresis=0.2)
    first = g.choose(0.0, u, 0.0, 0.0)
    assert first[0] == pytest.approx(grid.theta_centres()[i1], abs=1e-9)
    u2 = u.copy()
    u2[i2, j] = 1.1
    assert g.choose(0.2, u2, 0.0, 0.0) is None            # inside the fixation time
    assert g.choose(1.0, u2, 0.0, 0.0) is None            # 1.1 < 1.2 x 1.0: not worth it
    u2[i2, j] = 1.5
    second = g.choose(1.0, u2, 0.0, 0.0)
    assert second[0] == pytest.approx(grid.theta_centres()[i2], abs=1e-9)
    # a best site already on the gaze axis does not move the head
    g3 = GazeChooser(grid, LIMITS, dwell=0.0)
    u3 = np.zeros_like(u)
    u3[int(grid.theta_index(1 * DEG)), int(grid.phi_index(0.5 * DEG))] = 1.0
    assert g3.choose(0.0, u3, 0.0, 0.0) is None


def test_nothing_worth_looking_at_keeps_the_head_still(grid):
    f = OccupancyFilter(grid)
    m = Explorer(grid).evaluate(f)           # uniform prior: no gradient anywhere
    assert m.utility.max() == 0.0
    assert GazeChooser(grid, LIMITS).choose(0.0, m.utility, 0.0, 0.0) is None


def test_inhibition_of_return_moves_the_gaze_on(grid):
    u = np.zeros((grid.n_theta, grid.n_phi), np.float32)
    j = int(grid.phi_index(0.0))
    ia, ib, ic = (int(grid.theta_index(a * DEG)) for a in (30, 60, -40))
    u[ia, j], u[ib, j], u[ic, j] = 1.0, 0.2, 0.7
    g = GazeChooser(grid, LIMITS, dwell=0.0, hysteresis=0.0)
    a = g.choose(0.0, u, 0.0, 0.0)                  # A, the best
    u2 = u.copy()
    u2[ib, j] = 1.5                                 # something better appears at B
    # (the head is still at rest: the utility maps are egocentric, so keep pan = tilt = 0)
    b = g.choose(0.5, u2, 0.0, 0.0)
    assert b[0] == pytest.approx(grid.theta_centres()[ib], abs=1e-9)
    # back at B, A is the best again by its own numbers, but it was just fixated: C next
    u3 = u.copy()
    c = g.choose(1.0, u3, 0.0, 0.0)
    assert c[0] == pytest.approx(grid.theta_centres()[ic], abs=1e-9)
    # without inhibition of return the head would have gone back to A
    g0 = GazeChooser(grid, LIMITS, dwell=0.0, hysteresis=0.0, ior_strength=0.0)
    g0.choose(0.0, u, 0.0, 0.0)
    g0.choose(0.5, u2, 0.0, 0.0)
    back = g0.choose(1.0, u3, 0.0, 0.0)
    assert back[0] == pytest.approx(grid.theta_centres()[ia], abs=1e-9)


def test_inhibition_is_the_product_over_fixations_of_its_gaussian_dips(grid):
    from impep.geometry import head_rotation
    ch = GazeChooser(grid, ((-2.7, 2.7), (-0.5, 0.5)), ior_strength=0.8,
                     ior_width=math.radians(12.0), ior_time=4.0)
    rng = np.random.default_rng(2)
    fix = []
    for k in range(5):
        p, q = rng.uniform(-2, 2), rng.uniform(-0.4, 0.4)
        fix.append((0.8 * k, np.array([math.sin(p) * math.cos(q), math.sin(q),
                                       math.cos(p) * math.cos(q)])))
    ch.fixations = list(fix)
    t, pan, tilt = 5.0, 0.4, -0.1
    got = ch.inhibition(t, pan, tilt)
    # float64, one fixation at a time, as the model reads
    T, P = np.meshgrid(grid.theta_centres(), grid.phi_centres(), indexing="ij")
    d = np.stack([np.cos(P) * np.sin(T), np.sin(P), np.cos(P) * np.cos(T)], -1)
    d = d @ head_rotation(pan, tilt).T
    want = np.ones(T.shape)
    for tf, g in fix:
        ang2 = 2.0 * (1.0 - np.clip(d @ g, -1.0, 1.0))
        want *= 1.0 - 0.8 * math.exp(-(t - tf) / 4.0) * np.exp(-0.5 * ang2 / math.radians(12) ** 2)
    assert want.min() < 0.5                      # some directions are well inhibited
    np.testing.assert_allclose(got, want, atol=1e-5)    # float32 products of five factors
    # the kernel's reachability (tilt compared through its sine) is the angles' test, but
    # for float32 rounding on the limits' edge
    ok, _ = ch._gaze_terms(t, pan, tilt)
    assert np.count_nonzero(ok != ch.reachable(pan, tilt)[0]) <= 0.001 * ok.size
    assert 0.2 * ok.size < np.count_nonzero(ok) < ok.size
    # a fixation older than three time constants is forgotten
    ch.fixations = [(t - 12.5, fix[0][1])]
    assert np.all(ch.inhibition(t, pan, tilt) == 1.0) and ch.fixations == []
