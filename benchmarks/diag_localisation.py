"""Diagnosis aid: where the localisation check's azimuth error comes from.

``measure`` records, with a calibrated cue table's rig (the default fake rig, its room), the
cues of test sources off the plan (the check's own draw, extended to ``--per-distance``
sources at each of 1 and 2 m) and reference cues at plan cells at 1 and 2 m (the horizontal
plane's two elevations, every ``--ref-step``-th azimuth, ``--ref-reps`` repetitions) into an
.npz. ``analyse`` reads it with a table and prints, per distance: the check's azimuth MAE
(ITD only and ITD + ILD), the error per true azimuth band, each ILD channel's departure from
the table interpolated to 1 and 2 m against the repetitions' spread and the table's σ, and
the table's τ, ILD and cell directions at its two distances against those measured at 1 and
2 m and against interpolations in log ρ and in 1/ρ.

Run::

    python benchmarks/diag_localisation.py measure --table DIR/binaural_table.npz --out /tmp/l.npz
    python benchmarks/diag_localisation.py analyse --table DIR/binaural_table.npz --data /tmp/l.npz
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from impep.calibration.binaural_table import BinauralTable

DISTANCES = (1.0, 2.0)


def measure(table_path: Path, out: Path, per_distance: int, ref_step: int, ref_reps: int,
            seed: int) -> None:
    from impep.audition import binaural_cues
    from impep.calibration.binaural import FakeRig
    from impep.calibration.binaural_plan import (Measurement, SweepPlan, source_in_head,
                                                 stimulus, stimulus_level)
    from impep.config import RigConfig

    rig = RigConfig()
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    table = BinauralTable.load(table_path)
    if not np.allclose(table.distances, plan.distances):
        raise SystemExit(f"{table_path}: not the default plan's table")
    dev = FakeRig(rig, seed)
    ptu, sr = dev.ptu, dev.audio.samplerate
    geometry = dev.world.head.geometry
    rng = np.random.default_rng([seed, 0x10CA1])          # the check's own draw, continued
    n = per_distance * len(DISTANCES)

    def record(d, th, ph, m):
        source = dev.place_source(d)
        ptu.move_to(-th, -ph, wait=True)
        ptu.clock.sleep(plan.settle)
        rec = dev.audio.playrec(stimulus(plan, m, seed + 7919, stimulus_level(d)))
        c = binaural_cues(rec, sr, threads=1)
        pan, tilt = ptu.position()
        _, th_t, ph_t = source_in_head(geometry, pan, tilt, source)
        return float(c.tau), np.asarray(c.ild, float), (d, th_t, ph_t)

    taus, ilds, truth = [], [], []
    try:
        for k in range(n):
            d = DISTANCES[k % len(DISTANCES)]
            th = rng.uniform(plan.azimuths[0], plan.azimuths[-1])
            ph = rng.uniform(plan.elevations[0], plan.elevations[-1])
            t, i, tr = record(d, th, ph, Measurement(-1, 0, 0, 0, k))
            taus.append(t), ilds.append(i), truth.append(tr)
        ia = np.arange(0, len(plan.azimuths), ref_step)
        ie = np.flatnonzero(np.isclose(np.abs(plan.elevations), np.abs(plan.elevations).min()))
        ref_tau = np.full((len(DISTANCES), len(ia), len(ie), ref_reps), np.nan)
        ref_ild = np.full(ref_tau.shape + (table.n_channels,), np.nan)
        ref_dir = np.full(ref_tau.shape + (2,), np.nan)
        for a, d in enumerate(DISTANCES):
            for b, i in enumerate(ia):
                for c, j in enumerate(ie):
                    for r in range(ref_reps):
                        t, il, tr = record(d, plan.azimuths[i], plan.elevations[j],
                                           Measurement(-2, a, int(i), int(j), r))
                        ref_tau[a, b, c, r], ref_ild[a, b, c, r] = t, il
                        ref_dir[a, b, c, r] = tr[1:]
    finally:
        dev.close()
    np.savez(out, tau=np.array(taus), ild=np.array(ilds), truth=np.array(truth),
             ref_az_index=ia, ref_el_index=ie, ref_tau=ref_tau, ref_ild=ref_ild,
             ref_dir=ref_dir, ref_distances=np.array(DISTANCES))
    print(f"wrote {out}: {n} test sources, {ref_tau.size} reference measurements")


def analyse(table_path: Path, data: Path, first: int | None) -> None:
    from impep.calibration import binaural_localise as bl

    table = BinauralTable.load(table_path)
    z = np.load(data)
    tau, ild, truth = z["tau"], z["ild"], z["truth"]
    if first:
        tau, ild, truth = tau[:first], ild[:first], truth[:first]
    err = {}
    for use_ild in (False, True):
        e = []
        for t, i, tr in zip(tau, ild, truth):
            est = bl.localise(table, float(t), i, use_ild=use_ild)
            e.append(math.degrees(math.remainder(est.azimuth - tr[1], 2 * math.pi)))
        err[use_ild] = np.array(e)
    print(f"azimuth MAE of the check's estimator, {len(tau)} test sources\n\n| cues | "
          + " | ".join(f"{d:g} m" for d in DISTANCES) + " |\n|---|" + "---|" * len(DISTANCES))
    for use_ild, e in err.items():
        rows = [np.mean(np.abs(e[np.isclose(truth[:, 0], d)])) for d in DISTANCES]
        print(f"| {'ITD + ILD' if use_ild else 'ITD'} | "
              + " | ".join(f"{r:.2f}°" for r in rows) + " |")
    print("\nerror per true azimuth band (signed mean / MAE, °; n):")
    bands = np.arange(0, 100, 15)
    for use_ild, e in err.items():
        for d in DISTANCES:
            k = np.isclose(truth[:, 0], d)
            az = np.degrees(np.abs(truth[k, 1]))
            cells = []
            for lo in bands[:-1]:
                m = (az >= lo) & (az < lo + 15)
                cells.append(f"{lo}–{lo + 15}: {np.mean(e[k][m]):+.1f}/"
                             f"{np.mean(np.abs(e[k][m])):.1f} ({m.sum()})" if m.any()
                             else f"{lo}–{lo + 15}: –")
            print(f"- {'ITD+ILD' if use_ild else 'ITD'}, {d:g} m: " + "; ".join(cells))
    # each ILD channel's departure from the table interpolated to the reference distances
    ia, ie = z["ref_az_index"], z["ref_el_index"]
    mi = table.ild_mean[1][:, ia][:, :, ie]
    print("\nILD (dB) per channel at the reference cells: rms of measured − table "
          "interpolated in log ρ | repetitions' sd | the table's σ")
    for k, d in enumerate(DISTANCES):
        w = _weight(table.distances, d, "log")
        res = np.nanmean(z["ref_ild"][k], axis=2) - ((1 - w) * mi[0] + w * mi[-1])
        rep = np.nanstd(z["ref_ild"][k], axis=2)
        sd = table.ild_std[1][:, ia][:, :, ie]
        print(f"- {d:g} m: " + " ".join(f"{x:.1f}" for x in np.sqrt(np.mean(res ** 2, (0, 1))))
              + " | " + " ".join(f"{x:.1f}" for x in np.sqrt(np.mean(rep ** 2, (0, 1))))
              + f" | {np.median(sd):.1f}")
    # the table's cues at its distances against those measured at 1 and 2 m
    ia, ie = z["ref_az_index"], z["ref_el_index"]
    rt, ri = z["ref_tau"], z["ref_ild"]
    s1t, s1i = table.tau_mean[1], table.ild_mean[1]
    d0, d1 = table.distances[0], table.distances[-1]
    print("\nτ (µs) at plan cells on the horizontal plane (mean of the ±5° rows): table at "
          f"{d0:g} / {d1:g} m | measured at 1 / 2 m | interpolated in log ρ, 1/ρ at 1 / 2 m")
    freqs = table.centre_freqs
    hi = freqs > 1000
    for b, i in enumerate(ia):
        tt = s1t[:, i, ie].mean(axis=-1) * 1e6
        meas = np.nanmean(rt[:, b], axis=(-1, -2)) * 1e6
        line = [f"{math.degrees(table.azimuths[i]):4.0f}°", f"{tt[0]:6.0f} / {tt[-1]:6.0f}",
                " / ".join(f"{m:6.0f}" for m in meas)]
        for scheme in ("log", "inverse"):
            w = [_weight(table.distances, d, scheme) for d in DISTANCES]
            line.append(" / ".join(f"{(1 - x) * tt[0] + x * tt[-1]:6.0f}" for x in w))
        il = s1i[:, i, ie].mean(axis=1)[:, hi].mean(axis=-1)
        im = np.nanmean(ri[:, b][..., hi], axis=(1, 2, 3))
        line.append(f"ILD>1k {il[0]:5.1f} / {il[-1]:5.1f} | " + " / ".join(f"{m:5.1f}" for m in im))
        for scheme in ("log", "inverse"):
            w = [_weight(table.distances, d, scheme) for d in DISTANCES]
            line.append(" / ".join(f"{(1 - x) * il[0] + x * il[-1]:5.1f}" for x in w))
        print("| " + " | ".join(line) + " |")
    # the cells' true azimuths: parallax against distance
    rd = z["ref_dir"]
    print("\ncell true azimuth (°): table at the two distances | measured at 1 / 2 m | "
          "log ρ, 1/ρ interpolation")
    ca = table.cell_azimuth
    for b, i in enumerate(ia):
        c = np.degrees(ca[:, i, ie].mean(axis=-1))
        m = np.degrees(np.nanmean(rd[:, b, ..., 0], axis=(-1, -2)))
        line = [f"{math.degrees(table.azimuths[i]):4.0f}°", f"{c[0]:6.1f} / {c[-1]:6.1f}",
                " / ".join(f"{x:6.1f}" for x in m)]
        for scheme in ("log", "inverse"):
            w = [_weight(table.distances, d, scheme) for d in DISTANCES]
            line.append(" / ".join(f"{(1 - x) * c[0] + x * c[-1]:6.1f}" for x in w))
        print("| " + " | ".join(line) + " |")


def _weight(dist: np.ndarray, d: float, scheme: str) -> float:
    a, b = dist[0], dist[-1]
    if scheme == "log":
        return (math.log(d) - math.log(a)) / (math.log(b) - math.log(a))
    return (1 / a - 1 / d) / (1 / a - 1 / b)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    m = sub.add_parser("measure")
    m.add_argument("--table", type=Path, required=True)
    m.add_argument("--out", type=Path, required=True)
    m.add_argument("--per-distance", type=int, default=60)
    m.add_argument("--ref-step", type=int, default=4)
    m.add_argument("--ref-reps", type=int, default=4)
    m.add_argument("--seed", type=int, default=0)
    a = sub.add_parser("analyse")
    a.add_argument("--table", type=Path, required=True)
    a.add_argument("--data", type=Path, required=True)
    a.add_argument("--first", type=int, default=None, help="only the first N test sources "
                   "(40: the calibration's own check)")
    args = p.parse_args()
    if args.cmd == "measure":
        measure(args.table, args.out, args.per_distance, args.ref_step, args.ref_reps, args.seed)
    else:
        analyse(args.table, args.data, args.first)


if __name__ == "__main__":
    main()
