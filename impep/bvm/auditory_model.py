"""The auditory sensor model of the BVM: the direct and inverse auditory sensor models (DASM
and IASM) of Pinho, Ferreira, Bessière & Dias, "A Bayesian binaural system for 3D
sound-source localisation" (CogSys 2008), in the Bayesian Volumetric Map of Ferreira, Lobo &
Dias, "Bayesian real-time perception algorithms on GPU" (J. Real-Time Image Processing 2011).

Cues Z = [τ, ΔL(f_1) … ΔL(f_M)] (duck-typed like :class:`impep.audition.BinauralCues`:
``.tau`` in s, ``.ild`` in dB of shape (M,), ``.active``). A sound source at cell C, S_C, is a
special case of occupancy (S_C = 1 implies O_C = 1). The direct auditory sensor model (DASM):

    P(Z | O_C C) = Σ_S P(S_C | O_C C) P(τ | S_C C) Π_k P(ΔL(f_k) | S_C C)

with normal distributions whose μ, σ the binaural calibration measured for S = 1 (source at
C) and S = 0 (source elsewhere); the papers drop the τ-conditioning of the ILDs, so do we.
P(S = 1 | O = 0) = 0 and P(S = 1 | O = 1) = p_s (``p_source``, default 0.5): so

    P(Z | O = 0) = P(Z | S = 0),   P(Z | O = 1) = p_s P(Z | S = 1) + (1 − p_s) P(Z | S = 0).

Ferreira et al.'s IASM takes p_s = 1; a p_s below 1 means a silent occupied cell (a wall seen
by the cameras) is not freed by the audio. The inverse model (IASM) is the filter's estimation
step, P(O | Z C) ∝ P(O | C) P(Z | O C): this module returns the two log-likelihoods.

Calibration cells → BVM cells
-----------------------------
The table (:class:`impep.calibration.binaural_table.BinauralTable`) is first expanded to the
whole circle of azimuths by its symmetries. Each calibration cell sits where its source really
was in the head (the table's ``cell_azimuth``, ``cell_elevation``: the plan's pan and tilt put
it at interaural-polar coordinates, off the plan's azimuth and elevation except on the
horizontal plane). For every BVM (θ, φ) column and calibration distance, the continuous cell
indices whose interpolated true direction is the column's centre are found (Newton's method on
the bilinear map of the cells' directions, periodic in azimuth, held at the calibrated
elevations' edge beyond them: the PTU's tilt range limits the calibration), and the normal
parameters (μ and σ of τ and of every ΔL channel, for S = 0 and S = 1) are interpolated
bilinearly there. This happens once, when the model is built. Per call log P(Z | O = 0) and log
P(Z | O = 1) are evaluated per column and calibration distance, then interpolated linearly in
log-distance onto the BVM distance cells' centres (held at the nearest calibration distance
outside their range). Interpolating the log-likelihoods rather than the parameters along
distance keeps the work per call to the columns × calibration distances (the default plan has
N_d = 2), not the cells × cues: the ≤ 3 ms budget at 324,000 cells.

``weight`` tempers the whole likelihood (an exponent, default 1); cues that are NaN are left
out of the product; an inactive cue set (``.active`` False: no source segmented) gives no
evidence (zeros).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from impep.bvm.grid import Grid


def _lerp_weights(x: np.ndarray, xp: np.ndarray, period: float | None):
    """Indices (i0, i1) and weight w of i1 for linear interpolation of samples at ``xp``
    (increasing) at the points ``x``: periodic with ``period``, else held at the ends."""
    n = len(xp)
    if n == 1:
        z = np.zeros(len(x), np.int64)
        return z, z, np.zeros(len(x))
    if period is not None:
        ext = np.concatenate([xp, [xp[0] + period]])
        xx = xp[0] + np.mod(x - xp[0], period)
        pos = np.interp(xx, ext, np.arange(n + 1, dtype=float))
        i0 = np.minimum(np.floor(pos).astype(np.int64), n)
        w = pos - i0
        return i0 % n, (i0 + 1) % n, w
    pos = np.interp(x, xp, np.arange(n, dtype=float))
    i0 = np.minimum(np.floor(pos).astype(np.int64), n - 1)
    return i0, np.minimum(i0 + 1, n - 1), pos - i0


def _corners(u: np.ndarray, v: np.ndarray, A: int, E: int):
    """The table cells around fractional positions (u azimuth wrapping over A cells, v
    elevation held within E): corner indices (a0, a1, e0, e1) and the fractions (fu, fv)."""
    a0 = np.floor(u).astype(np.int64) % A
    a1 = (a0 + 1) % A
    fu = u - np.floor(u)
    e0 = np.minimum(np.floor(v).astype(np.int64), max(E - 2, 0))
    e1 = np.minimum(e0 + 1, E - 1)
    fv = v - e0 if E > 1 else np.zeros_like(v)
    return a0, a1, fu, e0, e1, fv


def _cell_positions(cell_az: np.ndarray, cell_el: np.ndarray, theta: np.ndarray,
                    phi: np.ndarray, plan_az: np.ndarray, plan_el: np.ndarray,
                    iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Where directions (θ, φ) (K,) fall among the calibration cells whose true directions
    are ``cell_az``, ``cell_el`` (A, E): continuous indices (u, v) (K,) such that the cells'
    directions interpolated bilinearly at (u, v) are (θ, φ); u periodic over A (azimuths
    cover the circle), v held within [0, E − 1] (beyond the calibrated elevations).

    Newton's method on the bilinear map, from the plan's own angles: the cells' true
    directions are their plan angles moved by the neck's interaural-polar geometry and the
    head's offset, a smooth and nearly identity map.
    """
    A, E = cell_az.shape
    i0, _, w = _lerp_weights(theta, plan_az, 2 * math.pi)
    u = i0 + w
    j0, _, v0 = _lerp_weights(phi, plan_el, None)
    v = np.clip(j0 + v0, 0.0, max(E - 1, 0))
    if E == 1:
        v = np.zeros_like(v)
    for _ in range(iterations):
        a0, a1, fu, e0, e1, fv = _corners(u, v, A, E)
        # the azimuths unwrapped around the cell's first corner
        base = cell_az[a0, e0]

        def unwrap(x):
            return base + np.remainder(x - base + math.pi, 2 * math.pi) - math.pi

        z00, z10 = base, unwrap(cell_az[a1, e0])
        z01, z11 = unwrap(cell_az[a0, e1]), unwrap(cell_az[a1, e1])
        y00, y10, y01, y11 = cell_el[a0, e0], cell_el[a1, e0], cell_el[a0, e1], cell_el[a1, e1]
        bz = (z00 * (1 - fu) + z10 * fu) * (1 - fv) + (z01 * (1 - fu) + z11 * fu) * fv
        by = (y00 * (1 - fu) + y10 * fu) * (1 - fv) + (y01 * (1 - fu) + y11 * fu) * fv
        rz = np.remainder(theta - bz + math.pi, 2 * math.pi) - math.pi
        ry = phi - by
        dzu = (z10 - z00) * (1 - fv) + (z11 - z01) * fv
        dzv = (z01 - z00) * (1 - fu) + (z11 - z10) * fu
        dyu = (y10 - y00) * (1 - fv) + (y11 - y01) * fv
        dyv = (y01 - y00) * (1 - fu) + (y11 - y10) * fu
        if E == 1:
            du = rz / np.where(np.abs(dzu) > 1e-12, dzu, 1e-12)
            dv = np.zeros_like(du)
        else:
            det = dzu * dyv - dzv * dyu
            det = np.where(np.abs(det) > 1e-12, det, 1e-12)
            du = (rz * dyv - dzv * ry) / det
            dv = (dzu * ry - rz * dyu) / det
        # at most a cell per step: the map is nearly the identity, a bigger step is a stray
        u = np.remainder(u + np.clip(du, -1, 1), A)
        v = np.clip(v + np.clip(dv, -1, 1), 0.0, max(E - 1, 0))
    return u, v


def _map_cells(a: np.ndarray, t, g: Grid, axes=(2, 3)) -> np.ndarray:
    """``a`` (S, D, A, E[, M]) of table ``t`` interpolated onto the grid's column centres
    (S, D, nT, nP[, M]) in the coordinates the cells were measured in: for each distance,
    each column's continuous cell indices (:func:`_cell_positions`), then bilinear."""
    th, ph = np.meshgrid(g.theta_centres(), g.phi_centres(), indexing="ij")
    shape = th.shape
    A, E = len(t.azimuths), len(t.elevations)
    out = []
    for d in range(len(t.distances)):
        u, v = _cell_positions(t.cell_azimuth[d], t.cell_elevation[d], th.ravel(), ph.ravel(),
                               t.azimuths, t.elevations)
        a0, a1, fu, e0, e1, fv = _corners(u, v, A, E)
        ad = a[:, d]                                                   # (S, A, E[, M])
        extra = (None,) * (ad.ndim - 3)
        wu = fu[(slice(None),) + extra]
        wv = fv[(slice(None),) + extra]
        val = ((ad[:, a0, e0] * (1 - wu) + ad[:, a1, e0] * wu) * (1 - wv)
               + (ad[:, a0, e1] * (1 - wu) + ad[:, a1, e1] * wu) * wv)   # (S, K[, M])
        out.append(val.reshape((val.shape[0],) + shape + val.shape[2:]))
    return np.stack(out, axis=1)


def _lerp2(a: np.ndarray, az: np.ndarray, el: np.ndarray, g: Grid, axes=(2, 3)) -> np.ndarray:
    """``a`` (..., A, E, ...) interpolated onto the grid's column centres (..., nT, nP, ...):
    periodic in azimuth, held beyond the calibrated elevations."""
    ax_t, ax_p = axes
    i0, i1, w = _lerp_weights(g.theta_centres(), az, 2 * math.pi)
    shape = [1] * a.ndim
    shape[ax_t] = -1
    a = (np.take(a, i0, axis=ax_t) * (1 - w).reshape(shape)
         + np.take(a, i1, axis=ax_t) * w.reshape(shape))
    j0, j1, v = _lerp_weights(g.phi_centres(), el, None)
    shape = [1] * a.ndim
    shape[ax_p] = -1
    return (np.take(a, j0, axis=ax_p) * (1 - v).reshape(shape)
            + np.take(a, j1, axis=ax_p) * v.reshape(shape))


@dataclass
class AuditoryModel:
    """The DASM of a binaural cue table on a grid.

    Parameters
    ----------
    grid : Grid
    table : BinauralTable
        A quadrant table is expanded by symmetry first.
    p_source : float
        P(S = 1 | O = 1), in ]0, 1].
    weight : float
        Exponent tempering the likelihood (> 0).
    use_ild : bool
        False: ITD only (the ITD-only result of Pinho et al. 2008).
    """

    grid: Grid
    table: object
    p_source: float = 0.5
    weight: float = 1.0
    use_ild: bool = True
    _mu: np.ndarray = field(init=False, repr=False)
    _inv: np.ndarray = field(init=False, repr=False)
    _logsig: np.ndarray = field(init=False, repr=False)
    _lognorm_cache: dict = field(init=False, repr=False, default_factory=dict)

    def __post_init__(self) -> None:
        from impep.calibration.binaural_table import BinauralTable
        if not isinstance(self.grid, Grid):
            raise TypeError("AuditoryModel: grid must be an impep.bvm.Grid")
        if not isinstance(self.table, BinauralTable):
            raise TypeError("AuditoryModel: table must be an "
                            "impep.calibration.binaural_table.BinauralTable (BinauralTable.load)")
        if not (0 < self.p_source <= 1):
            raise ValueError(f"AuditoryModel: p_source = {self.p_source!r} must be in ]0, 1]")
        if not (self.weight > 0 and math.isfinite(self.weight)):
            raise ValueError(f"AuditoryModel: weight = {self.weight!r} must be > 0")
        t = self.table.expand_symmetry()
        self.table = t
        g = self.grid
        mu_tau = _map_cells(t.tau_mean, t, g)
        sd_tau = _map_cells(t.tau_std, t, g)
        mu_ild = _map_cells(t.ild_mean, t, g)
        sd_ild = _map_cells(t.ild_std, t, g)
        # (S, D, nT, nP[, M]) → (D, S, nT, nP[, M])
        mu_tau, sd_tau = mu_tau.swapaxes(0, 1), sd_tau.swapaxes(0, 1)
        mu_ild, sd_ild = mu_ild.swapaxes(0, 1), sd_ild.swapaxes(0, 1)
        # τ in microseconds inside (keeps float32 well scaled); the density's unit cancels in
        # the per-cell normalisation of the filter.
        mu = np.concatenate([mu_tau[..., None] * 1e6, mu_ild], axis=-1)
        sd = np.concatenate([sd_tau[..., None] * 1e6, sd_ild], axis=-1)
        # C order, as the kernel reshapes its lognorm (sd keeps the swapped axes' strides)
        self._logsig = np.ascontiguousarray(np.log(sd), np.float32)
        # the kernel's layout (D, S, Q, nT, nP): the cue channels outermost, so that each one is
        # a contiguous pass over a run of columns (SIMD; channel-innermost, a column's channels
        # would be a short reduction each)
        self._mu = np.ascontiguousarray(np.moveaxis(mu, -1, 2), np.float32)
        self._inv = np.ascontiguousarray(np.moveaxis(1.0 / sd, -1, 2), np.float32)
        # distance mapping: BVM distance centres → (d0, d1, weight of d1), linear in log ρ
        dist = t.distances
        rc = g.rho_centres()
        if len(dist) == 1:
            pos = np.zeros(len(rc))
        else:
            pos = np.interp(np.log(rc), np.log(dist), np.arange(len(dist), dtype=float))
        d0 = np.minimum(np.floor(pos).astype(np.int64), len(dist) - 1)
        self._d0 = d0
        self._d1 = np.minimum(d0 + 1, len(dist) - 1)
        self._wd = pos - d0

    @property
    def n_channels(self) -> int:
        return self.table.n_channels

    def distance_mapping(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(d0, d1, w) per BVM distance cell: its log-likelihood is (1 − w) ℓ(d0) + w ℓ(d1)."""
        return self._d0.copy(), self._d1.copy(), self._wd.copy()

    def _lognorm(self, mask: np.ndarray) -> np.ndarray:
        key = mask.tobytes()
        ln = self._lognorm_cache.get(key)
        if ln is None:
            ln = (-(self._logsig * mask).sum(axis=-1)
                  - 0.5 * math.log(2 * math.pi) * mask.sum()).astype(np.float32)
            self._lognorm_cache = {key: ln}
        return ln

    def cue_vector(self, cues) -> np.ndarray | None:
        """[τ (µs), ΔL_1 … ΔL_M] of a cue set, or None if it carries no evidence."""
        for name in ("tau", "ild", "active"):
            if not hasattr(cues, name):
                raise TypeError(f"AuditoryModel: the cues have no attribute {name!r}; they need "
                                f".tau (s), .ild (dB, shape (M,)) and .active "
                                f"(impep.audition.BinauralCues)")
        if not bool(cues.active):
            return None
        ild = np.asarray(cues.ild, float).ravel()
        if ild.size != self.n_channels:
            raise ValueError(f"AuditoryModel: the cues have {ild.size} ILD channels, the "
                             f"calibration table {self.n_channels}; calibrate with the same "
                             f"filterbank")
        if hasattr(cues, "centre_freqs") and cues.centre_freqs is not None:
            cf = np.asarray(cues.centre_freqs, float).ravel()
            if cf.size == ild.size and not np.allclose(cf, self.table.centre_freqs, rtol=1e-3):
                raise ValueError("AuditoryModel: the cues' centre frequencies differ from the "
                                 "calibration table's; calibrate with the same filterbank")
        x = np.concatenate([[float(cues.tau) * 1e6], ild])
        return x

    def __call__(self, cues) -> tuple[np.ndarray, np.ndarray]:
        """(loglik_occupied, loglik_free), float32 ``grid.shape``; zeros without evidence."""
        return self.loglik(cues)

    def loglik(self, cues) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid
        x = self.cue_vector(cues)
        mask = None if x is None else np.isfinite(x).astype(np.float32)
        if mask is not None and not self.use_ild:
            mask[1:] = 0.0
        if mask is None or mask.sum() == 0:       # nothing heard: no evidence
            return np.zeros(g.shape, np.float32), np.zeros(g.shape, np.float32)
        x = np.where(mask > 0, x, 0.0)
        inv = self._inv if mask.all() else self._inv * mask[:, None, None]
        from impep.bvm import auditory_kernels as kernels
        # every cell is written by the kernel
        out0 = np.empty(g.shape, np.float32)
        out1 = np.empty(g.shape, np.float32)
        ps = self.p_source
        kernels.auditory_loglik(x, self._mu, inv, self._lognorm(mask), self._d0, self._d1,
                                self._wd, math.log(ps), math.log(max(1.0 - ps, 1e-300)),
                                float(self.weight), out0, out1)
        return out1, out0

    @staticmethod
    def add_capped(l1: np.ndarray, l0: np.ndarray, s1: np.ndarray, s0: np.ndarray,
                   occupancy: np.ndarray | None, ceiling: float, step_max: float) -> None:
        """Add the auditory evidence (s1, s0) to the summed evidence (l1, l0) in place, where
        it may count: only in cells whose P(O=1) (``occupancy``, grid-shaped; None: every
        cell) is below ``ceiling``, and never more than ``step_max`` nats of log-odds a
        step. A voice alone then never confirms a cell: vision must."""
        from impep.bvm import auditory_kernels as kernels
        masked = occupancy is not None
        kernels.add_audition(l1, l0, s1, s0, occupancy if masked else s1, float(ceiling),
                             float(step_max), masked)


def auditory_loglik(cues, grid: Grid, table, **params) -> tuple[np.ndarray, np.ndarray]:
    """One-shot :class:`AuditoryModel` ``(loglik_occupied, loglik_free)`` (build the model once
    and call it per cue set in a loop: building it interpolates the table)."""
    return AuditoryModel(grid, table, **params)(cues)
