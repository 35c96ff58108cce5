"""The localisation check: the cue table used as the direct auditory sensor model (DASM) of
Pinho, Ferreira, Bessière & Dias, "A Bayesian binaural system for 3D sound-source
localisation" (CogSys 2008).

For one measurement Z = [τ, ΔL(f_1) … ΔL(f_M)] the DASM of a calibration cell C with the source
there (S_C = 1) is P(τ | S_C θ) Π_k P(ΔL(f_k) | S_C C), normal distributions with the table's
μ, σ. With a uniform prior over cells the posterior is P(C | Z) ∝ P(Z | S_C = 1, C); its
maximum is the estimate, placed where that cell's source really was (the table's
``cell_azimuth`` / ``cell_elevation``, azimuth and elevation in the head frame). Working in
log-likelihoods keeps the product of 17 densities finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .binaural_table import BinauralTable


def between_distances(table: BinauralTable, steps: int = 8):
    """The table's S = 1 statistics on a finer ladder of distances: ``steps`` geometric steps
    from each calibration distance to the next. Returns (distances (D',), τ μ, τ σ (D', A, E),
    ILD μ, σ (D', A, E, M), cell azimuths, elevations (D', A, E)).

    The cues' μ and σ are linear in log-distance: in a room the cues change with distance as
    the direct-to-reverberant ratio does, so a source between the calibrated distances matches
    neither. The cells' true directions are linear in 1/ρ: a cell's direction departs from
    the plan's by the parallax of the head's offset from the pan-tilt axes, the angle that
    offset subtends at the source, to first order offset · sin(angle) / ρ."""
    d = table.distances
    if len(d) == 1 or steps <= 1:
        return (d, table.tau_mean[1], table.tau_std[1], table.ild_mean[1], table.ild_std[1],
                table.cell_azimuth, table.cell_elevation)
    pos = np.concatenate([np.arange(len(d) - 1)[:, None] + np.arange(steps)[None, :] / steps
                          ]).ravel()
    pos = np.append(pos, len(d) - 1)
    i0 = np.minimum(np.floor(pos).astype(np.int64), len(d) - 2)
    w = pos - i0                                        # in log-distance

    def lerp(a, w):
        sh = (-1,) + (1,) * (a.ndim - 1)
        return a[i0] * (1 - w.reshape(sh)) + a[i0 + 1] * w.reshape(sh)

    dist = np.exp(lerp(np.log(d), w))
    # the same distances' weights in 1/ρ, for the directions
    wi = (1.0 / d[i0] - 1.0 / dist) / (1.0 / d[i0] - 1.0 / d[i0 + 1])
    az = table.cell_azimuth
    step = np.remainder(az[i0 + 1] - az[i0] + math.pi, 2 * math.pi) - math.pi
    az_i = az[i0] + step * wi[:, None, None]
    return (dist, lerp(table.tau_mean[1], w), lerp(table.tau_std[1], w),
            lerp(table.ild_mean[1], w), lerp(table.ild_std[1], w), az_i,
            lerp(table.cell_elevation, wi))


def log_posterior(table: BinauralTable, tau: float, ild: np.ndarray,
                  use_ild: bool = True, stats=None) -> np.ndarray:
    """log P(C | Z) over the table's cells, shape (D, A, E), normalised (log-sum-exp = 0);
    ``stats``: the S = 1 statistics to use instead (see :func:`between_distances`)."""
    if stats is None:
        mt, st, mi, si = table.tau_mean[1], table.tau_std[1], table.ild_mean[1], table.ild_std[1]
    else:
        mt, st, mi, si = stats
    ll = -0.5 * ((tau - mt) / st) ** 2 - np.log(st)
    if use_ild:
        ll = ll + np.sum(-0.5 * ((np.asarray(ild)[None, None, None, :] - mi) / si) ** 2
                         - np.log(si), axis=-1)
    ll = ll - ll.max()
    return ll - math.log(np.exp(ll).sum())


@dataclass(frozen=True)
class Estimate:
    distance: float
    azimuth: float
    elevation: float
    p_max: float


def localise(table: BinauralTable, tau: float, ild: np.ndarray, use_ild: bool = True,
             steps: int = 8) -> Estimate:
    """The posterior mean of the source's direction and log-distance for one measurement,
    over the calibration cells (at their true directions) and ``steps`` − 1 interpolated
    distances between each two calibrated ones (1: the calibration cells only); ``p_max``
    the posterior of its MAP cell. The mean, not the MAP: between cells it interpolates, and
    where the cues hardly tell (elevation, in a room) it stays near the middle instead of
    jumping to a far cell."""
    dist, mt, st, mi, si, caz, cel = between_distances(table, steps)
    lp = log_posterior(table, tau, ild, use_ild, (mt, st, mi, si))
    p = np.exp(lp)
    az = math.atan2(float(np.sum(p * np.sin(caz))), float(np.sum(p * np.cos(caz))))
    el = float(np.sum(p * cel))
    d = math.exp(float(np.sum(p * np.log(dist)[:, None, None])))
    return Estimate(d, az, el, float(p.max()))


@dataclass(frozen=True)
class LocalisationReport:
    """Errors over a set of test sources (angles in degrees at this edge), over all of them
    and per test distance (``per_distance``: one dict per distance, the same keys)."""

    n: int
    azimuth_mae_deg: float
    elevation_mae_deg: float
    distance_ring_rate: float
    azimuth_mae_ild_off_deg: float
    per_distance: tuple = ()

    def markdown(self) -> str:
        rows = [("all", self.n, self.azimuth_mae_deg, self.elevation_mae_deg,
                 self.distance_ring_rate, self.azimuth_mae_ild_off_deg)]
        rows += [(f"{p['distance_m']:g} m", p["n"], p["azimuth_mae_deg"],
                  p["elevation_mae_deg"], p["distance_ring_rate"],
                  p["azimuth_mae_ild_off_deg"]) for p in self.per_distance]
        return ("| distance | test sources | azimuth MAE | elevation MAE | distance ring right | "
                "azimuth MAE (ITD only) |\n|---|---|---|---|---|---|\n" + "\n".join(
                    f"| {w} | {n} | {a:.2f}° | {e:.2f}° | {100 * r:.0f}% | {a0:.2f}° |"
                    for w, n, a, e, r, a0 in rows))


def summarise(truth: list[tuple[float, float, float]], estimates: list[Estimate],
              estimates_itd_only: list[Estimate], distances: np.ndarray) -> LocalisationReport:
    """Compare estimates with the true (distance, azimuth, elevation) of each test source.
    The distance ring is right when the estimate is the plan distance nearest the truth (in
    log distance, the BVM's metric)."""
    az = [abs(math.degrees(math.remainder(e.azimuth - t[1], 2 * math.pi)))
          for t, e in zip(truth, estimates)]
    el = [abs(math.degrees(e.elevation - t[2])) for t, e in zip(truth, estimates)]
    ring = []
    for t, e in zip(truth, estimates):
        def ring_of(x: float) -> int:
            return int(np.argmin(np.abs(np.log(distances) - math.log(x))))
        ring.append(ring_of(e.distance) == ring_of(t[0]))
    az0 = [abs(math.degrees(math.remainder(e.azimuth - t[1], 2 * math.pi)))
           for t, e in zip(truth, estimates_itd_only)]
    per = []
    test_d = np.array([t[0] for t in truth])
    groups = sorted(set(np.round(test_d, 6).tolist()))
    if len(groups) <= 8:          # the check's fixed distances, not a spread of them
        for g in groups:
            k = np.flatnonzero(np.isclose(test_d, g))
            per.append({"distance_m": float(g), "n": int(len(k)),
                        "azimuth_mae_deg": float(np.mean([az[i] for i in k])),
                        "elevation_mae_deg": float(np.mean([el[i] for i in k])),
                        "distance_ring_rate": float(np.mean([ring[i] for i in k])),
                        "azimuth_mae_ild_off_deg": float(np.mean([az0[i] for i in k]))})
    return LocalisationReport(len(truth), float(np.mean(az)), float(np.mean(el)),
                              float(np.mean(ring)), float(np.mean(az0)), tuple(per))
