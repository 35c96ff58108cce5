"""``--report``: PNG pictures of a binaural cue table.

- ``tau.png``: τ against azimuth, one line per elevation, one panel per distance (S = 1 mean,
  ±σ band);
- ``ild_<distance>.png``: ILD maps (azimuth × elevation) per channel, for one distance;
- ``sigma.png``: σ maps of τ and of the channel-averaged ILD per distance.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .binaural_table import BinauralTable


def write_report(table: BinauralTable, out: str | Path) -> list[Path]:
    """Draw the pictures into ``out``; returns the files written."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    az = np.degrees(table.azimuths)
    el = np.degrees(table.elevations)
    written = []
    D = len(table.distances)

    fig, axes = plt.subplots(1, D, figsize=(5 * D, 3.8), squeeze=False)
    for d in range(D):
        ax = axes[0, d]
        for e in range(len(el)):
            m = table.tau_mean[1, d, :, e] * 1e6
            s = table.tau_std[1, d, :, e] * 1e6
            ax.plot(az, m, label=f"{el[e]:+.0f}°")
            ax.fill_between(az, m - s, m + s, alpha=0.15)
        ax.set_title(f"ITD, source at {table.distances[d]:g} m")
        ax.set_xlabel("azimuth (deg)")
        ax.set_ylabel("τ (µs, left − right)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(title="elevation", fontsize=7)
    fig.tight_layout()
    p = out / "tau.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)

    M = table.n_channels
    cols = min(M, 4)
    rows = math.ceil(M / cols)
    for d in range(D):
        fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.4 * rows), squeeze=False)
        lim = float(np.nanmax(np.abs(table.ild_mean[1, d]))) or 1.0
        for k in range(rows * cols):
            ax = axes[k // cols, k % cols]
            if k >= M:
                ax.axis("off")
                continue
            im = ax.imshow(table.ild_mean[1, d, :, :, k].T, origin="lower", aspect="auto",
                           extent=(az[0], az[-1], el[0], el[-1]), cmap="RdBu_r",
                           vmin=-lim, vmax=lim)
            ax.set_title(f"{table.centre_freqs[k]:.0f} Hz", fontsize=8)
            ax.tick_params(labelsize=6)
        fig.colorbar(im, ax=axes, shrink=0.6, label="ILD (dB)")
        fig.suptitle(f"ILD per channel, source at {table.distances[d]:g} m "
                     f"(x: azimuth, y: elevation, deg)")
        p = out / f"ild_{table.distances[d]:g}m.png"
        fig.savefig(p, dpi=80)
        plt.close(fig)
        written.append(p)

    fig, axes = plt.subplots(2, D, figsize=(4.5 * D, 6), squeeze=False)
    for d in range(D):
        for row, (data, name) in enumerate(((table.tau_std[1, d] * 1e6, "σ τ (µs)"),
                                            (table.ild_std[1, d].mean(axis=-1), "σ ILD (dB)"))):
            ax = axes[row, d]
            im = ax.imshow(data.T, origin="lower", aspect="auto",
                           extent=(az[0], az[-1], el[0], el[-1]))
            ax.set_title(f"{name}, {table.distances[d]:g} m", fontsize=9)
            fig.colorbar(im, ax=ax)
    fig.tight_layout()
    p = out / "sigma.png"
    fig.savefig(p, dpi=90)
    plt.close(fig)
    written.append(p)
    return written
