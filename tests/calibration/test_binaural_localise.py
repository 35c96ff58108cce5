"""The localisation check's estimator: distances between the calibrated ones."""

import math

import numpy as np
import pytest

from impep.calibration.binaural_localise import between_distances, localise
from impep.calibration.binaural_table import BinauralTable

DEG = math.pi / 180
OFFSET = 0.06           # m: a pan-tilt offset's parallax, e sin θ / ρ


def parallax_table():
    """A table whose cells' true azimuths are the plan's moved by a parallax ∝ 1/ρ and whose
    cues depend on the true azimuth only, with no noise."""
    dist = np.array([0.32, 3.2])
    az = np.arange(0, 90, 2) * DEG
    el = np.array([-5.0, 5.0]) * DEG
    cf = np.geomspace(300, 8000, 6)
    true = az[None, :, None] + OFFSET * np.sin(az)[None, :, None] / dist[:, None, None]
    true = np.broadcast_to(true, (2, len(az), 2))
    cell_el = np.broadcast_to(el[None, None, :], true.shape)
    tau = 0.15 / 343 * np.sin(true)
    ild = 10 * np.sin(true)[..., None] * np.sqrt(cf / 8000)
    reps = 4
    rng = np.random.default_rng(3)
    raw_tau = tau[..., None] + rng.normal(0, 1e-6, tau.shape + (reps,))
    raw_ild = ild[:, :, :, None, :] + rng.normal(0, 0.05, ild.shape[:3] + (reps, len(cf)))
    src = np.stack(np.broadcast_arrays(dist[:, None, None, None], true[..., None],
                                       cell_el[..., None]), -1)
    src = np.broadcast_to(src, (2, len(az), 2, reps, 3))
    return BinauralTable.from_measurements(dist, az, el, cf, raw_tau, raw_ild,
                                           min_std=(25e-6, 1.0), source=src)


def test_directions_between_distances_follow_the_parallax():
    t = parallax_table()
    dist, *_, caz, _ = between_distances(t, 8)
    want = t.azimuths[None, :, None] + OFFSET * np.sin(t.azimuths)[None, :, None] / dist[:, None,
                                                                                          None]
    # the mean unit vector's azimuth departs from the per-measurement one by nothing here;
    # linear in 1/ρ is exact for a parallax ∝ 1/ρ
    assert np.max(np.abs(caz - want)) < 1e-9
    assert dist[0] == pytest.approx(0.32) and dist[-1] == pytest.approx(3.2)


def test_a_source_between_the_distances_is_placed_where_it_is():
    t = parallax_table()
    for rho, th in [(1.0, 50 * DEG), (2.0, 30 * DEG)]:
        true = th + OFFSET * math.sin(th) / rho            # its direction at that distance
        tau = 0.15 / 343 * math.sin(true)
        ild = 10 * math.sin(true) * np.sqrt(t.centre_freqs / 8000)
        est = localise(t, tau, ild, use_ild=False)
        assert abs(est.azimuth - true) < 0.5 * DEG
