"""The localisation check: the cue table used as seed 000's direct auditory sensor model.

For one measurement Z = [τ, ΔL(f_1) … ΔL(f_M)] the DASM of a calibration cell C with the source
there (S_C = 1) is P(τ | S_C θ) Π_k P(ΔL(f_k) | S_C C), normal distributions with the table's
μ, σ. With a uniform prior over cells the posterior is P(C | Z) ∝ P(Z | S_C = 1, C); its
maximum is the estimate. Working in log-likelihoods keeps the product of 17 densities finite.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .binaural_table import BinauralTable


def log_posterior(table: BinauralTable, tau: float, ild: np.ndarray,
                  use_ild: bool = True) -> np.ndarray:
    """log P(C | Z) over the table's cells, shape (D, A, E), normalised (log-sum-exp = 0)."""
    mt, st = table.tau_mean[1], table.tau_std[1]
    ll = -0.5 * ((tau - mt) / st) ** 2 - np.log(st)
    if use_ild:
        mi, si = table.ild_mean[1], table.ild_std[1]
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


def localise(table: BinauralTable, tau: float, ild: np.ndarray, use_ild: bool = True
             ) -> Estimate:
    """The MAP calibration cell for one measurement."""
    lp = log_posterior(table, tau, ild, use_ild)
    d, a, e = np.unravel_index(int(np.argmax(lp)), lp.shape)
    return Estimate(float(table.distances[d]), float(table.azimuths[a]),
                    float(table.elevations[e]), float(np.exp(lp[d, a, e])))


@dataclass(frozen=True)
class LocalisationReport:
    """Errors over a set of test sources (angles in degrees at this edge)."""

    n: int
    azimuth_mae_deg: float
    elevation_mae_deg: float
    distance_ring_rate: float
    azimuth_mae_ild_off_deg: float

    def markdown(self) -> str:
        return ("| test sources | azimuth MAE | elevation MAE | distance ring right | "
                "azimuth MAE (ITD only) |\n|---|---|---|---|---|\n"
                f"| {self.n} | {self.azimuth_mae_deg:.2f}° | {self.elevation_mae_deg:.2f}° | "
                f"{100 * self.distance_ring_rate:.0f}% | {self.azimuth_mae_ild_off_deg:.2f}° |")


def summarise(truth: list[tuple[float, float, float]], estimates: list[Estimate],
              estimates_itd_only: list[Estimate], distances: np.ndarray) -> LocalisationReport:
    """Compare estimates with the true (distance, azimuth, elevation) of each test source.
    The distance ring is right when the estimate is the plan distance nearest the truth (in
    log distance, the BVM's metric)."""
    az = [abs(math.degrees(e.azimuth - t[1])) for t, e in zip(truth, estimates)]
    el = [abs(math.degrees(e.elevation - t[2])) for t, e in zip(truth, estimates)]
    ring = []
    for t, e in zip(truth, estimates):
        nearest = distances[int(np.argmin(np.abs(np.log(distances) - math.log(t[0]))))]
        ring.append(math.isclose(e.distance, nearest))
    az0 = [abs(math.degrees(e.azimuth - t[1])) for t, e in zip(truth, estimates_itd_only)]
    return LocalisationReport(len(truth), float(np.mean(az)), float(np.mean(el)),
                              float(np.mean(ring)), float(np.mean(az0)))
