"""Diagnosis aid: the PF and VQF online per-sample inclination error on BROAD trials.

Saves, per trial, the error over time of both, the gyro norm, the accelerometer norm and
VQF's bias/rest state to an .npz, and prints where (in which motion regime) the PF loses
to VQF: RMSE split by rotation rate, by |‖acc‖ − g|, and by the time since the last rest.

Run: ``python benchmarks/diag_inertial.py --out /tmp/d21 07 18 26`` (trial name prefixes);
``--baseline "disp_gain=0"`` also runs the filter with those parameters changed (its
errors are saved as ``epf_base``), and ``--plot FILE.png`` draws, per trial, the error around
the start and the end of each movement block (PF, baseline PF, VQF; 5-seed means).
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import scipy.io as sio

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_inertial import DEFAULT_BROAD  # noqa: E402

from impep.inertial import FilterParams, VestibularFilter, inclination_error  # noqa: E402


def run(path: Path, seeds: int, params: FilterParams, baseline: FilterParams | None = None):
    from vqf import VQF

    d = sio.loadmat(path)
    gyr = d["imu_gyr"].astype(float)
    acc = d["imu_acc"].astype(float)
    qr = d["opt_quat"]
    mask = d["movement"][:, 0].astype(bool)
    rate = float(d["sampling_rate"][0, 0])
    epf = []
    for s in range(seeds):
        f = VestibularFilter(seed=s, params=params)
        q, _, _ = f.process(gyr, acc, 1.0 / rate)
        epf.append(np.degrees(inclination_error(q, qr)))
    out = VQF(1.0 / rate).updateBatch(np.ascontiguousarray(gyr), np.ascontiguousarray(acc))
    ev = np.degrees(inclination_error(out["quat6D"], qr))
    res = dict(gyr=gyr, acc=acc, mask=mask, rate=rate, epf=np.array(epf), evqf=ev,
               vbias=out.get("bias", np.zeros_like(gyr)), vrest=out.get("restDetected",
               np.zeros(len(gyr))))
    if baseline is not None:
        res["epf_base"] = np.array([
            np.degrees(inclination_error(VestibularFilter(seed=s, params=baseline).process(
                gyr, acc, 1.0 / rate)[0], qr)) for s in range(seeds)])
    return res


def parse_params(text: str) -> FilterParams:
    """'name=value;name=value' → FilterParams with those fields changed."""
    kinds = {f.name: f.type for f in fields(FilterParams)}
    kw = {}
    for item in filter(None, (x.strip() for x in text.split(";"))):
        name, _, value = item.partition("=")
        if name not in kinds:
            raise SystemExit(f"diag_inertial: no FilterParams field {name!r}")
        kw[name] = int(value) if kinds[name] in (int, "int") else float(value)
    return replace(FilterParams(), **kw)


def blocks(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) sample indices of the runs of True in ``mask``."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def plot(path: Path, results: list[tuple[str, dict]]) -> None:
    """Error over the first and last 6 s of each movement block, per trial (one row each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nb = max(len(blocks(r["mask"])) for _, r in results)
    fig, axes = plt.subplots(2 * len(results), nb, figsize=(3.2 * nb, 4.4 * len(results)),
                             squeeze=False, sharey="row")
    for row, (name, r) in enumerate(results):
        rate = r["rate"]
        w = np.linalg.norm(r["gyr"], axis=1)
        for b, (s, e) in enumerate(blocks(r["mask"])):
            for k, (a, z, label) in enumerate(((s - int(rate), s + int(5 * rate), "start"),
                                               (e - int(5 * rate), e + int(rate), "end"))):
                ax = axes[2 * row + k, b]
                sl = slice(max(a, 0), min(z, len(w)))
                t = np.arange(sl.start, sl.stop) / rate
                ax.plot(t, r["evqf"][sl], color="tab:orange", lw=1, label="VQF online")
                if "epf_base" in r:
                    ax.plot(t, r["epf_base"].mean(0)[sl], color="0.6", lw=1,
                            label="PF baseline")
                ax.plot(t, r["epf"].mean(0)[sl], color="tab:blue", lw=1, label="PF")
                ax2 = ax.twinx()
                ax2.plot(t, w[sl], color="tab:green", lw=0.5, alpha=0.5)
                ax2.set_ylim(0, 12)
                ax2.set_yticks([])
                ax.set_title(f"{name[:2]} block {b + 1} {label}", fontsize=8)
                ax.tick_params(labelsize=7)
        axes[2 * row, 0].set_ylabel("inclination error (°)", fontsize=8)
        axes[2 * row + 1, 0].set_ylabel("inclination error (°)", fontsize=8)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("PF (5 seeds) vs VQF online around movement starts/ends; green: |gyro| "
                 "(0-12 rad/s)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def rms(e, m):
    return float(np.sqrt(np.nanmean(e[m] ** 2))) if m.any() else float("nan")


def report(name, r):
    m = r["mask"]
    valid = np.all(np.isfinite(r["evqf"][None]) , axis=0) & np.isfinite(r["epf"]).all(0)
    m = m & valid
    epf = r["epf"].mean(0)
    ev = r["evqf"]
    w = np.linalg.norm(r["gyr"], axis=1)
    an = np.abs(np.linalg.norm(r["acc"], axis=1) - 9.81)
    base = (f"  PF baseline {np.mean([rms(e, m) for e in r['epf_base']]):.3f}"
            if "epf_base" in r else "")
    print(f"\n## {name}: PF {np.mean([rms(e, m) for e in r['epf']]):.3f}  VQF {rms(ev, m):.3f}"
          + base)
    # contribution to the mean-square difference by regime
    tot = m.sum()
    d2 = epf ** 2 - ev ** 2

    def line(label, sel):
        s = sel & m
        print(f"  {label:28s} n={s.sum() / tot:5.1%}  PF {rms(epf, s):.3f}  VQF {rms(ev, s):.3f}"
              f"  ΔMS share {d2[s].sum() / tot:+.4f}")
    for lo, hi in ((0, 0.2), (0.2, 1), (1, 3), (3, 100)):
        line(f"|ω| in [{lo}, {hi}) rad/s", (w >= lo) & (w < hi))
    for lo, hi in ((0, 0.3), (0.3, 1), (1, 3), (3, 1000)):
        line(f"|‖a‖−g| in [{lo}, {hi}) m/s²", (an >= lo) & (an < hi))
    # smoothed rotation rate: fast-turn episodes and the time after them
    k = int(r["rate"] * 0.5)
    ws = np.convolve(w, np.ones(k) / k, mode="same")
    fast = ws > 1.0
    last = -1e9
    since = np.empty(len(w))
    for i in range(len(w)):
        if fast[i]:
            last = i
        since[i] = (i - last) / r["rate"]
    line("in a fast turn (0.5 s |ω|>1)", fast)
    for lo, hi in ((0, 1), (1, 3), (3, 10), (10, 1e9)):
        line(f"{lo}-{hi} s after fast turn", ~fast & (since >= lo) & (since < hi))
    # time bins: where does the difference accumulate
    idx = np.flatnonzero(m)
    nb = 12
    print("  time bins (s): PF − VQF mean error")
    for b in np.array_split(idx, nb):
        print(f"   {b[0] / r['rate']:6.1f}-{b[-1] / r['rate']:6.1f}: PF {epf[b].mean():.3f} "
              f"VQF {ev[b].mean():.3f}  |ω| {w[b].mean():.2f}  |a-g| {an[b].mean():.2f}")
    print(f"  mean signed (PF err − VQF err) over movement: {np.mean(epf[m] - ev[m]):+.4f}; "
          f"corr {np.corrcoef(epf[m], ev[m])[0, 1]:.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("trials", nargs="+")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("/tmp/d21"))
    ap.add_argument("--baseline", default=None,
                    help="also run FilterParams with these changes, 'name=value;name=value'")
    ap.add_argument("--plot", type=Path, default=None, help="draw the movement ends to FILE")
    a = ap.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    base = parse_params(a.baseline) if a.baseline is not None else None
    done = []
    for t in a.trials:
        path = next(DEFAULT_BROAD.glob(f"{t}*.mat"), None)
        if path is None:
            raise SystemExit(f"diag_inertial: no BROAD trial {t}*.mat in {DEFAULT_BROAD}")
        r = run(path, a.seeds, FilterParams(), base)
        np.savez(a.out / f"{path.stem}.npz", **r)
        report(path.stem, r)
        done.append((path.stem, r))
    if a.plot is not None:
        plot(a.plot, done)


if __name__ == "__main__":
    main()
