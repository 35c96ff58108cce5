"""The auditory sensor model: the DASM against a direct evaluation, localisation with the
front-back confusion, the left-right sign, distance mapping, no-evidence cases."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from impep.bvm import AuditoryModel, Grid
from impep.calibration.binaural_table import BinauralTable

DEG = math.pi / 180
CF = np.geomspace(300, 8000, 8)
DIST = np.array([0.5, 3.0])


def cue_field(d, th, ph):
    tau = 0.15 / 343 * (th + np.sin(th)) * np.cos(ph)
    ild = 12 * np.sin(th) * np.cos(ph) * np.sqrt(CF / 8000) * (1 + 0.1 / d) + 3 * np.sin(ph)
    return tau, ild


def make_table(az_deg, el_deg, reps=8, seed=0):
    rng = np.random.default_rng(seed)
    az, el = np.asarray(az_deg) * DEG, np.asarray(el_deg) * DEG
    tau = np.empty((len(DIST), len(az), len(el), reps))
    ild = np.empty((len(DIST), len(az), len(el), reps, len(CF)))
    for a, d in enumerate(DIST):
        for b, th in enumerate(az):
            for c, ph in enumerate(el):
                t, lv = cue_field(d, th, ph)
                tau[a, b, c] = t + rng.normal(0, 1.5e-5, reps)
                ild[a, b, c] = lv + rng.normal(0, 0.6, (reps, len(CF)))
    return BinauralTable.from_measurements(DIST, az, el, CF, tau, ild)


# calibration azimuths on odd degrees so that a 2° grid's column centres fall on them
TABLE = make_table(np.arange(1, 90, 2), np.arange(-25, 26, 10))
GRID = Grid(6, 0.6, 2.5, 2 * DEG, 10 * DEG, phi_min=-30 * DEG, phi_max=30 * DEG)


def cues(d, th, ph, active=True):
    t, lv = cue_field(d, th, ph)
    return SimpleNamespace(tau=t, ild=lv, active=active, centre_freqs=CF)


def direct_loglik(table, d_idx, th, ph, x_tau, x_ild, s):
    """log P(Z | S) of the expanded table's cell (d, θ, φ), Gaussians written out."""
    full = table.expand_symmetry()
    a = int(np.argmin(np.abs(full.azimuths - th)))
    e = int(np.argmin(np.abs(full.elevations - ph)))
    mu = np.concatenate([[full.tau_mean[s, d_idx, a, e] * 1e6], full.ild_mean[s, d_idx, a, e]])
    sd = np.concatenate([[full.tau_std[s, d_idx, a, e] * 1e6], full.ild_std[s, d_idx, a, e]])
    x = np.concatenate([[x_tau * 1e6], x_ild])
    return float(np.sum(-np.log(sd * math.sqrt(2 * math.pi)) - 0.5 * ((x - mu) / sd) ** 2))


def test_dasm_equals_the_direct_evaluation_on_calibrated_columns():
    m = AuditoryModel(GRID, TABLE, p_source=0.3)
    c = cues(1.2, 37 * DEG, 15 * DEG)
    l1, l0 = m(c)
    d0, d1, w = m.distance_mapping()
    rc = GRID.rho_centres()
    assert np.allclose(w, (np.log(rc) - np.log(0.5)) / np.log(6.0))   # linear in log ρ
    assert np.all(d0 == 0) and np.all(d1 == 1)
    for th, ph in ((37, 15), (-37, 15), (143, -25), (-91, 5)):
        i, j = int(GRID.theta_index(th * DEG)), int(GRID.phi_index(ph * DEG))
        for k in (0, 3, 5):
            ll = {}
            for s in (0, 1):
                ll[s] = [direct_loglik(TABLE, di, th * DEG, ph * DEG, c.tau, c.ild, s)
                         for di in (0, 1)]
            occ = [np.logaddexp(math.log(0.3) + ll[1][di], math.log(0.7) + ll[0][di])
                   for di in (0, 1)]
            exp_free = (1 - w[k]) * ll[0][0] + w[k] * ll[0][1]
            exp_occ = (1 - w[k]) * occ[0] + w[k] * occ[1]
            assert l0[k, i, j] == pytest.approx(exp_free, abs=2e-3 * max(1, abs(exp_free)))
            assert l1[k, i, j] == pytest.approx(exp_occ, abs=2e-3 * max(1, abs(exp_occ)))


@pytest.mark.parametrize("th_deg, ph_deg", [(37, 15), (-61, -5), (11, 25)])
def test_a_source_is_found_on_its_cone_with_front_back_confusion(th_deg, ph_deg):
    m = AuditoryModel(GRID, TABLE)
    l1, l0 = m(cues(1.0, th_deg * DEG, ph_deg * DEG))
    col = (l1 - l0).max(axis=0)
    best = np.unravel_index(np.argmax(col), col.shape)
    th_best = GRID.theta_centres()[best[0]] / DEG
    candidates = (th_deg, math.copysign(180, th_deg) - th_deg)       # θ or its mirror 180° − θ
    assert min(abs(th_best - c) for c in candidates) <= 2.0
    assert np.sign(th_best) == np.sign(th_deg)                         # left-right is resolved
    # the mirror column is (almost) as likely: the front-back confusion (Pinho et al. 2008)
    mirror = int(GRID.theta_index((math.copysign(180, th_deg) - th_deg) * DEG))
    front = int(GRID.theta_index(th_deg * DEG))
    assert abs(col[mirror].max() - col[front].max()) < 0.25 * abs(col[front].max()) + 1.0


def test_silent_or_inactive_cues_give_no_evidence():
    m = AuditoryModel(GRID, TABLE, p_source=0.5)
    l1, l0 = m(cues(1.0, 0.3, 0.0, active=False))
    assert not l1.any() and not l0.any()
    l1, l0 = m(cues(1.0, 0.3, 0.0))
    assert np.all(l1 - l0 >= math.log(0.5) - 1e-4)     # a silent occupied cell is not freed
    assert (l1 - l0).max() > 5


def test_nan_ilds_are_left_out_and_itd_only_works():
    itd_only = AuditoryModel(GRID, TABLE, use_ild=False)
    m = AuditoryModel(GRID, TABLE)
    c = cues(1.0, 0.5, 0.1)
    nan = SimpleNamespace(tau=c.tau, ild=np.full(len(CF), np.nan), active=True)
    a1, a0 = itd_only(c)
    b1, b0 = m(nan)
    assert np.allclose(a1, b1, atol=1e-4) and np.allclose(a0, b0, atol=1e-4)
    full1, full0 = m(c)
    # the ILDs sharpen the estimate (Pinho et al. 2008: "adding ILDs ... improving inference")
    def plausible_columns(r):
        col = r.max(axis=0)
        return int(np.sum(col > col.max() - 3.0))

    assert plausible_columns(full1 - full0) < plausible_columns(a1 - a0)


def test_errors():
    m = AuditoryModel(GRID, TABLE)
    with pytest.raises(ValueError, match="ILD channels"):
        m(SimpleNamespace(tau=0.0, ild=np.zeros(3), active=True))
    with pytest.raises(TypeError, match="tau"):
        m(SimpleNamespace(ild=np.zeros(8), active=True))
    with pytest.raises(ValueError, match="p_source"):
        AuditoryModel(GRID, TABLE, p_source=0.0)
    with pytest.raises(TypeError, match="BinauralTable"):
        AuditoryModel(GRID, {"tau": 1})


@pytest.mark.parametrize("masked", [True, False])
def test_the_loops_one_pass_audition_follows_its_rules(masked):
    """kernels.add_audition (the live loop's sum of the auditory evidence) against the rules
    written out in numpy: nothing above the ceiling, at most step_max nats of log-odds."""
    from impep.bvm import auditory_kernels as kernels
    rng = np.random.default_rng(5)
    shape = (3, 7, 5)
    l1, l0 = (rng.normal(size=shape).astype(np.float32) for _ in range(2))
    s1, s0 = (rng.normal(scale=2.0, size=shape).astype(np.float32) for _ in range(2))
    occ = rng.random(shape).astype(np.float32)
    ceiling, step = 0.6, 0.2
    e1, e0 = l1.copy(), l0.copy()
    b1, b0 = l1.copy(), l0.copy()
    keep = ~(occ > ceiling) if masked else np.ones(shape, bool)
    e1[keep] += np.minimum(s1, s0 + np.float32(step))[keep]
    e0[keep] += s0[keep]
    kernels.add_audition(l1, l0, s1, s0, occ, ceiling, step, masked)
    np.testing.assert_allclose(l1, e1, rtol=0, atol=1e-6)
    np.testing.assert_allclose(l0, e0, rtol=0, atol=1e-6)
    moved = (l1 - b1) - (l0 - b0)                     # the step's change of log-odds
    assert np.all(moved <= step + 1e-6)
    if masked:
        assert (occ > ceiling).any() and np.all(moved[occ > ceiling] == 0)
