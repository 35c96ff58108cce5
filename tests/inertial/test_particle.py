"""The vestibular particle filter (after Laurens & Droulez, "Bayesian processing of vestibular
information", Biological Cybernetics 2007) on synthetic motion with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from impep.geometry import axis_angle, matrix_from_quat, quat_from_matrix, rotation_ypr
from impep.inertial import (FilterParams, VestibularFilter, inclination_error, level_attitude,
                            track)

G = 9.80665


def simulate(omega, R0, n, rate, rng, gyro_noise=0.005, acc_noise=0.02, bias=None, dts=None):
    """Truth quaternions (n, 4) and the readings of an IMU turning at constant body rate."""
    omega = np.asarray(omega, float)
    bias = np.zeros(3) if bias is None else np.asarray(bias, float)
    dts = np.full(n, 1.0 / rate) if dts is None else np.asarray(dts, float)
    R = np.array(R0, float)
    qs, gyr, acc = [], [], []
    for k in range(n):
        if k:
            R = R @ axis_angle(omega * dts[k])
        qs.append(quat_from_matrix(R))
        gyr.append(omega + bias + rng.normal(0, gyro_noise, 3))
        acc.append(R.T @ np.array([0.0, 0.0, G]) + rng.normal(0, acc_noise, 3))
    return np.array(qs), np.array(gyr), np.array(acc), dts


def test_at_rest_settles_to_gravity_and_gets_sure():
    rng = np.random.default_rng(1)
    R0 = rotation_ypr(0.3, math.radians(-10), math.radians(20))
    q_true, gyr, acc, _ = simulate([0, 0, 0], R0, 400, 100.0, rng, bias=[0.003, -0.003, 0.0])
    f = VestibularFilter(n_particles=1024, seed=3)
    q, om, spread = f.process(gyr, acc, 0.01)
    err = np.degrees(inclination_error(q, q_true))
    assert err[-100:].max() < 0.5
    assert spread[-1] < spread[0] and spread[-1] < math.radians(1)
    # Ω is the gyro with the learnt bias taken off: the head is still
    np.testing.assert_allclose(om[-100:].mean(0), [0.0, 0.0, 0.0], atol=0.004)
    # the level start: the first estimate already has the tilt of the first reading
    assert np.degrees(inclination_error(q[0], q_true[0])) < 1.0


def test_constant_rotation_rate_is_tracked():
    rng = np.random.default_rng(2)
    w = np.array([0.4, -0.3, 1.2])                    # rad/s, about a skew axis
    q_true, gyr, acc, _ = simulate(w, np.eye(3), 600, 100.0, rng)
    f = VestibularFilter(n_particles=1024, seed=0)
    q, om, spread = f.process(gyr, acc, 0.01)
    np.testing.assert_allclose(om[100:].mean(0), w, atol=0.01)
    err = np.degrees(inclination_error(q, q_true))
    assert np.sqrt(np.mean(err ** 2)) < 1.0
    assert f.last is not None and f.last.spread < math.radians(5)


def test_same_seed_same_estimate_other_seed_close_but_different():
    rng = np.random.default_rng(4)
    _, gyr, acc, _ = simulate([0.0, 0.5, 0.2], np.eye(3), 200, 100.0, rng)
    a = track(gyr, acc, 100.0, n_particles=256, seed=7)
    b = track(gyr, acc, 100.0, n_particles=256, seed=7)
    c = track(gyr, acc, 100.0, n_particles=256, seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    assert np.degrees(inclination_error(a, c)).max() < 2.0
    assert a.shape == (200, 4) and np.allclose(np.linalg.norm(a, axis=1), 1.0)


def test_update_per_sample_equals_process():
    rng = np.random.default_rng(5)
    _, gyr, acc, _ = simulate([0.2, 0.0, -0.4], np.eye(3), 50, 100.0, rng)
    f1 = VestibularFilter(n_particles=128, seed=1, chunk=16)
    f2 = VestibularFilter(n_particles=128, seed=1, chunk=16)
    q1, _, _ = f1.process(gyr, acc, 0.01)
    q2 = np.array([f2.update(g, a, t=0.01 * k).quat for k, (g, a) in enumerate(zip(gyr, acc))])
    np.testing.assert_allclose(q1, q2, atol=1e-12)


def test_step_follows_the_rotation_update_convention():
    # noiseless gyro and no initial spread: Θ ← Θ · R(δy, δp, δr), R = rotation_ypr
    # (no rate-proportional noise either, and no bias learning over the single step)
    p = FilterParams(gyro_density=1e-9, init_spread=0.0, scale_sd=0.0, mbias_sigma=0.0)
    f = VestibularFilter(n_particles=4, seed=0, params=p)
    f.initialise(np.array([0.0, 0.0, G]))
    dr, dp, dy = 0.002, -0.003, 0.004
    dt = 0.01
    est = f.update(np.array([dr, dp, dy]) / dt, np.array([0.0, 0.0, G]), dt)
    np.testing.assert_allclose(est.matrix, rotation_ypr(dy, dp, dr), atol=2e-5)
    np.testing.assert_allclose(est.omega, np.array([dr, dp, dy]) / dt, rtol=1e-6)


def test_irregular_steps_and_a_gap_are_survived():
    rng = np.random.default_rng(6)
    n = 800
    dts = rng.uniform(0.005, 0.015, n)
    dts[400] = 0.6                                    # 0.6 s without data mid-rotation
    w = np.array([0.3, 0.2, 0.5])
    q_true, gyr, acc, dts = simulate(w, rotation_ypr(0, 0.2, -0.1), n, 100.0, rng, dts=dts)
    f = VestibularFilter(n_particles=1024, seed=2)
    q, _, spread = f.process(gyr, acc, dts)
    err = np.degrees(inclination_error(q, q_true))
    assert f.gaps == 1
    assert spread[400] > spread[399]                   # less sure across the gap …
    assert err[-150:].max() < 1.5                      # … and back on track after it


def test_wrong_start_recovers_from_gravity():
    rng = np.random.default_rng(7)
    q_true, gyr, acc, _ = simulate([0, 0, 0.3], np.eye(3), 1000, 100.0, rng)
    # a confident (2°) but wrong (12°) start: gravity must drag the cloud over
    # the bias learning off: it would take the recovery's corrections for a gyro bias
    f = VestibularFilter(n_particles=1024, seed=0,
                         params=FilterParams(init_spread=math.radians(2.0), bias_tau=0.0,
                                             mbias_sigma=0.0))
    f.initialise(acc[0], attitude=rotation_ypr(0.0, math.radians(12), 0.0))
    start = np.degrees(inclination_error(f.attitude, q_true[0]))
    q, _, _ = f.process(gyr, acc, 0.01)
    err = np.degrees(inclination_error(q, q_true))
    assert start > 11 and err[-100:].max() < 1.0


def test_linear_acceleration_is_attributed_to_A():
    f = VestibularFilter(n_particles=512, seed=0)
    acc_rest = np.array([0.0, 0.0, G])
    for k in range(100):
        f.update(np.zeros(3), acc_rest, 0.01)
    est = f.update(np.zeros(3), acc_rest + np.array([1.0, 0.0, 0.0]), 0.01)
    # a forward push: A points along world x, gravity stays vertical
    assert est.linear_acc[0] > 0.5 and abs(est.linear_acc[2]) < 0.2
    assert est.inclination < math.radians(1)


#: the model this one replaced: white-noise A (σA 1 m/s²) and the instantaneous accelerometer
#: only, gyro density 0.005, no bias feedback, no gravity low-pass, no adaptive scale of A
PREVIOUS = FilterParams(gyro_density=0.005, sigma_a=1.0, bias_tau=0.0, grav_tau=0.0,
                        adapt_gain=0.0, init_spread=math.radians(15.0))


def test_sustained_linear_acceleration_tilts_less_than_the_previous_model():
    # a still, level head pushed forward at 2 m/s² for 2 s (seeded noise): a filter that
    # takes the specific force for gravity would tilt by atan(2/g) = 11.5°
    rng = np.random.default_rng(12)
    n = 600
    gyr = rng.normal(0.0, 0.003, (n, 3))
    acc = np.tile([0.0, 0.0, G], (n, 1)) + rng.normal(0.0, 0.02, (n, 3))
    acc[200:400, 0] += 2.0
    q_true = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    tilt = {}
    for name, p in (("previous", PREVIOUS), ("now", FilterParams())):
        q, _, _ = VestibularFilter(n_particles=1024, seed=0, params=p).process(gyr, acc, 0.01)
        tilt[name] = np.degrees(inclination_error(q, q_true))[200:400].max()
    # 3°, about a quarter of the 11.5°: the previous model exceeds it, this one stays under
    assert tilt["previous"] > 3.0 > tilt["now"]


def test_bad_input_is_refused_clearly():
    f = VestibularFilter(n_particles=16)
    with pytest.raises(ValueError, match="NaN"):
        f.process(np.full((3, 3), np.nan), np.zeros((3, 3)), 0.01)
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        f.process(np.zeros((3, 2)), np.zeros((3, 2)), 0.01)
    f.update(np.zeros(3), np.array([0, 0, G]), t=1.0)
    with pytest.raises(ValueError, match="time step"):
        f.update(np.zeros(3), np.array([0, 0, G]), t=1.0)
    with pytest.raises(ValueError, match="level"):
        level_attitude(np.zeros(3))
    with pytest.raises(ValueError, match="n_particles"):
        VestibularFilter(n_particles=1)
    with pytest.raises(ValueError, match="gyro_density"):
        FilterParams(gyro_density=-1.0)
    with pytest.raises(ValueError, match="rate_hz"):
        track(np.zeros((2, 3)), np.zeros((2, 3)), 0.0)
    # a non-finite sample online, a step <= 0 in a batch: a ValueError saying what to fix
    with pytest.raises(ValueError, match="NaN or inf"):
        f.update(np.array([0.0, np.inf, 0.0]), np.array([0, 0, G]), 0.01)
    with pytest.raises(ValueError, match="NaN or inf"):
        f.update(np.zeros(3), np.array([0, np.nan, G]), 0.01)
    with pytest.raises(ValueError, match="> 0 s"):
        f.process(np.zeros((3, 3)), np.tile([0, 0, G], (3, 1)), np.array([0.01, 0.0, 0.01]))
    with pytest.raises(ValueError, match="time step"):
        f.update(np.zeros(3), np.array([0, 0, G]), -0.01)
    with pytest.raises(ValueError, match="max_gap"):
        FilterParams(max_gap=0.01)


def test_a_gap_too_long_to_bridge_is_a_counted_reset_never_nan():
    # the unit is tilted by 20° during a 5 s gap (longer than max_gap): the filter re-levels
    # on the first sample after it, counts the reset and keeps the gyro bias it learnt
    rng = np.random.default_rng(13)
    R1 = rotation_ypr(0.0, math.radians(20), 0.0)
    q0, gyr0, acc0, _ = simulate([0, 0, 0], np.eye(3), 300, 100.0, rng, bias=[0.01, 0, 0])
    q1, gyr1, acc1, _ = simulate([0, 0, 0], R1, 100, 100.0, rng, bias=[0.01, 0, 0])
    gyr = np.vstack([gyr0, gyr1])
    acc = np.vstack([acc0, acc1])
    dts = np.full(400, 0.01)
    dts[300] = 5.0
    for online in (False, True):
        f = VestibularFilter(n_particles=512, seed=0)
        if online:
            q = np.array([f.update(g, a, d).quat for g, a, d in zip(gyr, acc, dts)])
        else:
            q, _, _ = f.process(gyr, acc, dts)
        assert np.all(np.isfinite(q)) and f.resets == 1 and f.gaps == 0
        assert np.degrees(inclination_error(q[300], q1[0])) < 2.0
        assert np.degrees(inclination_error(q[-50:], q1[-50:])).max() < 1.0
        assert abs(f.bias[0] - 0.01) < 0.003


def test_estimate_matrix_matches_quaternion():
    f = VestibularFilter(n_particles=64)
    est = f.update(np.zeros(3), np.array([1.0, 2.0, 9.0]), 0.01)
    np.testing.assert_allclose(est.matrix, matrix_from_quat(est.quat), atol=1e-12)


def test_bias_feedback_learns_a_horizontal_gyro_bias():
    rng = np.random.default_rng(8)
    bias = np.array([0.02, -0.015, 0.0])
    q_true, gyr, acc, _ = simulate([0, 0, 0], rotation_ypr(0, 0.1, 0.2), 3000, 100.0, rng,
                                   bias=bias)
    # the feedback alone (the rest detector, which would also find it here, switched off)
    plain = VestibularFilter(n_particles=512, seed=0,
                             params=FilterParams(bias_tau=0.0, rest_window=0.0))
    fed = VestibularFilter(n_particles=512, seed=0,
                           params=FilterParams(bias_tau=3.0, rest_window=0.0))
    e_plain = np.degrees(inclination_error(plain.process(gyr, acc, 0.01)[0], q_true))
    e_fed = np.degrees(inclination_error(fed.process(gyr, acc, 0.01)[0], q_true))
    # the sensor's x, y are horizontal here: both bias components are observable
    np.testing.assert_allclose(fed.bias[:2], bias[:2], atol=0.004)
    assert e_fed[-500:].mean() < 0.5 * e_plain[-500:].mean()


def test_rest_detection_learns_the_whole_gyro_bias_and_not_while_turning():
    rng = np.random.default_rng(9)
    bias = np.array([0.01, -0.008, 0.012])               # z is vertical: gravity cannot see it
    R0 = rotation_ypr(0, 0.1, 0.2)
    _, gyr, acc, _ = simulate([0, 0, 0], R0, 400, 100.0, rng, gyro_noise=0.006, bias=bias)
    # the rest detector alone: the slow-turn feedback and the motion bias filter off
    only_rest = FilterParams(bias_tau=0.0, mbias_sigma=0.0)
    f = VestibularFilter(n_particles=256, seed=0, params=only_rest)
    f.process(gyr[:100], acc[:100], 0.01)
    assert not f.at_rest and np.all(f.bias == 0.0)         # 1 s still: not yet (rest_min 1.5 s)
    f.process(gyr[100:], acc[100:], 0.01)
    assert f.at_rest
    np.testing.assert_allclose(f.bias, bias, atol=0.0015)  # 2.5 s of averaging, noise 0.006
    # the same bias while turning at 0.5 rad/s: never taken for rest
    _, gyr, acc, _ = simulate([0.0, 0.5, 0.0], R0, 400, 100.0, rng, gyro_noise=0.006, bias=bias)
    g = VestibularFilter(n_particles=256, seed=0, params=only_rest)
    g.process(gyr, acc, 0.01)
    assert not g.at_rest and np.all(g.bias == 0.0)
    # a still unit that is pushed: the push ends the rest, the bias learnt stays
    acc2 = np.tile(R0.T @ [0.0, 0.0, G], (300, 1))
    acc2[200:230, 0] += 2.0
    h = VestibularFilter(n_particles=256, seed=0, params=only_rest)
    h.process(np.tile(bias, (300, 1)), acc2, 0.01)
    assert not h.at_rest
    np.testing.assert_allclose(h.bias, bias, atol=1e-9)
    with pytest.raises(ValueError, match="rest_window"):
        FilterParams(rest_window=-1.0)


def test_burst_prior_on_A_trusts_gravity_less_during_a_push():
    n = 300
    gyr = np.zeros((n, 3))
    acc = np.tile([0.0, 0.0, G], (n, 1))
    acc[150:180, 0] += 3.0                               # a 0.3 s forward push
    q_true = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    errs = []
    for p in (0.0, 0.2):
        # the burst prior alone: no gravity low-pass, no adaptive scale of A
        f = VestibularFilter(n_particles=512, seed=0,
                             params=FilterParams(burst_p=p, sigma_a=0.5, sigma_a_burst=4.0,
                                                 grav_tau=0.0, adapt_gain=0.0))
        errs.append(np.degrees(inclination_error(f.process(gyr, acc, 0.01)[0], q_true)).max())
    assert errs[1] < 0.7 * errs[0]
    with pytest.raises(ValueError, match="burst_p"):
        FilterParams(burst_p=1.0)


def test_filters_in_threads_give_what_they_give_alone():
    # the kernel runs without the GIL (numba nogil): filters in reader threads must not share
    # any state, so each gives exactly its single-threaded estimate
    import threading

    rng = np.random.default_rng(10)
    _, gyr, acc, _ = simulate([0.1, -0.2, 0.3], np.eye(3), 300, 100.0, rng)
    alone = [track(gyr, acc, 100.0, n_particles=256, seed=s) for s in (0, 1)]
    out: dict[int, np.ndarray] = {}

    def run(s: int) -> None:
        out[s] = track(gyr, acc, 100.0, n_particles=256, seed=s)

    threads = [threading.Thread(target=run, args=(s,), daemon=True) for s in (0, 1)]
    for th in threads:
        th.start()
    for th in threads:
        th.join(timeout=30)
    for s in (0, 1):
        np.testing.assert_array_equal(out[s], alone[s])


def test_long_gravity_estimate_shortens_the_tilt_after_a_push():
    # a still, level head pushed forward and stopped again (+3 m/s² then −3 m/s² for 0.5 s
    # each: it moves and comes back to rest, no net velocity): after the push the short
    # low-pass still holds part of it; the long one, trusted while the head does not turn,
    # averages it out, so the tilt the filter keeps 1 to 3 s after the push is smaller (by
    # 12-20 % on this trace with filter seeds 0-2; asserted: by more than 8 %)
    rng = np.random.default_rng(21)
    rate = 100.0
    n = 900
    gyr = rng.normal(0.0, 0.003, (n, 3))
    acc = np.tile([0.0, 0.0, G], (n, 1)) + rng.normal(0.0, 0.02, (n, 3))
    acc[300:350, 0] += 3.0
    acc[350:400, 0] -= 3.0
    q_true = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    after = {}
    for long_tau in (0.0, 3.0):
        p = FilterParams(long_tau=long_tau)
        q, _, _ = VestibularFilter(n_particles=1024, seed=0, params=p).process(gyr, acc,
                                                                               1 / rate)
        e = np.degrees(inclination_error(q, q_true))
        after[long_tau] = float(np.sqrt(np.mean(e[500:700] ** 2)))
    assert after[3.0] < 0.92 * after[0.0]


def test_long_gravity_estimate_parameters_are_checked():
    with pytest.raises(ValueError, match="long_tau"):
        FilterParams(long_tau=-1.0)
    with pytest.raises(ValueError, match="sigma_long"):
        FilterParams(sigma_long=0.0)
    with pytest.raises(ValueError, match="long_rate_ref"):
        FilterParams(long_rate_ref=math.nan)
    with pytest.raises(ValueError, match="long_acc_ref"):
        FilterParams(long_acc_ref=-0.5)


def test_motion_bias_estimator_learns_a_gyro_bias_in_fast_turns():
    # turning at 0.5 rad/s about the vertical, above the slow-turn feedback's gate (bias_gate)
    # and never at rest: only the Kalman filter on the bias can learn it
    rng = np.random.default_rng(12)
    bias = np.array([0.006, -0.005, 0.0])
    q_true, gyr, acc, _ = simulate([0.0, 0.0, 0.5], rotation_ypr(0, 0.05, -0.08), 6000, 100.0,
                                   rng, bias=bias)
    base = dict(bias_tau=0.0, rest_window=0.0)
    off = VestibularFilter(n_particles=512, seed=0, params=FilterParams(mbias_sigma=0.0, **base))
    on = VestibularFilter(n_particles=512, seed=0, params=FilterParams(**base))
    e_off = np.degrees(inclination_error(off.process(gyr, acc, 0.01)[0], q_true))
    e_on = np.degrees(inclination_error(on.process(gyr, acc, 0.01)[0], q_true))
    assert np.all(off.bias == 0.0)
    # the horizontal components are seen as the sensor turns; the vertical one is not
    np.testing.assert_allclose(on.bias[:2], bias[:2], atol=0.0015)
    assert abs(on.bias[2]) < 0.002
    assert e_on[-2000:].mean() < 0.3 * e_off[-2000:].mean()


def test_motion_bias_and_scale_parameters_are_checked():
    for kw in ({"mbias_sigma": -1.0}, {"mbias_forget": 0.0}, {"mbias_tau": math.nan},
               {"mbias_acc_ref": -0.1}, {"scale_sd": -0.01}, {"mbias_sigma_rest": 0.0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            FilterParams(**kw)


def _moves_and_returns(n_cycles: int, rate: float, rng, d: float = 0.5, T: float = 0.6,
                       hold: float = 0.3):
    """A level, still-oriented head moved d m along x and back (minimum-jerk strokes of T s,
    holds of ``hold`` s), n_cycles times: gyro and accelerometer readings (true tilt 0)."""
    def stroke(t):
        s = t / T
        return d * (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2   # acceleration (m/s²)
    t = np.arange(int(T * rate)) / rate
    one = np.concatenate([stroke(t), np.zeros(int(hold * rate)), -stroke(t),
                          np.zeros(int(hold * rate))])
    a = np.concatenate([np.zeros(int(2 * rate)), np.tile(one, n_cycles),
                        np.zeros(int(3 * rate))])
    n = len(a)
    gyr = rng.normal(0.0, 0.003, (n, 3))
    acc = np.tile([0.0, 0.0, G], (n, 1)) + rng.normal(0.0, 0.02, (n, 3))
    acc[:, 0] += a
    return gyr, acc, np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), int(2 * rate)


def test_short_gravity_estimate_is_distrusted_while_the_head_is_displaced():
    # moved 0.5 m and back, again and again: the short low-pass holds ω_s² × the displacement,
    # about three times what the long one holds; weighting it by their disagreement keeps the
    # tilt smaller over the movement and the second after it (by 4-9 % on this trace with
    # filter seeds 0-2, 9 % with seed 0; asserted: by more than 4 %)
    rate = 100.0
    gyr, acc, q_true, start = _moves_and_returns(6, rate, np.random.default_rng(33))
    rms = {}
    for gain in (0.0, 1.0):
        f = VestibularFilter(n_particles=1024, seed=0, params=FilterParams(disp_gain=gain))
        e = np.degrees(inclination_error(f.process(gyr, acc, 1 / rate)[0], q_true))
        rms[gain] = float(np.sqrt(np.mean(e[start:-200] ** 2)))
    assert rms[1.0] < 0.96 * rms[0.0]


def test_displacement_term_stays_out_of_the_way_at_rest_and_its_parameter_is_checked():
    rng = np.random.default_rng(4)
    q_true, gyr, acc, _ = simulate([0, 0, 0], rotation_ypr(0, 0.1, -0.2), 600, 100.0, rng)
    out = [VestibularFilter(n_particles=512, seed=1, params=FilterParams(disp_gain=g))
           .process(gyr, acc, 0.01)[0] for g in (0.0, 1.0)]
    e = [np.degrees(inclination_error(q, q_true))[-200:].max() for q in out]
    assert abs(e[1] - e[0]) < 0.05
    assert FilterParams().displacement_coef() == pytest.approx(
        (1 / 1.2 ** 2 / (1 / 1.2 ** 2 - 2 / 3.0 ** 2)) ** 2)
    assert FilterParams(grav_stages=1).displacement_coef() == 0.0
    for bad in (-1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="disp_gain"):
            FilterParams(disp_gain=bad)
