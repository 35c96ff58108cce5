"""The vestibular particle filter: attitude from gyro and accelerometer.

After Laurens & Droulez, "Bayesian processing of vestibular information", Biological
Cybernetics 96:389-404, 2007, as the IMPEP system uses it (Ferreira, Lobo, Bessière,
Castelo-Branco, Dias, "A Bayesian framework for active artificial perception", IEEE Trans.
Cybernetics 43(2), 2013).

State per particle ξ = (Θ, Ω, A, F): attitude Θ (sensor → world, a rotation), angular
velocity Ω (rad/s, sensor frame), geocentric linear acceleration A and the gravito-inertial
acceleration F = Θ⁻¹(G − A) (m/s²). Priors favour low rotation rates and low accelerations:
Ω ~ N(0, σΩ); A = A_fast + A_slow with A_slow, A's average over a few seconds, held near
zero (a head that moves stays near where it is: the average of A over a window is the change
of velocity over it divided by its length) and A_fast of a scale learnt from the data.
Sensor models Φ = Ω + η_Φ (gyro) and Υ = F + η_Υ (accelerometer); dynamics
Θ ← Θ · R(δy, δp, δr).

Conventions. The world frame has z up; G = (0, 0, −g), so F points *down* at rest, while a
MEMS accelerometer reports the specific force, which points *up* at rest: the filter feeds the
model Υ = −acc. Yaw about the vertical is unobservable without a magnetometer: it starts at 0
and follows the gyro. Initial roll and pitch come from the first accelerometer sample (the
unit is assumed at rest when the filter starts).

Inference: N particles; per sample every particle draws Ω from the prior combined with the
gyro model (both Gaussian, so this is exact and the gyro's marginal likelihood cancels from
the weights), rotates, and is weighted by two accelerometer terms, A integrated out of each:
- the sample itself, N(Υ; Θ⁻¹G, σ_fast²): σ_fast² = σA² + σΥ², widened to adapt_gain times
  the recent mean square of the specific force about the gravity estimate (adaptive noise:
  translations widen it, rest narrows it);
- the gravity estimate: the specific force low-passed in an inertial frame (the low-pass
  state turns with the debiased gyro, as VQF does: Laidig & Seel, "VQF: Highly accurate IMU
  orientation estimation with bias estimation and magnetic disturbance rejection",
  Information Fusion 90:187-204, 2023), N(L; Θ⁻¹(−G), σ_grav²): gravity plus A_slow;
- a longer gravity estimate (VQF's second-order Butterworth form and time constant), whose
  error is mostly the gyro's, carried through the turn: its variance grows with the recent
  mean square rotation rate and falls with the recent linear acceleration (so it speaks
  after bursts of acceleration, when the short one still holds the burst, and keeps quiet
  through fast turns and when the head has not been accelerating);
- the short estimate's own variance grows with its recent disagreement with the long one:
  a head that moves and comes back leaves each low-pass holding its squared natural
  frequency times the displacement, the short one about three times what the long one does
  (FilterParams.disp_gain).
Systematic resampling when the effective sample size falls below a fraction of N.

Gyro bias. The gyro is used less a bias estimate, learnt while the unit is at rest (rest
detection after VQF): at rest the true rate is zero, so the gyro's mean over the rest is its
bias on all three axes, including the one about the vertical that gravity cannot reveal; and
while moving, an integral feedback from the corrections gravity imposes on the mean during
slow turns (``FilterParams.bias_tau``, like the integral term of Mahony, Hamel, Pflimlin,
"Nonlinear complementary filters on the special orthogonal group", IEEE Trans. Automatic
Control 53(5), 2008); and in motion at any rate, a Kalman filter on the bias fed by the
horizontal correction rate gravity imposes on the mean, with the model rows low-passed so
both sides lag alike (VQF's motion bias estimation, Laidig & Seel 2023, §3.4), its
measurement noise widened by recent linear acceleration. All run inside the kernel, per step;
:attr:`VestibularFilter.bias`
holds the estimate and :attr:`VestibularFilter.at_rest` says whether the unit is held still.

Bad input. Non-finite samples and steps ≤ 0 s raise ValueError (say which sample to drop). A
step longer than max_dt is a gap the cloud bridges by an attitude random walk (counted in
:attr:`VestibularFilter.gaps`); one longer than max_gap cannot be bridged: the filter
re-levels from that sample's accelerometer, keeping its heading and gyro bias (counted in
:attr:`VestibularFilter.resets`). No input makes the attitude NaN.
The kernel releases the GIL (numba ``nogil``), so reader threads can filter beside the main loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from impep.geometry import matrix_from_quat, quat_from_matrix, rotation_ypr

G_STD = 9.80665  # m/s²
#: the gyro bias is learnt only once the tilt is known this well (rad)
BIAS_SPREAD_GATE = math.radians(2.0)


@dataclass(frozen=True)
class FilterParams:
    """Model parameters (SI units).

    sigma_omega: prior std of each angular-velocity component Ω (rad/s).
    gyro_density: gyro noise density (rad/s/√Hz); σΦ = gyro_density/√dt for a sample of
        period dt. It also carries the unmodelled gyro bias drift, so it is larger than a
        data sheet's figure.
    sigma_a: prior std of the fast linear acceleration A per component (m/s²), the floor of
        its adaptive scale.
    sigma_upsilon: accelerometer noise std σΥ (m/s²).
    dt_ref: the period (s) at which sigma_a, sigma_upsilon and sigma_grav hold; the
        accelerometer evidence is tempered by dt/dt_ref so the filter trusts gravity as much
        per second at any rate (across a gap, as one sample of max_dt).
    resample_below: resample when ESS/N falls below this (1.0 = every step).
    max_dt: a step longer than this (s) is a gap; gap_walk (rad/√s) is the attitude random
        walk over the missing time.
    max_gap: a step longer than this (s) is not bridged: the filter re-levels (a reset).
    init_spread: std of the initial attitude cloud about the gravity-levelled start (rad).
    g: gravity magnitude (m/s²).
    bias_tau: time constant (s) of the gyro-bias integral feedback while moving, 0 to switch
        it off. It learns only on slow turns (bias_gate), once the tilt is known (spread
        below 2°), and only the bias's horizontal part.
    bias_limit: largest bias magnitude per axis it may estimate (rad/s).
    bias_gate: the feedback learns only while the gyro reads less than this (rad/s).
    bias_acc_gate: the feedback learns only while the accelerometer is within this (m/s²) of
        the gravity estimate (inf: always).
    rest_gyr, rest_acc, rest_min, rest_tau: rest detection (after VQF: thresholds on the
        deviation of gyro and accelerometer from their low-pass of time constant rest_tau s,
        held for rest_min s). At rest the gyro reads its bias on all three axes, so the bias
        is set to its mean over the rest.
    rest_window: the rest mean forgets beyond this many seconds; 0 switches it off.
    burst_p, sigma_a_burst: the prior on A_fast as a mixture, N(0, σA) with probability
        1 − burst_p and N(0, σA_burst) with burst_p (short bursts of acceleration allowed);
        burst_p = 0 is a single Gaussian.
    grav_tau: time constant (s) of each stage of the inertial-frame low-pass of the specific
        force (the gravity estimate); 0 switches that term off.
    grav_stages: 1 or 2 first-order stages (2 attenuates head movements more for the lag).
    sigma_grav: std (m/s², at dt_ref) of the gravity estimate about gravity: A_slow's scale.
    adapt_gain, adapt_tau: the fast term's variance is at least adapt_gain × the mean square
        per axis of the specific force about the gravity estimate, low-passed over adapt_tau
        s (adapt_gain 0 switches it off).
    long_tau, sigma_long, long_rate_ref: a second, longer gravity estimate: the specific
        force through a second-order Butterworth low-pass (natural frequency √2/long_tau
        rad/s, VQF's filter form) in the inertial frame, weighted by N(L_long; Θ⁻¹(−G),
        σ²), σ² = sigma_long² (1 + ω̄²/long_rate_ref²) with ω̄² the mean square of the debiased
        gyro over long_tau s; long_tau 0 switches it off. Why: after a burst of linear
        acceleration the short estimate still holds the burst's average for a few seconds
        and the filter followed it; the long one averages the burst out, but carried
        through a fast turn it inherits the gyro's scale and bias errors, hence the trust
        falling with the rate. long_tau 3 s is VQF's accelerometer time constant;
        sigma_long 0.07 m/s² (tighter than sigma_grav: it holds less of A) and
        long_rate_ref 3 rad/s (it still counts half in turns of 3 rad/s, hardly in the
        10 rad/s of BROAD's fast rotations) were the best of a small grid on the benchmark.
    long_acc_ref: the long estimate's variance is also × (1 + long_acc_ref/ā²), ā² the
        adaptive mean square of the specific force about the short estimate (m²/s²): it
        speaks when the head has been accelerating, the case it is for, and stays out of
        the way when the short estimate is clean (0: always on). 1 m²/s²: an always-on long
        estimate cost the fake head's PTU sweeps (quiet, where its gyro-carried error shows)
        about 0.013°; at 1 the sweeps are as without it and the BROAD gain after bursts
        stays.

    scale_sd: the gyro's scale and axis errors, as a rate noise proportional to the
        measured rate: the drawn Ω spreads by an extra scale_sd × |Φ − bias| (rad/s), so in
        fast turns the cloud widens and gravity corrects more (0: off).
    mbias_sigma, mbias_forget, mbias_tau, mbias_sigma_init, mbias_sigma_rest, mbias_acc_ref:
        the gyro bias learnt in motion by a Kalman filter (after VQF's motion bias
        estimation, Laidig & Seel 2023): steady-state std in motion mbias_sigma (rad/s; 0
        switches it off), the variance grows by (0.1°/s)² over mbias_forget s, the model
        rows are low-passed over mbias_tau s, the variance starts at mbias_sigma_init² and
        falls to mbias_sigma_rest² at rest; the measurement variance is × (1 + ā²/
        mbias_acc_ref), ā² the adaptive mean square of the specific force about the gravity
        estimate (m²/s²; 0: not widened), since linear acceleration also moves the mean.
        0.05°/s (VQF's default is 0.1°/s) with mbias_acc_ref 1 m²/s² and scale_sd 0.007
        were the best of a small grid on the benchmark; without the acceleration term the
        tapping trial lost, without scale_sd the vibration trial.

    disp_gain: the short gravity estimate's variance grows by disp_gain × c × D, D the mean
        square per axis (over adapt_tau s) of its disagreement with the long estimate, c =
        (ω_s²/(ω_s² − ω_l²))² from the two low-passes (:meth:`displacement_coef`; 0: off).
        Why: a head that moves and comes back has no net velocity, but a second-order
        low-pass of its acceleration (impulse response h, h(0) = 0, h'(0) = ω0²) is, by
        integrating by parts twice, ω0² times its displacement from a recent weighted mean
        position; the short low-pass (ω_s² = 1/grav_tau²) holds ω_s²/ω_l² (about 3) times
        what the long one (ω_l² = 2/long_tau²) holds, so their disagreement is (ω_s² − ω_l²)
        × the displacement, and the short estimate's error ω_s² × it. Vibration and turns
        hardly move the two apart, so unlike the adaptive mean square ā² this does not
        distrust the short estimate under a vibrating phone. 1 is the model's value, not fit.

    The defaults were chosen on the benchmark (benchmarks/bench_inertial.py): the BROAD trials
    and the emulated MTi on the fake head, one setting for all.
    """

    sigma_omega: float = 10.0
    gyro_density: float = 0.002
    sigma_a: float = 0.3
    sigma_upsilon: float = 0.1
    dt_ref: float = 0.01
    resample_below: float = 0.5
    max_dt: float = 0.05
    max_gap: float = 1.0
    gap_walk: float = 0.3
    init_spread: float = math.radians(5.0)
    g: float = G_STD
    bias_tau: float = 10.0
    burst_p: float = 0.0
    sigma_a_burst: float = 4.0
    bias_limit: float = math.radians(5.0)
    bias_gate: float = 0.3
    rest_gyr: float = math.radians(2.0)
    rest_acc: float = 0.5
    rest_min: float = 1.5
    rest_tau: float = 0.5
    rest_window: float = 10.0
    grav_tau: float = 1.2
    sigma_grav: float = 0.1
    grav_stages: int = 2
    adapt_gain: float = 0.5
    adapt_tau: float = 1.0
    bias_acc_gate: float = math.inf
    long_tau: float = 3.0
    sigma_long: float = 0.07
    long_rate_ref: float = 3.0
    long_acc_ref: float = 1.0
    scale_sd: float = 0.007
    mbias_sigma: float = math.radians(0.05)
    mbias_forget: float = 100.0
    mbias_tau: float = 3.0
    mbias_sigma_init: float = math.radians(0.5)
    mbias_sigma_rest: float = math.radians(0.03)
    mbias_acc_ref: float = 1.0
    disp_gain: float = 1.0

    def __post_init__(self) -> None:
        for name in ("sigma_omega", "gyro_density", "sigma_a", "sigma_upsilon", "dt_ref",
                     "max_dt", "g", "sigma_grav", "adapt_tau", "mbias_forget", "mbias_tau",
                     "mbias_sigma_init", "mbias_sigma_rest"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterParams.{name} must be a finite number > 0, got {v!r}")
        for name in ("gap_walk", "init_spread", "bias_tau", "bias_limit", "sigma_a_burst",
                     "bias_gate", "grav_tau", "adapt_gain", "scale_sd", "mbias_sigma",
                     "mbias_acc_ref", "disp_gain"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"FilterParams.{name} must be a finite number >= 0, got {v!r}")
        if not (math.isfinite(self.long_acc_ref) and self.long_acc_ref >= 0):
            raise ValueError(f"FilterParams.long_acc_ref must be a finite number >= 0, got "
                             f"{self.long_acc_ref!r}")
        for name in ("sigma_long", "long_rate_ref"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterParams.{name} must be a finite number > 0, got {v!r}")
        if not (math.isfinite(self.long_tau) and self.long_tau >= 0):
            raise ValueError(f"FilterParams.long_tau must be a finite number >= 0 (0: off), "
                             f"got {self.long_tau!r}")
        for name in ("rest_gyr", "rest_acc", "rest_min", "rest_tau"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"FilterParams.{name} must be a finite number > 0, got {v!r}")
        if self.grav_stages not in (1, 2):
            raise ValueError(f"FilterParams.grav_stages must be 1 or 2, got {self.grav_stages!r}")
        if not self.bias_acc_gate > 0:
            raise ValueError(f"FilterParams.bias_acc_gate must be > 0 (inf: no gate), got "
                             f"{self.bias_acc_gate!r}")
        if not (math.isfinite(self.max_gap) and self.max_gap >= self.max_dt):
            raise ValueError(f"FilterParams.max_gap must be a finite number >= max_dt "
                             f"({self.max_dt!r} s), got {self.max_gap!r}")
        if not (math.isfinite(self.rest_window) and self.rest_window >= 0):
            raise ValueError(f"FilterParams.rest_window must be a finite number >= 0, got "
                             f"{self.rest_window!r}")
        if not 0.0 <= self.burst_p < 1.0:
            raise ValueError(f"FilterParams.burst_p must be in [0, 1), got {self.burst_p!r}")
        if not 0.0 <= self.resample_below <= 1.0:
            raise ValueError(f"FilterParams.resample_below must be in [0, 1], got "
                             f"{self.resample_below!r}")

    def displacement_coef(self) -> float:
        """(ω_s² / (ω_s² − ω_l²))²: the short gravity estimate's error variance per unit mean
        square disagreement with the long one, for a displacement (see disp_gain); 0 when
        the model does not apply (one stage, or no long estimate)."""
        if self.grav_tau <= 0 or self.long_tau <= 0 or self.grav_stages != 2:
            return 0.0
        ws = 1.0 / self.grav_tau ** 2
        wl = 2.0 / self.long_tau ** 2
        return (ws / (ws - wl)) ** 2 if ws > wl else 0.0

    def vector(self, n: int) -> np.ndarray:
        """The kernel's parameter vector (see :mod:`.kernels`)."""
        return np.array([self.sigma_omega, self.gyro_density,
                         self.sigma_a ** 2 + self.sigma_upsilon ** 2, self.dt_ref, self.g,
                         self.resample_below, self.max_dt, self.gap_walk, self.burst_p,
                         self.sigma_a_burst ** 2 + self.sigma_upsilon ** 2, self.bias_tau,
                         self.bias_gate, self.bias_limit, BIAS_SPREAD_GATE, self.rest_gyr,
                         self.rest_acc, self.rest_min, self.rest_tau, self.rest_window,
                         self.grav_tau, self.sigma_grav ** 2, self.grav_stages,
                         self.adapt_gain, self.adapt_tau, min(self.bias_acc_gate, 1e150),
                         self.long_tau, self.sigma_long ** 2, self.long_rate_ref,
                         self.long_acc_ref, self.scale_sd, self.mbias_sigma ** 2,
                         self.mbias_forget, self.mbias_tau, self.mbias_sigma_init ** 2,
                         self.mbias_sigma_rest ** 2, self.mbias_acc_ref,
                         self.disp_gain * self.displacement_coef()],
                        dtype=float)


@dataclass(frozen=True)
class InertialEstimate:
    """What the filter believes after a sample.

    quat (4,) w x y z sensor → world; matrix (3, 3) the same rotation Θ; omega (3,) rad/s in the
    sensor frame; spread (rad): weighted RMS of the particles' tilt about the mean's, i.e. how
    sure the filter is of the vertical (the heading about it is unobservable from gravity and
    random-walks; it is not in the spread);
    linear_acc (3,) m/s² the posterior mean of A in the world frame; ess: effective sample
    size as a fraction of N; t: the sample's time (s) if given.
    """

    quat: np.ndarray
    matrix: np.ndarray
    omega: np.ndarray
    spread: float
    linear_acc: np.ndarray
    ess: float
    t: float | None = None

    @property
    def inclination(self) -> float:
        """Angle between the sensor's z axis and the vertical (rad)."""
        return float(np.arccos(np.clip(self.matrix[2, 2], -1.0, 1.0)))


def level_attitude(acc: np.ndarray) -> np.ndarray:
    """Θ (3, 3) with yaw 0 whose roll and pitch make the accelerometer reading point up.

    Uses the Z-Y-X convention of :func:`impep.geometry.rotation_ypr`.
    """
    a = np.asarray(acc, dtype=float)
    norm = float(np.linalg.norm(a))
    if not (np.all(np.isfinite(a)) and norm > 1e-6):
        raise ValueError(f"cannot level from accelerometer reading {a.tolist()}: need a "
                         f"finite non-zero vector (m/s²)")
    roll = math.atan2(a[1], a[2])
    pitch = math.atan2(-a[0], math.hypot(a[1], a[2]))
    return rotation_ypr(0.0, pitch, roll)


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2],
                    axis=-1)


@dataclass
class VestibularFilter:
    """The particle filter over a stream: :meth:`update` per sample or :meth:`process` arrays.

    Parameters
    ----------
    n_particles : int
        Particles (3,072 as in the IMPEP system).
    seed : int
        Seed of the filter's own random generator: equal seeds give equal estimates.
    params : FilterParams
        Model parameters.
    chunk : int
        Steps of random draws made at a time (and the longest kernel call); the estimates
        do not depend on it being split into calls of :meth:`update` or :meth:`process`.
    """

    n_particles: int = 3072
    seed: int = 0
    params: FilterParams = field(default_factory=FilterParams)
    chunk: int = 64

    def __post_init__(self) -> None:
        if int(self.chunk) != self.chunk or self.chunk < 1:
            raise ValueError(f"chunk must be an integer >= 1, got {self.chunk!r}")
        if int(self.n_particles) != self.n_particles or self.n_particles < 2:
            raise ValueError(f"n_particles must be an integer >= 2, got {self.n_particles!r}")
        from . import kernels   # numba: imported only when a filter is built

        self._k = kernels
        self.n_particles = int(self.n_particles)
        self.rng = np.random.default_rng(self.seed)
        n = self.n_particles
        self.q = np.zeros((n, 4))
        self.q[:, 0] = 1.0
        self.om = np.zeros((n, 3))
        self.logw = np.zeros(n)
        self._sq = np.zeros((n, 4))
        self._som = np.zeros((n, 3))
        self._idx = np.zeros(n, dtype=np.int64)
        self._par = self.params.vector(n)
        # the kernel reads the vector by position: a mismatch is a programming error
        assert len(self._par) == kernels.N_PAR
        self.initialised = False
        self.last: InertialEstimate | None = None
        self.gaps = 0
        #: gaps longer than FilterParams.max_gap: the filter re-levelled from the accelerometer
        self.resets = 0
        self.resamplings = 0
        self.updates = 0
        self._t_last: float | None = None
        self._last_acc = np.array([0.0, 0.0, self.params.g])
        #: gyro bias estimate (rad/s), learnt by the kernel at rest (and by FilterParams.bias_tau)
        self.bias = np.zeros(3)
        self._qprev = np.array([1.0, 0.0, 0.0, 0.0])
        #: rest detector state (see kernels._rest_step)
        self._rest = np.zeros(kernels.REST_STATE_SIZE)
        self._grav = np.zeros(kernels.GRAV_STATE_SIZE)
        self._mbias = np.zeros(kernels.MBIAS_STATE_SIZE)
        self._pool = np.zeros((0, n, 3), dtype=np.float32)
        self._pool_u = np.zeros(0)
        self._pool_pos = self.chunk

    # -- set-up
    def initialise(self, acc: np.ndarray, attitude: np.ndarray | None = None) -> None:
        """Start the cloud at ``attitude`` (3, 3), or levelled from the accelerometer ``acc``."""
        R = level_attitude(acc) if attitude is None else np.asarray(attitude, dtype=float)
        q0 = quat_from_matrix(R)
        n = self.n_particles
        v = self.rng.standard_normal((n, 3)) * (self.params.init_spread / 2.0)
        dq = np.concatenate([np.ones((n, 1)), v], axis=1)
        dq /= np.linalg.norm(dq, axis=1, keepdims=True)
        self.q[:] = _quat_mul(np.broadcast_to(q0, (n, 4)), dq)
        self.om[:] = 0.0
        self.logw[:] = 0.0
        self._rest[:] = 0.0
        self._grav[:] = 0.0
        self._mbias[:] = 0.0
        self.initialised = True
        self._last_acc = np.asarray(acc, dtype=float)
        self.last = self._estimate(q0, np.zeros(3), self.params.init_spread, 1.0, None)

    # -- stepping
    def update(self, gyr: np.ndarray, acc: np.ndarray, dt: float | None = None, *,
               t: float | None = None) -> InertialEstimate:
        """One sample: gyro (3,) rad/s, accelerometer (3,) m/s², sensor frame.

        Give the step ``dt`` (s) or the sample time ``t`` (s; the step is the difference to the
        previous one, so irregular rates and gaps are handled). The first sample levels the
        filter and is returned as the start.
        """
        gyr = np.asarray(gyr, dtype=float).reshape(1, 3)
        acc = np.asarray(acc, dtype=float).reshape(1, 3)
        if dt is None:
            if t is None:
                raise ValueError("update() needs the step dt (s) or the sample time t (s)")
            dt = 0.0 if self._t_last is None else t - self._t_last
        if t is not None:
            self._t_last = t
        if not (np.all(np.isfinite(gyr)) and np.all(np.isfinite(acc))):
            raise ValueError(f"gyr {gyr[0].tolist()} / acc {acc[0].tolist()} hold NaN or inf; "
                             f"drop or interpolate that sample first")
        if not self.initialised:
            self.initialise(acc[0])
            return self.last  # type: ignore[return-value]
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"time step must be > 0 s, got {dt!r} (repeated or reversed time "
                             f"stamp?)")
        if dt > self.params.max_gap:
            self._reset(acc[0])
            self.last = self._estimate(self.last.quat, np.zeros(3),  # type: ignore[union-attr]
                                       self.params.init_spread, 1.0, t, acc[0])
            return self.last
        q, om, spread, ess = self._run(gyr, acc, np.array([float(dt)]))
        self.last = self._estimate(q[0], om[0], float(spread[0]), float(ess[0]), t, acc[0])
        return self.last

    def process(self, gyr: np.ndarray, acc: np.ndarray, dt: np.ndarray | float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Run over arrays gyr, acc (M, 3); dt a scalar (s) or (M,) steps before each sample.

        Returns quat (M, 4), omega (M, 3) rad/s, tilt spread (M,) rad. If the filter was not yet
        initialised, the first sample levels it (its dt is ignored).
        """
        gyr = np.ascontiguousarray(gyr, dtype=float)
        acc = np.ascontiguousarray(acc, dtype=float)
        if gyr.ndim != 2 or gyr.shape[1] != 3 or acc.shape != gyr.shape:
            raise ValueError(f"gyr and acc must both be (M, 3), got {gyr.shape} and {acc.shape}")
        m = len(gyr)
        dts = np.broadcast_to(np.asarray(dt, dtype=float), (m,)).copy()
        if np.any(~np.isfinite(gyr)) or np.any(~np.isfinite(acc)):
            raise ValueError("gyr/acc hold NaN or inf; drop or interpolate those samples first")
        out_q = np.zeros((m, 4))
        out_om = np.zeros((m, 3))
        out_sp = np.zeros(m)
        start = 0
        if m and not self.initialised:
            self.initialise(acc[0])
            out_q[0] = self.last.quat  # type: ignore[union-attr]
            out_sp[0] = self.params.init_spread
            start = 1
        if np.any(dts[start:] <= 0) or np.any(~np.isfinite(dts[start:])):
            raise ValueError("time steps must be finite and > 0 s")
        # a gap longer than max_gap cannot be bridged: the filter re-levels on its sample
        cuts = sorted({start, m} | {int(k) for k in np.flatnonzero(dts > self.params.max_gap)
                                    if k >= start})
        for a, b in zip(cuts[:-1], cuts[1:]):
            if a > start or (a == start and a < m and dts[a] > self.params.max_gap):
                self._reset(acc[a])
                out_q[a] = self.last.quat  # type: ignore[union-attr]
                out_sp[a] = self.params.init_spread
                a += 1
            if a < b:
                q, om, sp, ess = self._run(gyr[a:b], acc[a:b], dts[a:b])
                out_q[a:b], out_om[a:b], out_sp[a:b] = q, om, sp
                self.last = self._estimate(q[-1], om[-1], float(sp[-1]), float(ess[-1]), None,
                                           acc[b - 1])
        return out_q, out_om, out_sp

    def _reset(self, acc: np.ndarray) -> None:
        """Re-level after a gap too long to bridge: roll and pitch from this accelerometer
        sample, the heading kept from the last estimate; the gyro bias learnt is kept."""
        R_last = self.last.matrix if self.last is not None else np.eye(3)
        yaw = math.atan2(R_last[1, 0], R_last[0, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        bias = self.bias.copy()
        self.initialise(acc, attitude=Rz @ level_attitude(acc))
        self.bias[:] = bias
        self.resets += 1

    def _run(self, gyr, acc, dts):
        m = len(gyr)
        n = self.n_particles
        out_q = np.empty((m, 4))
        out_om = np.empty((m, 3))
        out_sp = np.empty(m)
        out_ess = np.empty(m)
        self.gaps += int(np.count_nonzero(dts > self.params.max_dt))
        if self.last is not None:
            self._qprev[:] = self.last.quat
        s = 0
        while s < m:
            if self._pool_pos >= self.chunk:
                # random draws come in blocks of `chunk` steps, consumed in order, so the
                # estimates depend on the seed and the data only, not on how calls split them
                self._pool = self.rng.standard_normal((self.chunk, n, 3), dtype=np.float32)
                self._pool_u = self.rng.random(self.chunk)
                self._pool_pos = 0
            k = min(m - s, self.chunk - self._pool_pos)
            a, b = self._pool_pos, self._pool_pos + k
            e = s + k
            self.resamplings += self._k.run_chunk(
                self.q, self.om, self.logw, gyr[s:e], acc[s:e], dts[s:e], self._pool[a:b],
                self._pool_u[a:b], self._par, out_q[s:e], out_om[s:e], out_sp[s:e],
                out_ess[s:e], self._sq, self._som, self._idx, self.bias, self._qprev,
                self._rest, self._grav, self._mbias)
            self._pool_pos = b
            s = e
        self.updates += m
        return out_q, out_om, out_sp, out_ess

    def _estimate(self, q, om, spread, ess, t, acc=None) -> InertialEstimate:
        R = matrix_from_quat(q)
        p = self.params
        kappa = p.sigma_a ** 2 / (p.sigma_a ** 2 + p.sigma_upsilon ** 2)
        a = self._last_acc if acc is None else np.asarray(acc, dtype=float)
        self._last_acc = a
        # posterior mean of A given Θ: κ (G − Θ Υ) with Υ = −acc (see module notes)
        lin = kappa * (np.array([0.0, 0.0, -p.g]) + R @ a)
        return InertialEstimate(np.asarray(q, float).copy(), R, np.asarray(om, float).copy(),
                                float(spread), lin, float(ess), t)

    # -- read-outs
    @property
    def at_rest(self) -> bool:
        """True while the rest detector holds the unit still (the gyro bias is then learnt
        from the gyro itself, see FilterParams.rest_min)."""
        return bool(self.params.rest_window > 0 and self._rest[self._k.R_T] >= self.params.rest_min)

    @property
    def attitude(self) -> np.ndarray:
        """Mean attitude quaternion (4,) w x y z, sensor → world."""
        if self.last is None:
            raise RuntimeError("the filter has no estimate yet: feed it a sample first")
        return self.last.quat

    @property
    def matrix(self) -> np.ndarray:
        if self.last is None:
            raise RuntimeError("the filter has no estimate yet: feed it a sample first")
        return self.last.matrix


def track(gyr: np.ndarray, acc: np.ndarray, rate_hz: float, n_particles: int = 3072,
          seed: int = 0, params: FilterParams | None = None) -> np.ndarray:
    """The filter over a recording: (N, 4) quaternions w, x, y, z, sensor → world (z up).

    gyr (N, 3) rad/s, acc (N, 3) m/s² in the sensor frame, sampled at ``rate_hz``. The first
    sample levels the filter (yaw 0); each later one is one filter step of 1/rate_hz s.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number of Hz, got {rate_hz!r}")
    f = VestibularFilter(n_particles=n_particles, seed=seed,
                         params=params if params is not None else FilterParams())
    q, _, _ = f.process(gyr, acc, 1.0 / rate_hz)
    return q
