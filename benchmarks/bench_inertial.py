"""Inertial attitude: the vestibular particle filter against the ``ahrs`` package's filters.

Accuracy: inclination RMSE (BROAD's definition, ../shared/data/broad/README.md) with gyro and
accelerometer only,
- on the two BROAD trials (real IMU, optical ground truth), over their ``movement`` samples;
- on the fake head under PTU sweeps: the emulated MTi read through the real driver on a pty,
  the head panning and tilting on a simulated clock this script drives.
Speed: updates per second of each filter over the same data, in the same process.

Peers (ahrs 0.4): Madgwick at its default gain and at the best gain of a small sweep (so the
peer is not handicapped by a default), and the quaternion EKF with its default NED
reference (the ENU reference of ahrs 0.4 flips the accelerometer model on this data).

The fake head is run several times (world seeds 11, 12, … with their own IMU biases and
noise; filter seed 0, 1, …) and every filter's RMSE is given as mean ± sd over the runs, so no
single lucky seed decides it.

Run: ``python benchmarks/bench_inertial.py`` (``--particles N``, ``--broad DIR``,
``--head-runs K``, ``--quick``). Prints one Markdown table.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from impep.geometry import quat_from_matrix
from impep.inertial import FilterParams, VestibularFilter, inclination_error, rms_deg

BROAD_DIR = Path(os.environ.get("IMPEP_BROAD", Path(__file__).resolve().parents[2] /
                                "shared" / "data" / "broad"))
TRIALS = ("02_undisturbed_slow_rotation_B", "07_undisturbed_fast_rotation_B")
REST_S = 2.0
MADGWICK_GAINS = (0.005, 0.01, 0.02, 0.033, 0.05, 0.1)


#: the defaults before the rest detector (for --ablation)
PREVIOUS_PARAMS = FilterParams(rest_window=0.0, bias_tau=15.0)


def run_pf(gyr, acc, rate, n_particles, seed=0, params=None):
    f = VestibularFilter(n_particles=n_particles, seed=seed,
                         params=params if params is not None else FilterParams())
    t = time.perf_counter()
    q, _, _ = f.process(gyr, acc, 1.0 / rate)
    return q, time.perf_counter() - t


def run_madgwick(gyr, acc, rate, gain=None):
    from ahrs.filters import Madgwick

    kw = {} if gain is None else {"gain": gain}
    t = time.perf_counter()
    q = Madgwick(gyr=gyr, acc=acc, frequency=rate, **kw).Q
    return q, time.perf_counter() - t


def run_ekf(gyr, acc, rate):
    from ahrs.filters import EKF

    t = time.perf_counter()
    q = EKF(gyr=gyr, acc=acc, frequency=rate).Q
    return q, time.perf_counter() - t


@dataclass
class Scores:
    """Per filter: RMSE (°) of each run of a data set; batch samples and seconds (speed)."""

    err: dict = field(default_factory=dict)
    samples: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    def add(self, name, e, n, el):
        self.err.setdefault(name, []).append(e)
        self.samples[name] = self.samples.get(name, 0) + n
        self.seconds[name] = self.seconds.get(name, 0.0) + el


def initial_rest_bias(gyr, mask):
    """Mean gyro (3,) rad/s over the samples before the first scored one (the protocol's
    initial rest), zero if there are none: what the peers are given in the debiased columns."""
    first = int(np.argmax(mask)) if np.any(mask) else 0
    return gyr[:first].mean(axis=0) if first > 0 else np.zeros(3)


def evaluate(runs, n_particles, scores: Scores, speed: Scores, ablation: bool = False):
    """Score every filter on the runs [(gyr, acc, q_ref, mask, rate, pf_seed)] of one data set.

    Madgwick is swept over MADGWICK_GAINS and its best gain is the one with the lowest mean
    RMSE over the runs (one setting per data set, as the particle filter has one for all).
    The particle filter learns its gyro bias at rest; the peers (ahrs has no bias state) are
    also run on the gyro less its initial-rest mean, to show what that part is worth."""
    sweep = {g: [] for g in MADGWICK_GAINS}
    debiased = []
    for gyr, acc, q_ref, mask, rate, pf_seed in runs:
        n = len(gyr)

        def err(q):
            return rms_deg(inclination_error(q, q_ref), mask)

        q, el = run_pf(gyr, acc, rate, n_particles, pf_seed)
        scores.add("pf", err(q), n, el)
        speed.add("pf", 0.0, n, el)
        if ablation:
            scores.add("pf_before", err(run_pf(gyr, acc, rate, n_particles, pf_seed,
                                               PREVIOUS_PARAMS)[0]), n, 0.0)
        q, el = run_madgwick(gyr, acc, rate)
        scores.add("madgwick", err(q), n, el)
        speed.add("madgwick", 0.0, n, el)
        for g in MADGWICK_GAINS:
            sweep[g].append(err(run_madgwick(gyr, acc, rate, g)[0]))
        q, el = run_ekf(gyr, acc, rate)
        scores.add("ekf", err(q), n, el)
        speed.add("ekf", 0.0, n, el)
        g0 = gyr - initial_rest_bias(gyr, mask)
        scores.add("ekf_debiased", err(run_ekf(g0, acc, rate)[0]), n, 0.0)
        debiased.append((g0, acc, rate, err))
    best = min(sweep, key=lambda g: float(np.mean(sweep[g])))
    scores.err["madgwick_best"] = sweep[best]
    scores.err["madgwick_debiased"] = [e(run_madgwick(g0, a, r, best)[0])
                                       for g0, a, r, e in debiased]
    return best


def broad(dir_: Path, quick: bool):
    import scipy.io as sio

    for trial in TRIALS:
        path = dir_ / f"{trial}.mat"
        if not path.exists():
            print(f"(skipped {trial}: {path} not found; set IMPEP_BROAD)", file=sys.stderr)
            continue
        d = sio.loadmat(path)
        n = 8000 if quick else len(d["imu_gyr"])
        yield (f"BROAD {trial}", d["imu_gyr"][:n].astype(float), d["imu_acc"][:n].astype(float),
               d["opt_quat"][:n], d["movement"][:n, 0].astype(bool),
               float(d["sampling_rate"][0, 0]))


def fake_head_sweeps(duration: float, seed: int = 11):
    """Read the emulated MTi through the real driver while the fake PTU sweeps the head."""
    from impep.fakes.sim.world import SimClock, World
    from impep.fakes.xsens import open_fake_imu

    world = World(clock=SimClock(), seed=seed)          # as fast as possible, driven from here
    clock = world.clock
    head = world.head
    # sweeps: pan ±70°, tilt ±30°, at the axis speed/acceleration of the head model
    pan_targets = [math.radians(a) for a in (70, -70, 40, -20, 0)]
    tilt_targets = [math.radians(a) for a in (30, -30, 15, -25, 0)]
    gyr, acc, q_ref, t_dev = [], [], [], []
    with open_fake_imu(world=world, mode="mtdata2", rate_hz=100.0) as imu:
        k = 0
        # BROAD's protocol: the unit rests first (the filters level), the movement is scored
        t_move = clock.now() + REST_S
        next_move = t_move
        end = t_move + duration
        while clock.now() < end:
            if clock.now() >= next_move:
                t = clock.now()
                head.pan_axis.move(t, pan_targets[k % len(pan_targets)])
                head.tilt_axis.move(t, tilt_targets[(k * 3) % len(tilt_targets)])
                next_move = max(head.pan_axis.end_time(), head.tilt_axis.end_time()) + 0.3
                k += 1
            clock.advance_to(clock.now() + 0.1)
            # the unit has now emitted every sample up to the clock: read them all
            last_due = clock.now() - 1.5 / imu.rate_hz
            while True:
                s = imu.read(timeout=2.0)
                gyr.append(s.gyr)
                acc.append(s.acc)
                # truth at the sample's device time: {I} in the unit's z-up (NWU) frame
                R = imu.fake.emulator.sensor.orientation(s.t_device, "NWU")
                q_ref.append(quat_from_matrix(R))
                t_dev.append(s.t_device)
                if s.t_device >= last_due:
                    break
        rate = imu.rate_hz
    gyr, acc, q_ref = np.array(gyr), np.array(acc), np.array(q_ref)
    return ("fake head, PTU sweeps (emulated MTi via the driver)", gyr, acc, q_ref,
            np.array(t_dev) >= t_move, rate)


def speed_online(n_particles: int, n: int = 2000) -> dict:
    """updates/s of one call per sample (the online use): the particle filter's update()
    (one kernel call each), ahrs Madgwick.updateIMU and EKF.update, on the same samples."""
    from ahrs.filters import EKF, Madgwick

    rng = np.random.default_rng(0)
    gyr = rng.normal(0, 0.1, (n, 3))
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, (n, 3))
    out = {}
    f = VestibularFilter(n_particles=n_particles, seed=0)
    f.update(gyr[0], acc[0], 0.01)
    t = time.perf_counter()
    for k in range(1, n):
        f.update(gyr[k], acc[k], 0.01)
    out["pf"] = (n - 1) / (time.perf_counter() - t)
    for name, filt, step in (("madgwick", Madgwick(frequency=100.0), "updateIMU"),
                             ("ekf", EKF(frequency=100.0), "update")):
        q = np.array([1.0, 0.0, 0.0, 0.0])
        fn = getattr(filt, step)
        t = time.perf_counter()
        for k in range(1, n):
            q = fn(q, gyr[k], acc[k], dt=0.01)
        out[name] = (n - 1) / (time.perf_counter() - t)
    return out


def _cell(errs) -> str:
    e = np.asarray(errs, dtype=float)
    if not np.all(np.isfinite(e)):
        return "– (no scored samples)"
    if len(e) == 1:
        return f"{e[0]:.3f}"
    return f"{e.mean():.3f} ± {e.std(ddof=1):.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=3072)
    ap.add_argument("--broad", type=Path, default=BROAD_DIR)
    ap.add_argument("--head-runs", type=int, default=5,
                    help="fake-head runs (world seed 11+k, filter seed k), default 5")
    ap.add_argument("--quick", action="store_true", help="first 8000 BROAD samples, 20 s head")
    ap.add_argument("--ablation", action="store_true",
                    help="add a column: the particle filter with the previous defaults (no rest "
                         "detector, bias feedback 15 s), same runs and seeds")
    args = ap.parse_args(argv)
    try:
        import ahrs  # noqa: F401
    except ImportError:
        print("bench_inertial: the peers need the 'ahrs' package (pip install ahrs)",
              file=sys.stderr)
        return 2
    if args.head_runs < 1:
        ap.error("--head-runs must be >= 1")
    t0 = time.perf_counter()
    # compile / load the kernel before anything is timed
    VestibularFilter(n_particles=8, seed=0).process(np.zeros((3, 3)),
                                                    np.tile([0.0, 0.0, 9.8], (3, 1)), 0.01)
    speed = Scores()
    rows = []
    for name, gyr, acc, q_ref, mask, rate in broad(args.broad, args.quick):
        sc = Scores()
        best = evaluate([(gyr, acc, q_ref, mask, rate, 0)], args.particles, sc, speed,
                        args.ablation)
        rows.append((f"{name} ({len(gyr):,} samples at {rate:.0f} Hz)", sc, best))
    runs = []
    for k in range(args.head_runs):
        _, gyr, acc, q_ref, mask, rate = fake_head_sweeps(20.0 if args.quick else 60.0, 11 + k)
        runs.append((gyr, acc, q_ref, mask, rate, k))
    sc = Scores()
    best = evaluate(runs, args.particles, sc, speed, args.ablation)
    n_head = len(runs[0][0])
    rows.append((f"fake head, PTU sweeps, emulated MTi via the driver ({args.head_runs} runs "
                 f"× {n_head:,} samples at {runs[0][4]:.0f} Hz; mean ± sd)", sc, best))
    online = speed_online(args.particles)

    print("## Inertial attitude: inclination RMSE (°, gyro + accelerometer only) and speed\n")
    cols = [("pf", f"particle filter ({args.particles:,} particles, impep)")]
    if args.ablation:
        cols.append(("pf_before", "particle filter, previous defaults (no rest detector)"))
    cols += [("madgwick", "Madgwick, default gain (ahrs)"),
             ("madgwick_best", "Madgwick, best gain (ahrs)"), ("ekf", "EKF (ahrs)"),
             ("madgwick_debiased", "Madgwick, best gain, gyro less initial-rest mean"),
             ("ekf_debiased", "EKF, gyro less initial-rest mean")]
    print("| data set | " + " | ".join(c for _, c in cols) + " |")
    print("|---|" + "---:|" * len(cols))
    for label, sc, best in rows:
        cells = [_cell(sc.err[k]) + (f" (gain {best})" if k.startswith("madgwick_") else "")
                 for k, _ in cols]
        print(f"| {label} | " + " | ".join(cells) + " |")
    ups = {k: speed.samples[k] / speed.seconds[k] for k in ("pf", "madgwick", "ekf")}
    n_all = speed.samples["pf"]
    pad = " | –" * 2              # the debiased columns: the same filters

    def sp(d, k):
        return f"{d[k]:,.0f} ({1e3 / d[k]:.4f})"

    abl = " | –" if args.ablation else ""
    print(f"| speed, batch over the {n_all:,} samples above: updates/s (ms/update) | "
          f"{sp(ups, 'pf')}{abl} | {sp(ups, 'madgwick')} | – | {sp(ups, 'ekf')}{pad} |")
    print(f"| speed, online (one call per sample): updates/s (ms/update) | "
          f"{sp(online, 'pf')}{abl} | {sp(online, 'madgwick')} | – | {sp(online, 'ekf')}{pad} |")
    pf_head, best_head = rows[-1][1].err["pf"], rows[-1][1].err
    peer_best = np.minimum.reduce([np.asarray(best_head[k]) for k in
                                   ("madgwick", "madgwick_best", "ekf", "madgwick_debiased",
                                    "ekf_debiased")])
    print(f"\nFake-head runs, particle filter: {', '.join(f'{e:.3f}' for e in pf_head)}; best "
          f"peer per run: {', '.join(f'{e:.3f}' for e in peer_best)} (particle filter at or "
          f"below it in {int(np.sum(np.asarray(pf_head) <= peer_best))}/{len(pf_head)}). "
          f"Speed goal ≥ 2,000 updates/s online. Load average "
          f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {time.perf_counter() - t0:.0f} s.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
