"""Numba kernels of the vestibular particle filter (imported lazily by :mod:`.particle`).

One call advances the particle set over a chunk of samples; random numbers come in as arrays
drawn by the filter's own ``numpy.random.Generator`` (so every run is seeded and owned by its
filter object).

Layout: ``q`` (N, 4) particle attitudes Θ as unit quaternions w, x, y, z (sensor → world),
``om`` (N, 3) particle angular velocities Ω (rad/s, sensor frame), ``logw`` (N,) log weights.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# parameter vector layout (see particle.FilterParams.vector)
(P_SIGMA_OMEGA, P_GYRO_DENSITY, P_SIGMA_F2, P_DT_REF, P_G, P_RESAMPLE, P_GAP,
 P_GAP_WALK, P_BURST_P, P_SIGMA_F2_BURST, P_BIAS_TAU, P_BIAS_GATE, P_BIAS_LIMIT,
 P_BIAS_SPREAD, P_REST_GYR, P_REST_ACC, P_REST_MIN, P_REST_TAU, P_REST_WINDOW,
 P_GRAV_TAU, P_GRAV_VAR, P_GRAV_STAGES, P_ADAPT_GAIN, P_ADAPT_TAU,
 P_BIAS_ACC_GATE, P_LONG_TAU, P_LONG_VAR, P_LONG_WREF, P_LONG_AREF, P_SCALE_SD,
 P_MB_VAR, P_MB_FORGET, P_MB_TAU, P_MB_VAR0, P_MB_VAR_REST, P_MB_AREF,
 P_DISP) = range(37)
N_PAR = 37
# gravity low-pass state layout: two first-order stages (sensor frame), a started flag, the
# adaptive mean square, the age, the long Butterworth low-pass and its rate, the mean square rate,
# the mean square disagreement of the short and long estimates
(G_L1, G_L2, G_INIT, G_AVAR, G_AGE, G_B1, G_B2, G_W2, G_DISP) = (0, 3, 6, 7, 8, 9, 12, 15, 16)
GRAV_STATE_SIZE = 17

# rest-detector state layout (see particle.VestibularFilter._rest)
(R_LPG, R_LPA, R_T, R_CAND_T, R_CAND, R_INIT, R_SEEN) = (0, 3, 6, 7, 8, 11, 12)
REST_STATE_SIZE = 13

# motion bias estimator state: covariance P (3×3, row-major), low-passed first two rows of Θ
# (2×3), low-passed first two components of Θ·bias, a started flag
(M_P, M_LR, M_LRB, M_INIT) = (0, 9, 15, 17)
MBIAS_STATE_SIZE = 18


@njit(error_model="numpy", cache=True, nogil=True, inline="always")
def _mean_turn(qprev, mw, mx, my, mz):
    """The rotation vector (rad, sensor frame) from the step's previous mean attitude
    ``qprev`` (4,) to its new one (w, x, y, z): what the mean turned by this step."""
    pw = qprev[0]
    px = -qprev[1]
    py = -qprev[2]
    pz = -qprev[3]
    rw = pw * mw - px * mx - py * my - pz * mz
    rx = pw * mx + px * mw + py * mz - pz * my
    ry = pw * my - px * mz + py * mw + pz * mx
    rz = pw * mz + px * my - py * mx + pz * mw
    if rw < 0.0:
        rw, rx, ry, rz = -rw, -rx, -ry, -rz
    sh = math.sqrt(rx * rx + ry * ry + rz * rz)
    f = 2.0 if sh < 1e-12 else 2.0 * math.atan2(sh, rw) / sh
    return f * rx, f * ry, f * rz


@njit(error_model="numpy", cache=True, nogil=True)
def _motion_bias_step(par, mb, bias, c0, c1, c2, dt, r0x, r0y, r0z, r1x, r1y, r1z, at_rest,
                      learn, avar):
    """Gyro bias learnt in motion, by a Kalman filter on the bias (after VQF's motion bias
    estimation, Laidig & Seel, Information Fusion 90:187-204, 2023, §3.4).

    The measurement is the horizontal rate (world frame) at which gravity corrects the mean
    attitude beyond the debiased gyro, −Θ c / dt, c (c0, c1, c2) the sensor-frame correction
    rotation vector (rad) of this step: a bias error δb drives the attitude by δb and gravity
    pulls it back, so the correction is −Θ δb as the cloud responds, with a lag; like VQF the
    model rows (r0, r1: the first two rows of Θ) and Θ·b are low-passed with the same time
    constant (mb_tau) so that both sides lag alike. The vertical component is unobservable
    and not measured. Process noise grows the variance by (0.1°/s)² over mb_forget s; the
    measurement variance is set so that the steady state in motion is mb_var. At rest the
    rest detector sets the bias and its variance drops to mb_var_rest.
    """
    if par[P_MB_VAR] <= 0.0:
        return
    if mb[M_INIT] == 0.0:
        for i in range(9):
            mb[M_P + i] = 0.0
        for i in range(3):
            mb[M_P + 4 * i] = par[P_MB_VAR0]
    if mb[M_INIT] == 0.0 or dt > par[P_GAP]:
        mb[M_LR] = r0x
        mb[M_LR + 1] = r0y
        mb[M_LR + 2] = r0z
        mb[M_LR + 3] = r1x
        mb[M_LR + 4] = r1y
        mb[M_LR + 5] = r1z
        mb[M_LRB] = r0x * bias[0] + r0y * bias[1] + r0z * bias[2]
        mb[M_LRB + 1] = r1x * bias[0] + r1y * bias[1] + r1z * bias[2]
        mb[M_INIT] = 1.0
        return
    if at_rest:
        for i in range(9):
            mb[M_P + i] = 0.0
        for i in range(3):
            mb[M_P + 4 * i] = par[P_MB_VAR_REST]
    # (0.1°/s)² over mb_forget seconds, VQF's bias forgetting
    v = (0.1 * math.pi / 180.0) ** 2 * dt / par[P_MB_FORGET]
    for i in range(3):
        if mb[M_P + 4 * i] < par[P_MB_VAR0]:
            mb[M_P + 4 * i] += v
    k = 1.0 - math.exp(-dt / par[P_MB_TAU])
    mb[M_LR] += (r0x - mb[M_LR]) * k
    mb[M_LR + 1] += (r0y - mb[M_LR + 1]) * k
    mb[M_LR + 2] += (r0z - mb[M_LR + 2]) * k
    mb[M_LR + 3] += (r1x - mb[M_LR + 3]) * k
    mb[M_LR + 4] += (r1y - mb[M_LR + 4]) * k
    mb[M_LR + 5] += (r1z - mb[M_LR + 5]) * k
    mb[M_LRB] += (r0x * bias[0] + r0y * bias[1] + r0z * bias[2] - mb[M_LRB]) * k
    mb[M_LRB + 1] += (r1x * bias[0] + r1y * bias[1] + r1z * bias[2] - mb[M_LRB + 1]) * k
    if at_rest or not learn:
        return
    lim = par[P_BIAS_LIMIT]
    h = np.empty((2, 3))
    for j in range(3):
        h[0, j] = mb[M_LR + j]
        h[1, j] = mb[M_LR + 3 + j]
    e0 = -(r0x * c0 + r0y * c1 + r0z * c2) / dt + mb[M_LRB]
    e1 = -(r1x * c0 + r1y * c1 + r1z * c2) / dt + mb[M_LRB + 1]
    for j in range(3):
        e0 -= h[0, j] * bias[j]
        e1 -= h[1, j] * bias[j]
    e0 = min(lim, max(-lim, e0))
    e1 = min(lim, max(-lim, e1))
    pm = par[P_MB_VAR]
    w = pm * pm / v + pm
    if par[P_MB_AREF] > 0.0:
        # linear acceleration also moves the mean: the correction is a poorer measurement
        w *= 1.0 + avar / par[P_MB_AREF]
    # PHᵀ (3×2), S = W + H P Hᵀ (2×2)
    pht = np.zeros((3, 2))
    for i in range(3):
        for a in range(2):
            acc = 0.0
            for j in range(3):
                acc += mb[M_P + 3 * i + j] * h[a, j]
            pht[i, a] = acc
    s00 = w
    s01 = 0.0
    s11 = w
    for j in range(3):
        s00 += h[0, j] * pht[j, 0]
        s01 += h[0, j] * pht[j, 1]
        s11 += h[1, j] * pht[j, 1]
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    kk = np.empty((3, 2))
    for i in range(3):
        kk[i, 0] = pht[i, 0] * i00 + pht[i, 1] * i01
        kk[i, 1] = pht[i, 0] * i01 + pht[i, 1] * i11
    for i in range(3):
        bias[i] = min(lim, max(-lim, bias[i] + kk[i, 0] * e0 + kk[i, 1] * e1))
    # P ← P − K (P Hᵀ)ᵀ
    for i in range(3):
        for j in range(3):
            mb[M_P + 3 * i + j] -= kk[i, 0] * pht[j, 0] + kk[i, 1] * pht[j, 1]


@njit(error_model="numpy", cache=True, nogil=True)
def _rest_step(gx, gy, gz, ax, ay, az, dt, par, rest, bias):
    """Rest detection and the gyro bias it gives (after VQF, Laidig & Seel, Information
    Fusion 90:187-204, 2023, §3.4): gyro and accelerometer are low-passed (time constant
    rest_tau); the sensor is at rest once, for rest_min seconds, every reading stayed within
    rest_gyr (rad/s) and rest_acc (m/s²) of its low-pass and the low-passed gyro within
    bias_limit per axis. At rest the true rate is zero, so the gyro reads its bias on all three
    axes (also the vertical one, which gravity cannot reveal): the bias is set to the gyro's
    mean over the rest so far (exponential forgetting beyond rest_window seconds).
    Returns True while at rest."""
    if par[P_REST_WINDOW] <= 0.0:
        return False
    if rest[R_INIT] == 0.0 or dt > par[P_GAP]:
        # first sample, or after a gap: start the low-passes afresh
        rest[R_LPG] = gx
        rest[R_LPG + 1] = gy
        rest[R_LPG + 2] = gz
        rest[R_LPA] = ax
        rest[R_LPA + 1] = ay
        rest[R_LPA + 2] = az
        rest[R_T] = 0.0
        rest[R_CAND_T] = 0.0
        rest[R_INIT] = 1.0
        return False
    k = 1.0 - math.exp(-dt / par[P_REST_TAU])
    rest[R_LPG] += (gx - rest[R_LPG]) * k
    rest[R_LPG + 1] += (gy - rest[R_LPG + 1]) * k
    rest[R_LPG + 2] += (gz - rest[R_LPG + 2]) * k
    rest[R_LPA] += (ax - rest[R_LPA]) * k
    rest[R_LPA + 1] += (ay - rest[R_LPA + 1]) * k
    rest[R_LPA + 2] += (az - rest[R_LPA + 2]) * k
    dg = ((gx - rest[R_LPG]) ** 2 + (gy - rest[R_LPG + 1]) ** 2
          + (gz - rest[R_LPG + 2]) ** 2)
    da = ((ax - rest[R_LPA]) ** 2 + (ay - rest[R_LPA + 1]) ** 2
          + (az - rest[R_LPA + 2]) ** 2)
    lim = par[P_BIAS_LIMIT]
    if (dg >= par[P_REST_GYR] ** 2 or da >= par[P_REST_ACC] ** 2
            or abs(rest[R_LPG]) > lim or abs(rest[R_LPG + 1]) > lim
            or abs(rest[R_LPG + 2]) > lim):
        rest[R_T] = 0.0
        rest[R_CAND_T] = 0.0
        return False
    rest[R_T] += dt
    t = min(rest[R_CAND_T] + dt, par[P_REST_WINDOW])
    rest[R_CAND_T] = t
    f = dt / t
    rest[R_CAND] += (gx - rest[R_CAND]) * f
    rest[R_CAND + 1] += (gy - rest[R_CAND + 1]) * f
    rest[R_CAND + 2] += (gz - rest[R_CAND + 2]) * f
    if rest[R_T] < par[P_REST_MIN]:
        return False
    bias[0] = min(lim, max(-lim, rest[R_CAND]))
    bias[1] = min(lim, max(-lim, rest[R_CAND + 1]))
    bias[2] = min(lim, max(-lim, rest[R_CAND + 2]))
    rest[R_SEEN] = 1.0
    return True


@njit(error_model="numpy", cache=True, nogil=True)
def _rotate_back(v, o, rx, ry, rz):
    """v[o:o+3] ← R(r)ᵀ v[o:o+3], R(r) the rotation by the rotation vector r (rad)."""
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    if ang < 1e-12:
        return
    kx = rx / ang
    ky = ry / ang
    kz = rz / ang
    c = math.cos(ang)
    sn = math.sin(ang)
    x = v[o]
    y = v[o + 1]
    z = v[o + 2]
    d = (kx * x + ky * y + kz * z) * (1.0 - c)
    # Rodrigues with −r: v c − (k × v) s + k (k·v)(1 − c)
    v[o] = x * c - (ky * z - kz * y) * sn + kx * d
    v[o + 1] = y * c - (kz * x - kx * z) * sn + ky * d
    v[o + 2] = z * c - (kx * y - ky * x) * sn + kz * d


@njit(error_model="numpy", cache=True, nogil=True)
def _butter_step(grav, o1, o2, bx, by, bz, ax, ay, az, dt, tau):
    """A second-order Butterworth low-pass (damping 1/√2, natural frequency √2/τ rad/s) of
    the specific force in an inertial frame: output grav[o1:o1+3], its rate grav[o2:o2+3],
    both turned with the sensor by the debiased gyro (bx, by, bz) over dt."""
    rx = bx * dt
    ry = by * dt
    rz = bz * dt
    _rotate_back(grav, o1, rx, ry, rz)
    _rotate_back(grav, o2, rx, ry, rz)
    w0 = math.sqrt(2.0) / tau
    for c in range(3):
        u = ax if c == 0 else (ay if c == 1 else az)
        x = grav[o1 + c]
        v = grav[o2 + c] + (w0 * w0 * (u - x) - math.sqrt(2.0) * w0 * grav[o2 + c]) * dt
        grav[o2 + c] = v
        grav[o1 + c] = x + v * dt


@njit(error_model="numpy", cache=True, nogil=True)
def _gravity_step(bx, by, bz, ax, ay, az, dt, par, grav):
    """The specific force low-passed in an inertial frame, kept in the sensor frame.

    The low-pass state turns with the sensor (rotated back by the debiased gyro's step), so
    it averages the specific force as seen from a non-rotating frame (the inertial-frame
    low-pass of VQF, Laidig & Seel, Information Fusion 90:187-204, 2023, §3.2): over a
    window much longer than a head movement, the linear acceleration averages to the change
    of velocity over the window, small for a head that stays in place, and gravity remains.
    grav (GRAV_STATE_SIZE,): the stages' vectors (m/s², sensor frame), a started flag, the
    mean square of the specific force about the estimate (adaptive noise, set by the caller),
    the time since the (re)start (s), and the long Butterworth low-pass (its output and
    rate) with the mean square of the debiased gyro over its time constant ((rad/s)²).
    bx, by, bz: debiased gyro (rad/s); ax, ay, az: accelerometer (m/s²); dt: step (s).
    """
    if grav[G_INIT] == 0.0 or dt > par[P_GAP]:
        # first sample, or after a gap (the turn across it is unknown): start afresh
        for o in (G_L1, G_L2):
            grav[o] = ax
            grav[o + 1] = ay
            grav[o + 2] = az
        for c in range(3):
            grav[G_B1 + c] = grav[G_L1 + c]
            grav[G_B2 + c] = 0.0
        grav[G_W2] = 0.0
        grav[G_DISP] = 0.0
        grav[G_INIT] = 1.0
        grav[G_AGE] = 0.0
        return
    grav[G_AGE] += dt
    if par[P_LONG_TAU] > 0.0:
        _butter_step(grav, G_B1, G_B2, bx, by, bz, ax, ay, az, dt, par[P_LONG_TAU])
        kw = 1.0 - math.exp(-dt / par[P_LONG_TAU])
        grav[G_W2] += ((bx * bx + by * by + bz * bz) - grav[G_W2]) * kw
    rx = bx * dt
    ry = by * dt
    rz = bz * dt
    k = 1.0 - math.exp(-dt / par[P_GRAV_TAU])
    _rotate_back(grav, G_L1, rx, ry, rz)
    grav[G_L1] += (ax - grav[G_L1]) * k
    grav[G_L1 + 1] += (ay - grav[G_L1 + 1]) * k
    grav[G_L1 + 2] += (az - grav[G_L1 + 2]) * k
    if par[P_GRAV_STAGES] > 1.5:
        _rotate_back(grav, G_L2, rx, ry, rz)
        grav[G_L2] += (grav[G_L1] - grav[G_L2]) * k
        grav[G_L2 + 1] += (grav[G_L1 + 1] - grav[G_L2 + 1]) * k
        grav[G_L2 + 2] += (grav[G_L1 + 2] - grav[G_L2 + 2]) * k


@njit(error_model="numpy", cache=True, nogil=True)
def _systematic(w, total, u0, idx):
    """Systematic resampling (Kitagawa 1996): one uniform, N evenly spaced pointers over the
    cumulative weights ``w`` (unnormalised, summing to ``total``)."""
    n = w.shape[0]
    step = total / n
    pointer = u0 * step
    acc = w[0]
    j = 0
    for i in range(n):
        while acc < pointer and j < n - 1:
            j += 1
            acc += w[j]
        idx[i] = j
        pointer += step


@njit(error_model="numpy", cache=True, nogil=True)
def run_chunk(q, om, logw, gyr, acc, dts, normals, uniforms, par,
              out_q, out_om, out_spread, out_ess, scratch_q, scratch_om, idx, bias, qprev,
              rest, grav, mbias):
    """Advance the particles over ``gyr``/``acc`` (m, 3) with time steps ``dts`` (m,) s.

    normals (m, N, 3) standard normal draws, uniforms (m,) in [0, 1). Writes the weighted
    mean attitude out_q (m, 4), mean angular velocity out_om (m, 3), the tilt spread
    out_spread (m,) (rad, weighted RMS angle between the particles' vertical and the mean's)
    and the
    effective sample size fraction out_ess (m,). Returns the number of resamplings.

    Per sample and particle (after Laurens & Droulez, "Bayesian processing of vestibular
    information", Biological Cybernetics 2007):
    - Ω ~ P(Ω | Φ) ∝ N(Ω; 0, σΩ) N(Φ; Ω, σΦ): prior × gyro model, sampled exactly (both
      Gaussian: the optimal proposal, so the gyro's marginal likelihood is the same for every
      particle and cancels from the weights); σΦ = gyro_density / √dt.
    - Θ ← Θ · R(Ω dt): R evaluated as the exponential of the rotation vector (δr, δp, δy),
      which equals R(δy, δp, δr) to first order and is exact for a constant rate.
    - weight × P(Υ | Θ) = N(Υ; Θ⁻¹G, σA² + σΥ²), the accelerometer model with the Gaussian
      prior on A integrated out (F = Θ⁻¹(G − A) is Gaussian around Θ⁻¹G); with burst_p > 0
      the prior on A is a two-Gaussian mixture (still most of the time, σA; short bursts,
      σA_burst), so the likelihood is the same mixture; σA² is widened to adapt_gain × the
      recent mean square of the specific force about the gravity estimate L (adaptive noise).
    - weight × N(L; g·(third row of Θ), σ_grav²): L, the specific force low-passed in an
      inertial frame (:func:`_gravity_step`), is gravity plus the slow part of A, which the
      prior keeps small; trusted as the low-pass fills after a (re)start; its variance
      grows by disp × the mean square disagreement with L_long (a displacement of the head
      leaves a second-order low-pass of A holding ω0² × it, the short one more).
    - weight × N(L_long; g·(third row of Θ), σ_long² (1 + ω̄²/ω_ref²)(1 + a_ref/ā²)):
      L_long, the same through a longer Butterworth low-pass (:func:`_butter_step`), holds
      less of A but more of the gyro's error over the turn, so its variance grows with the
      mean square rate ω̄² over its window, and it counts only once the adaptive mean
      square ā² of A says the short estimate holds a burst.
    - both tempered by dt/dt_ref (a gap's by max_dt/dt_ref) so the trust put in gravity per
      second does not depend on the sample rate.
    - the drawn Ω spreads further by scale_sd × the debiased gyro's magnitude (the gyro's
      scale and axis errors grow with the rate), so gravity corrects more in fast turns.
    - the rest detector, the gravity low-pass, the bias feedback and the motion bias filter
      (:func:`_motion_bias_step`) run once per sample on the mean, so their cost does not
      grow with N.
    """
    n = q.shape[0]
    m = gyr.shape[0]
    wbuf = np.empty(n)
    so2 = par[P_SIGMA_OMEGA] ** 2
    g = par[P_G]
    n_resampled = 0
    for j in range(m):
        dt = dts[j]
        if dt <= 0.0:
            dt = 1e-6
        sp2 = par[P_GYRO_DENSITY] ** 2 / dt
        kgain = so2 / (so2 + sp2)
        s = math.sqrt(so2 * sp2 / (so2 + sp2))
        if dt > par[P_GAP]:
            # a gap: the gyro sample covers its own period only, the rotation over the rest
            # is unknown: the attitude random-walks by gap_walk (rad/√s) over the missing time
            s = math.sqrt(s * s + par[P_GAP_WALK] ** 2 * (dt - par[P_GAP]) / (dt * dt))
        # across a gap the evidence is one sample's, not the missing time's
        temper = min(dt, par[P_GAP]) / par[P_DT_REF]
        v1 = par[P_SIGMA_F2]
        v2 = par[P_SIGMA_F2_BURST]
        pb = par[P_BURST_P]
        c1 = math.log(1.0 - pb) - 1.5 * math.log(v1) if pb > 0.0 else 0.0
        c2 = math.log(pb) - 1.5 * math.log(v2) if pb > 0.0 else 0.0
        # measured gravito-inertial acceleration, seed sign: Υ = −(specific force)
        ux = -acc[j, 0]
        uy = -acc[j, 1]
        uz = -acc[j, 2]
        # rest detection: at rest the gyro reads its bias (sets ``bias``)
        at_rest = _rest_step(gyr[j, 0], gyr[j, 1], gyr[j, 2], acc[j, 0], acc[j, 1], acc[j, 2],
                             dts[j], par, rest, bias)
        # the gyro with the learnt bias taken off
        bx = gyr[j, 0] - bias[0]
        by = gyr[j, 1] - bias[1]
        bz = gyr[j, 2] - bias[2]
        gx = bx * kgain
        gy = by * kgain
        gz = bz * kgain
        if par[P_SCALE_SD] > 0.0:
            # the gyro's scale (and axis) errors grow with the rate: the drawn rate spreads
            # by scale_sd of the measured one, so in fast turns gravity corrects more
            s = math.sqrt(s * s + par[P_SCALE_SD] ** 2 * (bx * bx + by * by + bz * bz))
        use_grav = par[P_GRAV_TAU] > 0.0
        use_long = use_grav and par[P_LONG_TAU] > 0.0
        inv_vb = 0.0
        bgx = 0.0
        bgy = 0.0
        bgz = 0.0
        quiet = True
        if use_grav:
            _gravity_step(bx, by, bz, acc[j, 0], acc[j, 1], acc[j, 2], dt, par, grav)
            o = G_L2 if par[P_GRAV_STAGES] > 1.5 else G_L1
            lx = grav[o]
            ly = grav[o + 1]
            lz = grav[o + 2]
            # the accelerometer reads about the gravity estimate: no linear acceleration now
            d2 = (acc[j, 0] - lx) ** 2 + (acc[j, 1] - ly) ** 2 + (acc[j, 2] - lz) ** 2
            quiet = d2 < par[P_BIAS_ACC_GATE] ** 2
            if par[P_ADAPT_GAIN] > 0.0:
                # the prior's scale of A learnt from the data: the recent mean square of the
                # specific force about the gravity estimate (motion widens it, rest narrows it)
                ka = 1.0 - math.exp(-dt / par[P_ADAPT_TAU])
                grav[G_AVAR] += (d2 / 3.0 - grav[G_AVAR]) * ka
                v1 = max(v1, par[P_ADAPT_GAIN] * grav[G_AVAR])
            var_g = par[P_GRAV_VAR]
            if use_long and par[P_DISP] > 0.0:
                # a head that moves and comes back: each second-order low-pass of A holds
                # its ω0² × the head's displacement from its recent mean position, the
                # short one more than the long; their disagreement measures it
                ddx = lx - grav[G_B1]
                ddy = ly - grav[G_B1 + 1]
                ddz = lz - grav[G_B1 + 2]
                kd = 1.0 - math.exp(-dt / par[P_ADAPT_TAU])
                grav[G_DISP] += ((ddx * ddx + ddy * ddy + ddz * ddz) / 3.0 - grav[G_DISP]) * kd
                var_g = par[P_GRAV_VAR] + par[P_DISP] * grav[G_DISP]
            # a low-pass just (re)started holds few samples: trusted as it fills
            inv_vg = min(1.0, grav[G_AGE] / (2.0 * par[P_GRAV_TAU])) / (2.0 * var_g)
            if use_long:
                # the long low-pass, carried through the recent rotation by the gyro: its
                # error grows with the turn (gyro scale and bias errors), so its trust falls
                # with the mean square rate over its window; needed only once A was large
                bgx = grav[G_B1]
                bgy = grav[G_B1 + 1]
                bgz = grav[G_B1 + 2]
                inv_vb = (min(1.0, grav[G_AGE] / (2.0 * par[P_LONG_TAU]))
                          / (2.0 * par[P_LONG_VAR]
                             * (1.0 + grav[G_W2] / par[P_LONG_WREF] ** 2)
                             * (1.0 + par[P_LONG_AREF] / max(grav[G_AVAR], 1e-9))))
        lmax = -1e300
        for i in range(n):
            wx = gx + s * normals[j, i, 0]
            wy = gy + s * normals[j, i, 1]
            wz = gz + s * normals[j, i, 2]
            om[i, 0] = wx
            om[i, 1] = wy
            om[i, 2] = wz
            # dq = exp(ω dt / 2)
            ax = wx * dt
            ay = wy * dt
            az = wz * dt
            ang = math.sqrt(ax * ax + ay * ay + az * az)
            if ang < 1e-9:
                c = 1.0
                sk = 0.5
            else:
                c = math.cos(0.5 * ang)
                sk = math.sin(0.5 * ang) / ang
            dw = c
            dx = ax * sk
            dy = ay * sk
            dz = az * sk
            qw = q[i, 0]
            qx = q[i, 1]
            qy = q[i, 2]
            qz = q[i, 3]
            nw = qw * dw - qx * dx - qy * dy - qz * dz
            nx = qw * dx + qx * dw + qy * dz - qz * dy
            ny = qw * dy - qx * dz + qy * dw + qz * dx
            nz = qw * dz + qx * dy - qy * dx + qz * dw
            inv = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
            nw *= inv
            nx *= inv
            ny *= inv
            nz *= inv
            q[i, 0] = nw
            q[i, 1] = nx
            q[i, 2] = ny
            q[i, 3] = nz
            # Θ⁻¹ G with G = (0, 0, −g): −g × (third row of Θ)
            fx = -g * 2.0 * (nx * nz - nw * ny)
            fy = -g * 2.0 * (ny * nz + nw * nx)
            fz = -g * (1.0 - 2.0 * (nx * nx + ny * ny))
            ex = ux - fx
            ey = uy - fy
            ez = uz - fz
            e2 = ex * ex + ey * ey + ez * ez
            if pb > 0.0:
                # A from a two-part prior: mostly still, now and then a burst
                l1 = c1 - e2 / (2.0 * v1)
                l2 = c2 - e2 / (2.0 * v2)
                if l1 > l2:
                    ll = l1 + math.log1p(math.exp(l2 - l1))
                else:
                    ll = l2 + math.log1p(math.exp(l1 - l2))
            else:
                ll = -e2 / (2.0 * v1)
            if use_grav:
                hx = lx + fx
                hy = ly + fy
                hz = lz + fz
                ll -= (hx * hx + hy * hy + hz * hz) * inv_vg
                if use_long:
                    hx = bgx + fx
                    hy = bgy + fy
                    hz = bgz + fz
                    ll -= (hx * hx + hy * hy + hz * hz) * inv_vb
            lw = logw[i] + temper * ll
            logw[i] = lw
            if lw > lmax:
                lmax = lw
        # normalise, effective sample size, weighted means
        wsum = 0.0
        w2 = 0.0
        for i in range(n):
            logw[i] -= lmax
            w = math.exp(logw[i])
            wbuf[i] = w
            wsum += w
            w2 += w * w
        inv_wsum = 1.0 / wsum
        ess = wsum * wsum / (w2 * n)
        out_ess[j] = ess
        mw = 0.0
        mx = 0.0
        my = 0.0
        mz = 0.0
        ox = 0.0
        oy = 0.0
        oz = 0.0
        rw = q[0, 0]
        rx = q[0, 1]
        ry = q[0, 2]
        rz = q[0, 3]
        for i in range(n):
            w = wbuf[i] * inv_wsum
            sgn = 1.0
            if q[i, 0] * rw + q[i, 1] * rx + q[i, 2] * ry + q[i, 3] * rz < 0.0:
                sgn = -1.0
            mw += sgn * w * q[i, 0]
            mx += sgn * w * q[i, 1]
            my += sgn * w * q[i, 2]
            mz += sgn * w * q[i, 3]
            ox += w * om[i, 0]
            oy += w * om[i, 1]
            oz += w * om[i, 2]
        inv = 1.0 / math.sqrt(mw * mw + mx * mx + my * my + mz * mz)
        mw *= inv
        mx *= inv
        my *= inv
        mz *= inv
        if mw < 0.0:
            mw, mx, my, mz = -mw, -mx, -my, -mz
        # tilt spread: angle between each particle's "up" (third row of Θ) and the mean's;
        # the heading about the vertical is unobservable from gravity and left out
        uz_x = 2.0 * (mx * mz - mw * my)
        uz_y = 2.0 * (my * mz + mw * mx)
        uz_z = 1.0 - 2.0 * (mx * mx + my * my)
        spread2 = 0.0
        for i in range(n):
            w = wbuf[i] * inv_wsum
            qw = q[i, 0]
            qx = q[i, 1]
            qy = q[i, 2]
            qz = q[i, 3]
            d = (2.0 * (qx * qz - qw * qy) * uz_x + 2.0 * (qy * qz + qw * qx) * uz_y
                 + (1.0 - 2.0 * (qx * qx + qy * qy)) * uz_z)
            x = 1.0 - d
            if x < 0.02:
                # acos(1 − x)² by its series (exact to ~1e-7 below 11°), cheaper than acos
                a2 = x * (2.0 + x * (1.0 / 3.0 + x * (8.0 / 45.0)))
                if a2 < 0.0:
                    a2 = 0.0
            else:
                a = math.acos(max(-1.0, d))
                a2 = a * a
            spread2 += w * a2
        out_q[j, 0] = mw
        out_q[j, 1] = mx
        out_q[j, 2] = my
        out_q[j, 3] = mz
        out_om[j, 0] = ox
        out_om[j, 1] = oy
        out_om[j, 2] = oz
        out_spread[j] = math.sqrt(spread2)
        if par[P_MB_VAR] > 0.0:
            # the correction gravity imposed on the mean beyond the debiased gyro this step
            tx, ty, tz = _mean_turn(qprev, mw, mx, my, mz)
            _motion_bias_step(par, mbias, bias, tx - bx * dt, ty - by * dt,
                              tz - bz * dt, dts[j],
                              1.0 - 2.0 * (my * my + mz * mz), 2.0 * (mx * my - mw * mz),
                              2.0 * (mx * mz + mw * my), 2.0 * (mx * my + mw * mz),
                              1.0 - 2.0 * (mx * mx + mz * mz), 2.0 * (my * mz - mw * mx),
                              at_rest, out_spread[j] < par[P_BIAS_SPREAD], grav[G_AVAR])
        # gyro-bias integral feedback (an extension of the model, like the integral
        # term of Mahony et al. 2008): the mean turns by what the (corrected) gyro says plus
        # the correction gravity imposes; a lasting correction is a bias. Learnt only on slow
        # turns (at speed the cloud's lag dominates), once the tilt is known, and only its
        # horizontal part (the heading's is unobservable: just the jitter of the mean).
        tau = par[P_BIAS_TAU]
        if (tau > 0.0 and not at_rest and quiet and dts[j] <= par[P_GAP]
                and out_spread[j] < par[P_BIAS_SPREAD]
                and math.sqrt(bx * bx + by * by + bz * bz) < par[P_BIAS_GATE]):
            tx, ty, tz = _mean_turn(qprev, mw, mx, my, mz)
            cx = tx - bx * dt
            cy = ty - by * dt
            cz = tz - bz * dt
            d = cx * uz_x + cy * uz_y + cz * uz_z
            cx -= d * uz_x
            cy -= d * uz_y
            cz -= d * uz_z
            lim = par[P_BIAS_LIMIT]
            bias[0] = min(lim, max(-lim, bias[0] - cx / tau))
            bias[1] = min(lim, max(-lim, bias[1] - cy / tau))
            bias[2] = min(lim, max(-lim, bias[2] - cz / tau))
        qprev[0] = mw
        qprev[1] = mx
        qprev[2] = my
        qprev[3] = mz
        # resample: a new set drawn from the old with probability w
        if ess < par[P_RESAMPLE]:
            _systematic(wbuf, wsum, uniforms[j], idx)
            for i in range(n):
                k = idx[i]
                scratch_q[i, 0] = q[k, 0]
                scratch_q[i, 1] = q[k, 1]
                scratch_q[i, 2] = q[k, 2]
                scratch_q[i, 3] = q[k, 3]
                scratch_om[i, 0] = om[k, 0]
                scratch_om[i, 1] = om[k, 1]
                scratch_om[i, 2] = om[k, 2]
            for i in range(n):
                q[i, 0] = scratch_q[i, 0]
                q[i, 1] = scratch_q[i, 1]
                q[i, 2] = scratch_q[i, 2]
                q[i, 3] = scratch_q[i, 3]
                om[i, 0] = scratch_om[i, 0]
                om[i, 1] = scratch_om[i, 1]
                om[i, 2] = scratch_om[i, 2]
                logw[i] = 0.0
            n_resampled += 1
    return n_resampled


def warm_up() -> None:
    """Compile (or load from cache) with tiny arrays."""
    n, m = 4, 2
    q = np.zeros((n, 4))
    q[:, 0] = 1.0
    args = (q, np.zeros((n, 3)), np.zeros(n), np.zeros((m, 3)), np.tile([0, 0, 9.8], (m, 1)),
            np.full(m, 0.01), np.zeros((m, n, 3), dtype=np.float32), np.full(m, 0.5),
            np.array([10.0, 0.01, 1.0, 0.01, 9.8, 0.5, 0.1, 0.1, 0.1, 9.0, 10.0, 0.3, 0.1,
                      0.03, 0.03, 0.5, 1.5, 0.5, 10.0, 3.0, 0.01, 2.0, 1.0, 2.0, 1.0, 3.0,
                      0.005, 3.0, 0.0, 0.0, 0.0, 100.0, 3.0, 1e-4, 1e-7, 0.0, 0.0]),
            np.zeros((m, 4)),
            np.zeros((m, 3)), np.zeros(m), np.zeros(m), np.zeros((n, 4)), np.zeros((n, 3)),
            np.zeros(n, dtype=np.int64), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(REST_STATE_SIZE), np.zeros(GRAV_STATE_SIZE), np.zeros(MBIAS_STATE_SIZE))
    run_chunk(*args)
