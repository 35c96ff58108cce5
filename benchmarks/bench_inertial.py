"""Inertial attitude: the vestibular particle filter against VQF, Madgwick and an EKF.

Accuracy: inclination RMSE with gyro and accelerometer only (6D), BROAD's definition
(Laidig, Caruso, Cereatti, Seel, "BROAD - A Benchmark for Robust Inertial Orientation
Estimation", Data 6(7):72, 2021): 2·arccos(√(w² + z²)) of q ⊗ q_ref⁻¹, RMS over the
``movement`` samples,
- on every BROAD trial (``*.mat``: real IMU, optical ground truth) found in a BROAD dataset
  directory (``--broad DIR`` or the ``IMPEP_BROAD`` environment variable; without one the
  BROAD rows are skipped with a line saying so);
- on the fake head under PTU sweeps: the emulated MTi read through the real driver on a pty,
  the head panning and tilting on a simulated clock this script drives.
The particle filter is run with several filter seeds per data set (mean ± sd), so that a gain
is not a lucky seed; the peers are deterministic.

Peers: VQF 6D online (``vqf.VQF``, defaults) and offline (``vqf.offlineVQF``, forward-backward,
not causal: a bound, not a rival for a live filter) (Laidig & Seel, "VQF: Highly accurate IMU
orientation estimation with bias estimation and magnetic disturbance rejection", Information
Fusion 90:187-204, 2023); ahrs Madgwick at its default gain and at the best gain of a small
sweep per data set (so the peer is not handicapped by a default); the ahrs quaternion EKF with
its default NED reference (the ENU reference of ahrs 0.4 flips the accelerometer model on this
data).

Speed: updates per second of each filter in batch over all the data above and online (one call
per sample), in the same process.

Run: ``python benchmarks/bench_inertial.py`` (``--particles N``, ``--seeds K``, ``--broad DIR``,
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

#: where a BROAD dataset directory is looked for when neither --broad nor IMPEP_BROAD is given
DEFAULT_BROAD = Path(__file__).resolve().parents[2] / "shared" / "data" / "broad"
REST_S = 2.0
MADGWICK_GAINS = (0.005, 0.01, 0.02, 0.033, 0.05, 0.1)
METHODS = (("pf", "impep particle filter"), ("vqf", "VQF 6D online"),
           ("vqf_offline", "VQF 6D offline (not causal)"), ("madgwick", "Madgwick, default gain"),
           ("madgwick_best", "Madgwick, best gain"), ("ekf", "EKF (ahrs)"))


def run_pf(gyr, acc, rate, n_particles, seed=0, params=None):
    f = VestibularFilter(n_particles=n_particles, seed=seed,
                         params=params if params is not None else FilterParams())
    t = time.perf_counter()
    q, _, _ = f.process(gyr, acc, 1.0 / rate)
    return q, time.perf_counter() - t


def run_vqf(gyr, acc, rate, offline=False):
    from vqf import VQF, offlineVQF

    g = np.ascontiguousarray(gyr, dtype=float)
    a = np.ascontiguousarray(acc, dtype=float)
    t = time.perf_counter()
    q = (offlineVQF(g, a, None, 1.0 / rate) if offline
         else VQF(1.0 / rate).updateBatch(g, a))["quat6D"]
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
    """Per method: RMSE (°) of each run of a data set; batch samples and seconds (speed)."""

    err: dict = field(default_factory=dict)
    samples: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)

    def add(self, name, e, n=0, el=0.0):
        self.err.setdefault(name, []).append(e)
        self.samples[name] = self.samples.get(name, 0) + n
        self.seconds[name] = self.seconds.get(name, 0.0) + el


def evaluate(runs, n_particles, seeds, speed: Scores) -> tuple[Scores, float]:
    """Score every method on the runs [(gyr, acc, q_ref, mask, rate, first_seed)] of one data
    set. The particle filter runs ``seeds`` filter seeds per run (first_seed, first_seed + 1,
    …). Madgwick's best gain is the one of MADGWICK_GAINS with the lowest mean RMSE over the
    runs (one setting per data set)."""
    sc = Scores()
    sweep = {g: [] for g in MADGWICK_GAINS}
    for gyr, acc, q_ref, mask, rate, seed0 in runs:
        n = len(gyr)

        def err(q):
            return rms_deg(inclination_error(q, q_ref), mask)

        for s in range(seeds):
            q, el = run_pf(gyr, acc, rate, n_particles, seed0 + s)
            sc.add("pf", err(q))
            speed.add("pf", 0.0, n, el)
        for name, off in (("vqf", False), ("vqf_offline", True)):
            q, el = run_vqf(gyr, acc, rate, off)
            sc.add(name, err(q))
            speed.add(name, 0.0, n, el)
        q, el = run_madgwick(gyr, acc, rate)
        sc.add("madgwick", err(q))
        speed.add("madgwick", 0.0, n, el)
        for g in MADGWICK_GAINS:
            sweep[g].append(err(run_madgwick(gyr, acc, rate, g)[0]))
        q, el = run_ekf(gyr, acc, rate)
        sc.add("ekf", err(q))
        speed.add("ekf", 0.0, n, el)
    best = min(sweep, key=lambda g: float(np.mean(sweep[g])))
    sc.err["madgwick_best"] = sweep[best]
    return sc, best


def broad_dir(arg: Path | None) -> Path:
    if arg is not None:
        return arg
    env = os.environ.get("IMPEP_BROAD")
    return Path(env) if env else DEFAULT_BROAD


def broad(dir_: Path, quick: bool):
    """Every BROAD trial (``*.mat``) in ``dir_``, sorted by name."""
    import scipy.io as sio

    files = sorted(dir_.glob("*.mat")) if dir_.is_dir() else []
    if not files:
        print(f"(BROAD skipped: no *.mat trials in {dir_}; give a BROAD dataset directory "
              f"with --broad DIR or IMPEP_BROAD)", file=sys.stderr)
    for path in files:
        d = sio.loadmat(path)
        n = 8000 if quick else len(d["imu_gyr"])
        yield (path.stem, d["imu_gyr"][:n].astype(float), d["imu_acc"][:n].astype(float),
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
    """updates/s of one call per sample (the online use), on the same samples: the particle
    filter's update() (one kernel call each), VQF.update, ahrs Madgwick.updateIMU and
    EKF.update."""
    from ahrs.filters import EKF, Madgwick
    from vqf import VQF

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
    v = VQF(0.01)
    t = time.perf_counter()
    for k in range(1, n):
        v.update(gyr[k], acc[k])
        v.getQuat6D()
    out["vqf"] = (n - 1) / (time.perf_counter() - t)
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
    if len(e) == 0:
        return "–"
    if not np.all(np.isfinite(e)):
        return "– (no scored samples)"
    if len(e) == 1:
        return f"{e[0]:.3f}"
    return f"{e.mean():.3f} ± {e.std(ddof=1):.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=3072)
    ap.add_argument("--seeds", type=int, default=5,
                    help="particle-filter seeds per BROAD trial (0, 1, …), default 5")
    ap.add_argument("--broad", type=Path, default=None,
                    help="a BROAD dataset directory (*.mat trials); default: $IMPEP_BROAD, "
                         "else a shared data directory beside the checkout")
    ap.add_argument("--head-runs", type=int, default=5,
                    help="fake-head runs (world seed 11+k, filter seed k), default 5")
    ap.add_argument("--quick", action="store_true", help="first 8000 BROAD samples, 20 s head")
    args = ap.parse_args(argv)
    for mod, pkg in (("ahrs", "ahrs"), ("vqf", "vqf")):
        try:
            __import__(mod)
        except ImportError:
            print(f"bench_inertial: the peers need the '{pkg}' package (pip install "
                  f"'impep[bench]')", file=sys.stderr)
            return 2
    if args.head_runs < 1 or args.seeds < 1:
        ap.error("--head-runs and --seeds must be >= 1")
    t0 = time.perf_counter()
    # compile / load the kernel before anything is timed
    VestibularFilter(n_particles=8, seed=0).process(np.zeros((3, 3)),
                                                    np.tile([0.0, 0.0, 9.8], (3, 1)), 0.01)
    speed = Scores()
    cols = []
    for name, gyr, acc, q_ref, mask, rate in broad(broad_dir(args.broad), args.quick):
        sc, best = evaluate([(gyr, acc, q_ref, mask, rate, 0)], args.particles, args.seeds,
                            speed)
        cols.append((f"BROAD {name}", f"{len(gyr):,} at {rate:.0f} Hz; PF {args.seeds} seeds",
                     sc, best))
        print(f"(done {name}: PF {np.mean(sc.err['pf']):.3f}, VQF online "
              f"{sc.err['vqf'][0]:.3f}; {time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    runs = []
    for k in range(args.head_runs):
        _, gyr, acc, q_ref, mask, rate = fake_head_sweeps(20.0 if args.quick else 60.0, 11 + k)
        runs.append((gyr, acc, q_ref, mask, rate, k))
    sc, best = evaluate(runs, args.particles, 1, speed)
    cols.append(("fake head, PTU sweeps", f"{args.head_runs} runs × {len(runs[0][0]):,} at "
                 f"{runs[0][4]:.0f} Hz, emulated MTi via the driver", sc, best))
    online = speed_online(args.particles)

    print(f"## Inertial attitude (6D): inclination RMSE (°) and speed; particle filter "
          f"{args.particles:,} particles\n")
    print("| method | " + " | ".join(c[0] for c in cols)
          + " | batch updates/s | online updates/s |")
    print("|---|" + "---:|" * (len(cols) + 2))
    print("| (samples) | " + " | ".join(c[1] for c in cols) + " | | |")
    ups = {k: speed.samples[k] / speed.seconds[k] for k in speed.samples}
    for key, label in METHODS:
        cells = []
        for _, _, sc, best in cols:
            cell = _cell(sc.err.get(key, []))
            cells.append(cell + (f" (gain {best})" if key == "madgwick_best" else ""))
        b = f"{ups[key]:,.0f}" if key in ups else "–"
        o = f"{online[key]:,.0f}" if key in online else "–"
        print(f"| {label} | " + " | ".join(cells) + f" | {b} | {o} |")
    marks = []
    for _, _, sc, _ in cols:
        pf, v = float(np.mean(sc.err["pf"])), float(np.mean(sc.err["vqf"]))
        marks.append(f"{'yes' if pf <= v else 'NO'} ({pf - v:+.4f})")
    print("| PF mean ≤ VQF online? (difference) | " + " | ".join(marks) + " | | |")
    n_beat = sum(m.startswith("yes") for m in marks[:-1])
    print(f"\nGoals: PF mean ≤ VQF online 6D on every BROAD trial ({n_beat}/{len(cols) - 1} "
          f"here); fake head ≤ 0.23°; ≥ 2,000 updates/s online with 3,072 particles on one "
          f"core. Load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"{time.perf_counter() - t0:.0f} s.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
