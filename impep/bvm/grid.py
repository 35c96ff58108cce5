"""The egocentric log-spherical grid of the Bayesian Volumetric Map.

Ferreira et al. 2011, sec. 4.1.1: the domain ]log_b ρmin, log_b ρmax] × ]θmin, θmax] ×
]φmin, φmax] in the egocentric frame {E} (X left, Y up, Z forward; azimuth θ = atan2(x, z)
positive to the left, elevation φ positive up, see :mod:`impep.geometry`).

Distance edges ρ_k = ρmin · b^k, k = 0..N, with b = (ρmax / ρmin)^(1/N); in log-distance index
space z = log_b(ρ / ρmin) the distance cell k (0-based array index) is ]k, k + 1] — the paper's
1-based cell k + 1, indexed by its far corner ρ_{k+1}. Angles likewise: azimuth cell i is
]θmin + i Δθ, θmin + (i + 1) Δθ], elevation cell j is ]φmin + j Δφ, φmin + (j + 1) Δφ].

Array axes everywhere in :mod:`impep.bvm`: ``(k, i, j)`` = (distance, azimuth, elevation), so
``Grid.shape == (n, n_theta, n_phi)``. The paper's configuration (its Fig. 16) is the default of
:class:`impep.config.BvmConfig`: N = 10, ρ ∈ ]1, 2.5] m, Δθ = 1°, Δφ = 2°, 324,000 cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

_TOL = 1e-6


@dataclass(frozen=True)
class Grid:
    """A log-spherical grid (metres, radians).

    Parameters
    ----------
    n : int
        Number of distance cells N (any N >= 1).
    rho_min, rho_max : float
        Distance range ]ρmin, ρmax] in metres.
    dtheta, dphi : float
        Azimuth and elevation cell sizes (rad); each must divide its range into whole cells.
    theta_min, theta_max : float
        Azimuth range ]θmin, θmax] within [-π, π]; a full turn wraps around.
    phi_min, phi_max : float
        Elevation range ]φmin, φmax] within [-π/2, π/2].
    """

    n: int
    rho_min: float
    rho_max: float
    dtheta: float
    dphi: float
    theta_min: float = -math.pi
    theta_max: float = math.pi
    phi_min: float = -math.pi / 2
    phi_max: float = math.pi / 2
    n_theta: int = field(init=False)
    n_phi: int = field(init=False)
    base: float = field(init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.n, (int, np.integer)) or isinstance(self.n, bool) or self.n < 1:
            raise ValueError(f"Grid: n = {self.n!r} must be an integer >= 1 (distance cells)")
        for name in ("rho_min", "rho_max", "dtheta", "dphi"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise ValueError(f"Grid: {name} = {v!r} must be a finite number > 0")
        if not self.rho_max > self.rho_min:
            raise ValueError(f"Grid: rho_max = {self.rho_max} m must be greater than "
                             f"rho_min = {self.rho_min} m")
        counts = []
        for lo, hi, step, bound, name in (
                (self.theta_min, self.theta_max, self.dtheta, math.pi, "theta"),
                (self.phi_min, self.phi_max, self.dphi, math.pi / 2, "phi")):
            if not (-bound - 1e-9 <= lo < hi <= bound + 1e-9):
                raise ValueError(f"Grid: {name}_min/{name}_max = {lo:g}/{hi:g} rad must satisfy "
                                 f"-{bound:g} <= min < max <= {bound:g}")
            cells = (hi - lo) / step
            if abs(cells - round(cells)) > _TOL or round(cells) < 1:
                raise ValueError(f"Grid: d{name} = {step:g} rad must divide the {name} range "
                                 f"({hi - lo:g} rad) into whole cells (got {cells:g})")
            counts.append(int(round(cells)))
        object.__setattr__(self, "n", int(self.n))
        object.__setattr__(self, "n_theta", counts[0])
        object.__setattr__(self, "n_phi", counts[1])
        object.__setattr__(self, "base", (self.rho_max / self.rho_min) ** (1.0 / self.n))

    # ----------------------------------------------------------------------------------------
    @classmethod
    def from_config(cls, cfg) -> "Grid":
        """The grid of an :class:`impep.config.BvmConfig` (the rig file's ``[bvm]``), or of a
        whole :class:`impep.config.RigConfig` (``Grid.from_config(load_rig("rig.toml"))``)."""
        cfg = getattr(cfg, "bvm", cfg)
        return cls(cfg.n, cfg.rho_min, cfg.rho_max, cfg.dtheta, cfg.dphi,
                   cfg.theta_min, cfg.theta_max, cfg.phi_min, cfg.phi_max)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(n, n_theta, n_phi): distance, azimuth, elevation."""
        return (self.n, self.n_theta, self.n_phi)

    @property
    def size(self) -> int:
        """Number of cells."""
        return self.n * self.n_theta * self.n_phi

    @property
    def wraps_theta(self) -> bool:
        """True when the azimuth range is a full turn (θ indices wrap around)."""
        return abs(self.theta_max - self.theta_min - 2 * math.pi) < 1e-9

    @property
    def log_base(self) -> float:
        """ln b: a relative distance error σρ/ρ is σρ / (ρ ln b) cells in log-index space."""
        return math.log(self.base)

    # ---------------------------------------------------------------------------- edges
    def rho_edges(self) -> np.ndarray:
        """(n + 1,) distance edges ρ_k = ρmin b^k (m); cell k is ]ρ_k, ρ_{k+1}]."""
        return self.rho_min * self.base ** np.arange(self.n + 1, dtype=float)

    def theta_edges(self) -> np.ndarray:
        """(n_theta + 1,) azimuth edges (rad)."""
        return self.theta_min + self.dtheta * np.arange(self.n_theta + 1, dtype=float)

    def phi_edges(self) -> np.ndarray:
        """(n_phi + 1,) elevation edges (rad)."""
        return self.phi_min + self.dphi * np.arange(self.n_phi + 1, dtype=float)

    def rho_centres(self) -> np.ndarray:
        """(n,) distances of the cells' centres in log space, ρmin b^(k + 1/2) (m)."""
        return self.rho_min * self.base ** (np.arange(self.n, dtype=float) + 0.5)

    def theta_centres(self) -> np.ndarray:
        """(n_theta,) azimuths of the cells' centres (rad)."""
        return self.theta_min + self.dtheta * (np.arange(self.n_theta, dtype=float) + 0.5)

    def phi_centres(self) -> np.ndarray:
        """(n_phi,) elevations of the cells' centres (rad)."""
        return self.phi_min + self.dphi * (np.arange(self.n_phi, dtype=float) + 0.5)

    def centres(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho, theta, phi): three float64 arrays of ``shape``, the cells' centres."""
        r, t, p = np.meshgrid(self.rho_centres(), self.theta_centres(), self.phi_centres(),
                              indexing="ij")
        return r, t, p

    def far_corners(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho, theta, phi) arrays of ``shape``: each cell's index point, its far corner
        (log_b ρmax, θmax, φmax) of the cell (Ferreira et al. 2011, sec. 4.1.1)."""
        r, t, p = np.meshgrid(self.rho_edges()[1:], self.theta_edges()[1:],
                              self.phi_edges()[1:], indexing="ij")
        return r, t, p

    # ---------------------------------------------------------------------------- indices
    def log_index(self, rho) -> np.ndarray:
        """Continuous log-distance index z = log_b(ρ / ρmin): cell k is z ∈ ]k, k + 1]."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.log(np.asarray(rho, float) / self.rho_min) / self.log_base

    def _angle_index(self, a, lo: float, step: float, count: int, wrap: bool) -> np.ndarray:
        a = np.asarray(a, float)
        if wrap:
            a = lo + np.mod(a - lo, 2 * math.pi)
            a = np.where(a == lo, lo + 2 * math.pi, a)      # ]lo, lo + 2π]
        with np.errstate(invalid="ignore"):
            idx = np.ceil((a - lo) / step) - 1
            ok = np.isfinite(idx) & (idx >= 0) & (idx < count)
        return np.where(ok, idx, -1).astype(np.int64)

    def theta_index(self, theta) -> np.ndarray:
        """Azimuth cell of θ (rad), -1 outside the grid (a full turn wraps)."""
        return self._angle_index(theta, self.theta_min, self.dtheta, self.n_theta,
                                 self.wraps_theta)

    def phi_index(self, phi) -> np.ndarray:
        """Elevation cell of φ (rad), -1 outside the grid."""
        return self._angle_index(phi, self.phi_min, self.dphi, self.n_phi, False)

    def rho_index(self, rho) -> np.ndarray:
        """Distance cell of ρ (m), -1 outside ]ρmin, ρmax] (NaN included)."""
        z = self.log_index(rho)
        with np.errstate(invalid="ignore"):
            k = np.ceil(z - 1e-12) - 1
            ok = np.isfinite(k) & (k >= 0) & (k < self.n)
        return np.where(ok, k, -1).astype(np.int64)

    def index_of(self, rho, theta, phi) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(k, i, j) int64 cell indices of points in spherical coordinates, -1 outside."""
        k, i, j = self.rho_index(rho), self.theta_index(theta), self.phi_index(phi)
        out = (k < 0) | (i < 0) | (j < 0)
        return (np.where(out, -1, k), np.where(out, -1, i), np.where(out, -1, j))

    def coordinates(self, k, i, j) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rho, theta, phi) of the centres of cells (k, i, j)."""
        k, i, j = (np.asarray(x) for x in (k, i, j))
        if np.any((k < 0) | (k >= self.n) | (i < 0) | (i >= self.n_theta) | (j < 0)
                  | (j >= self.n_phi)):
            raise IndexError(f"Grid.coordinates: index outside the grid of shape {self.shape}")
        return (self.rho_centres()[k], self.theta_centres()[i], self.phi_centres()[j])

    # ---------------------------------------------------------------------------- plots
    def to_cartesian(self, rho=None, theta=None, phi=None) -> np.ndarray:
        """Points (..., 3) in {E} (X left, Y up, Z forward, metres) of spherical coordinates;
        with no arguments the cells' centres, an array of ``shape + (3,)`` for plots."""
        if rho is None:
            rho, theta, phi = self.centres()
        from impep.geometry import spherical_to_cartesian
        return spherical_to_cartesian(rho, theta, phi)

    def cell_volumes(self) -> np.ndarray:
        """(n, n_theta, n_phi) volumes of the cells (m³): ∫ρ² cos φ dρ dθ dφ."""
        r = self.rho_edges()
        p = self.phi_edges()
        vr = (r[1:] ** 3 - r[:-1] ** 3) / 3.0
        vp = np.sin(p[1:]) - np.sin(p[:-1])
        return (vr[:, None, None] * self.dtheta * vp[None, None, :]
                * np.ones((1, self.n_theta, 1)))

    # ---------------------------------------------------------------------------- memory
    def memory_bytes(self, motions: int = 27, dtype_bytes: int = 4) -> dict[str, int]:
        """Memory estimate (bytes) of a filter on this grid.

        ``state``: the joint P(O, V), 2 × motions values per cell; ``observations``: the two
        log-likelihood arrays; ``filter``: the most :class:`~impep.bvm.OccupancyFilter` holds
        (the state updated in place, plus a second buffer once the map is shifted for
        egomotion, plus the observations).
        """
        state = self.size * 2 * motions * dtype_bytes
        obs = 2 * self.size * dtype_bytes
        return {"state": state, "observations": obs, "filter": 2 * state + obs}

    def __repr__(self) -> str:
        return (f"Grid(n={self.n}, rho=]{self.rho_min:g}, {self.rho_max:g}] m, "
                f"dtheta={math.degrees(self.dtheta):g} deg, dphi={math.degrees(self.dphi):g} "
                f"deg, shape={self.shape})")
