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

Run: ``python benchmarks/bench_inertial.py`` (``--particles N``, ``--broad DIR``, ``--quick``).
Prints Markdown tables.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from impep.geometry import quat_from_matrix
from impep.inertial import FilterParams, VestibularFilter, inclination_error, rms_deg

BROAD_DIR = Path(os.environ.get("IMPEP_BROAD", Path(__file__).resolve().parents[2] /
                                "shared" / "data" / "broad"))
TRIALS = ("02_undisturbed_slow_rotation_B", "07_undisturbed_fast_rotation_B")
REST_S = 2.0
MADGWICK_GAINS = (0.005, 0.01, 0.02, 0.033, 0.05, 0.1)


def run_pf(gyr, acc, rate, n_particles, seed=0):
    f = VestibularFilter(n_particles=n_particles, seed=seed, params=FilterParams())
    f.process(gyr[:2], acc[:2], 1.0 / rate)          # compile / load the kernel first
    f = VestibularFilter(n_particles=n_particles, seed=seed, params=FilterParams())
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


def evaluate(name, gyr, acc, q_ref, mask, rate, n_particles):
    """Rows (filter, RMSE °, updates/s, ms/update) for one data set."""
    rows = []
    n = len(gyr)
    q, el = run_pf(gyr, acc, rate, n_particles)
    rows.append((f"particle filter ({n_particles} particles, impep)",
                 rms_deg(inclination_error(q, q_ref), mask), n / el))
    q, el = run_madgwick(gyr, acc, rate)
    rows.append(("Madgwick, default gain (ahrs)", rms_deg(inclination_error(q, q_ref), mask),
                 n / el))
    best = None
    for g in MADGWICK_GAINS:
        q, el = run_madgwick(gyr, acc, rate, g)
        e = rms_deg(inclination_error(q, q_ref), mask)
        if best is None or e < best[1]:
            best = (g, e, n / el)
    rows.append((f"Madgwick, best gain {best[0]} (ahrs)", best[1], best[2]))
    q, el = run_ekf(gyr, acc, rate)
    rows.append(("EKF (ahrs)", rms_deg(inclination_error(q, q_ref), mask), n / el))
    return rows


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
    from impep.fakes.world import SimClock, World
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


def speed_online(n_particles: int, n: int = 2000) -> float:
    """updates/s of per-sample update() calls (the online use, one kernel call each)."""
    rng = np.random.default_rng(0)
    gyr = rng.normal(0, 0.1, (n, 3))
    acc = np.array([0.0, 0.0, 9.81]) + rng.normal(0, 0.05, (n, 3))
    f = VestibularFilter(n_particles=n_particles, seed=0)
    f.update(gyr[0], acc[0], 0.01)
    t = time.perf_counter()
    for k in range(1, n):
        f.update(gyr[k], acc[k], 0.01)
    return (n - 1) / (time.perf_counter() - t)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--particles", type=int, default=3072)
    ap.add_argument("--broad", type=Path, default=BROAD_DIR)
    ap.add_argument("--quick", action="store_true", help="first 8000 BROAD samples, 20 s head")
    args = ap.parse_args(argv)
    try:
        import ahrs  # noqa: F401
    except ImportError:
        print("bench_inertial: the peers need the 'ahrs' package (pip install ahrs)",
              file=sys.stderr)
        return 2
    sets = list(broad(args.broad, args.quick)) + [fake_head_sweeps(20.0 if args.quick else 60.0)]
    print("## Inertial attitude: inclination RMSE (gyro + accelerometer only)\n")
    print("| data | samples | filter | inclination RMSE (°) | updates/s | ms/update |")
    print("|---|---:|---|---:|---:|---:|")
    for name, gyr, acc, q_ref, mask, rate in sets:
        for filt, err, ups in evaluate(name, gyr, acc, q_ref, mask, rate, args.particles):
            print(f"| {name} | {len(gyr)} | {filt} | {err:.3f} | {ups:,.0f} | {1e3 / ups:.4f} |")
    on = speed_online(args.particles)
    print(f"\nOnline use, one `update()` per sample, {args.particles} particles: "
          f"{on:,.0f} updates/s ({1e3 / on:.3f} ms/update); goal ≥ 2,000 updates/s.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
