"""The log-spherical grid: shape, far-corner indexing, coordinates, errors."""

import math

import numpy as np
import pytest

from impep.bvm import Grid
from impep.config import BvmConfig, parse_rig

DEG = math.pi / 180


def test_seed_configuration_from_config():
    g = Grid.from_config(BvmConfig())
    assert g.shape == (10, 360, 90)
    assert g.size == 324_000
    assert g.wraps_theta
    assert g.base == pytest.approx(2.5 ** 0.1)
    r, t, p = g.centres()
    assert r.shape == t.shape == p.shape == g.shape
    assert g.memory_bytes(27)["state"] == 324_000 * 2 * 27 * 4


def test_from_a_rig_file():
    rig = parse_rig("[bvm]\nn = 20\ndtheta_deg = 0.5\nrho_max_m = 4.0\n")
    g = Grid.from_config(rig)
    assert g.shape == (20, 720, 90) and g.rho_max == 4.0
    assert Grid.from_config(rig.bvm) == g


def test_edges_and_far_corner_indexing():
    g = Grid(10, 1.0, 2.5, 1 * DEG, 2 * DEG)
    e = g.rho_edges()
    assert e[0] == pytest.approx(1.0) and e[-1] == pytest.approx(2.5)
    # cell k is ]rho_k, rho_k+1]: the far edge belongs to the cell, the near edge does not
    assert g.rho_index(e[3]) == 2
    assert g.rho_index(e[3] * (1 + 1e-9)) == 3
    assert g.rho_index(1.0) == -1 and g.rho_index(2.5) == 9
    assert g.rho_index(2.5 * (1 + 1e-9)) == -1 and g.rho_index(np.nan) == -1
    # azimuth ]-pi, pi]: pi is the last cell, -pi wraps onto it, just above -pi is cell 0
    assert g.theta_index(math.pi) == 359
    assert g.theta_index(-math.pi) == 359
    assert g.theta_index(-math.pi + 1e-9) == 0
    assert g.theta_index(3 * math.pi / 2) == g.theta_index(-math.pi / 2)
    assert g.phi_index(-math.pi / 2) == -1 and g.phi_index(math.pi / 2) == 89


def test_centres_round_trip_and_cartesian():
    g = Grid(7, 0.5, 4.0, 10 * DEG, 15 * DEG)
    r, t, p = g.centres()
    k, i, j = g.index_of(r, t, p)
    kk, ii, jj = np.indices(g.shape)
    assert np.array_equal(k, kk) and np.array_equal(i, ii) and np.array_equal(j, jj)
    rr, tt, pp = g.coordinates(kk, ii, jj)
    assert np.allclose(rr, r) and np.allclose(tt, t)
    xyz = g.to_cartesian(np.array([2.0, 2.0]), np.array([0.0, math.pi / 2]), np.zeros(2))
    assert np.allclose(xyz[0], [0, 0, 2]) and np.allclose(xyz[1], [2, 0, 0])  # Z fwd, X left
    assert g.to_cartesian().shape == g.shape + (3,)


def test_any_n_and_partial_ranges():
    g = Grid(40, 1.0, 11.0, 0.5 * DEG, 2 * DEG, theta_min=-30 * DEG, theta_max=30 * DEG)
    assert g.shape == (40, 120, 90) and not g.wraps_theta
    assert g.theta_index(31 * DEG) == -1 and g.theta_index(-30 * DEG) == -1
    big = Grid(64, 0.3, 30.0, 5 * DEG, 5 * DEG)
    assert big.shape == (64, 72, 36)


def test_cell_volumes_fill_the_shell():
    g = Grid(5, 1.0, 2.0, 10 * DEG, 10 * DEG)
    assert g.cell_volumes().sum() == pytest.approx(4 / 3 * math.pi * (2.0 ** 3 - 1.0))


@pytest.mark.parametrize("kwargs, words", [
    (dict(n=0), "n = 0"),
    (dict(rho_min=3.0), "greater than"),
    (dict(dtheta=0.7 * DEG), "whole cells"),
    (dict(phi_min=-2.0), "phi_min"),
    (dict(dphi=-1.0), "dphi"),
])
def test_bad_grids_say_what_to_fix(kwargs, words):
    args = dict(n=10, rho_min=1.0, rho_max=2.5, dtheta=1 * DEG, dphi=2 * DEG)
    args.update(kwargs)
    with pytest.raises(ValueError, match=words):
        Grid(**args)
