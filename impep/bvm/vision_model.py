"""The stereovision sensor model of the BVM: every pixel is a 1-D range sensor.

Ferreira et al., CogSys 2008 ("Soft Evidence: Elementary Sensor Model", "Vision Sensor Model");
Ferreira, Pinho and Dias, "Bayesian sensor model for egocentric stereovision", 2008, sec. 3;
Yguel, Aycard and Laugier, "Efficient GPU-based construction of occupancy grids using several
laser range-finders", IROS 2006.

Input: a cyclopean depth map (duck-typed, like :class:`impep.vision.CyclopeanDepth`) with
arrays ``theta``, ``phi`` (rad), ``rho``, ``sigma_rho`` (m) and ``confidence`` λ ∈ [0, 1] of
the image's shape, NaN where there is no depth. Output: ``(loglik_occupied, loglik_free)``,
float32 arrays of ``grid.shape``, 0 where no pixel gave evidence.

**One ray.** A pixel looks along (θ, φ); its (θ, φ) column holds the cells c = 1..N (1-based
here, array index c − 1). In log-distance index space the reading is z = log_b(ρ̂ / ρmin) and
its standard deviation σ = σρ / (ρ̂ ln b) cells (first order; σρ = σmin / λ comes from the
stereo calibration through the depth map).

*Elementary model* P_j(Z), the reading when the first reflecting surface lies in cell j: the
surface is anywhere in the cell (uniform in log-distance) and the reading adds N(0, σ) noise,
so its density is G_j(z) = ∫_{j−1}^{j} N(t; z, σ) dt = Φ((j − z)/σ) − Φ((j − 1 − z)/σ) (the
Gaussian of the papers, integrated over the cell). "No detection" (ρ̂ > ρmax, z > N) has mass
G_j(ND) = ∫_{j−1}^{j} Φ((t − N)/σ) dt = σ [ψ((j − N)/σ) − ψ((j − 1 − N)/σ)], ψ(x) = xΦ(x) + φ(x).
Cell N + 1 is the virtual cell just beyond the grid ("nothing in the grid"). A small outlier
share η (``outlier``) of readings is uniform over [0, N] ∪ {ND} (density and mass 1/(N + 1)):
P_j = (1 − η) G_j + η/(N + 1). This bounds the evidence one ray can give (a Gaussian tail
would otherwise free a cell forever from one mismatched pixel).

*Occlusion* (cells independent with prior u = ``prior``; the first occupied cell decides):

    P(Z | O_c = 1) = Σ_{j<c} u(1−u)^{j−1} P_j + (1−u)^{c−1} P_c
    P(Z | O_c = 0) = Σ_{j<c} u(1−u)^{j−1} P_j
                     + (1−u)^{c−1} [Σ_{j>c} u(1−u)^{j−c−1} P_j + (1−u)^{N−c} P_{N+1}]

(:meth:`VisionModel.ray_likelihoods` evaluates them term by term; the kernel uses the
equivalent window form of :func:`impep.bvm.vision_kernels.vision_accumulate`, tested equal). Cells
behind the surface get a ratio near 1 (occluded: no information), cells in front of it a
ratio < 1, the cell of the reading > 1.

**Many pixels in one column.** At 640 × 480 with f ≈ 700 px one 1° × 2° column holds about
300 pixels whose errors are strongly correlated (same surface, overlapping matching windows);
the 2011 paper summed their log-likelihoods, which trusts one frame like 300 independent ones. Here
the column's pixels are pooled as a *mixture* (linear opinion pool): the column's reading is
one of its pixels, drawn with weight λ,

    P(Z_col | O_c) = Σ_i λ_i P(z_i | O_c) / Σ_i λ_i,

and the column's log-likelihood is tempered by κ = min(Σ_i λ_i / m, r) (m =
``pixels_per_reading``, r = ``readings_per_frame``, 1 by default):

    loglik_o[c] = κ · log P(Z_col | O_c = o).

m is the number of the depth map's pixels that make one independent reading: the pixels
one match's window spans (``depth.pixels_per_match``, the matcher's window area on the
map's grid; 1 when the map does not say), since neighbours within it are computed from the
same image pixels and share their errors. Tempering a likelihood by the effective number of
independent observations is the usual correction for correlated measurements treated as
independent (Thrun, Burgard and Fox, *Probabilistic Robotics*, MIT Press 2005, ch. 6, on
the beams of one scan). So κ = Σλ/m is the column's count of independent windows weighted
by their confidence: a column of n pixels of confidence λ counts nλ/m readings, λ when
all lie within one window, instead of saturating at one full reading once Σλ ≥ 1 (a column
full of doubtful pixels, λ a few hundredths, counted as much as a confident one). A frame
counts as (at most) r independent readings per column whatever the image resolution (not
over-trusted; duplicating pixels changes nothing), a column seen only by low-confidence
pixels counts less, and a column straddling a depth edge supports both surfaces instead of
vetoing both.

**Clear lines of sight.** A depth map may carry ``beyond``: the pixels whose surface lies
farther than the stereo matcher's range (:attr:`impep.vision.CyclopeanDepth.beyond`, ρ̂ the
nearest it can be). When that is past ρmax (and ``far_as_free``) each is a "no detection"
reading of its column, pooled like the others: without it a textured background beyond the
matcher's range gives no depth, and what a moving object uncovers in front of it is never
seen free.

**Ignored pixels** (no evidence, never NaN in the output): any non-finite field, λ ≤ 0,
σρ ≤ 0, ρ̂ ≤ ρmin (the surface is in front of the map and occludes the whole column),
ρ̂ > ``max_range``, (θ, φ) outside the grid, and ρ̂ > ρmax when ``far_as_free`` is False
(with the default True such a reading is the model's "no detection": the column is free).

Speed: the Gaussian CDF Φ and ψ are tabulated (step 1/256, linear interpolation, absolute
error < 1e-6, well under the outlier floor) and only evaluated within 8.5 σ of the reading.
Outside that window P_j is the outlier floor and the likelihoods are constant along the ray
(before and after the window), so a pixel costs O(window), not O(N): it adds to a difference
array over its column's cells (float64), integrated once per column at the end. The pixels are
split over the threads, each with its own column accumulators.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from impep.bvm.grid import Grid

_TAB_REACH = 8.5
_TAB_STEP = 1.0 / 256


def _phi_psi_tables() -> tuple[np.ndarray, np.ndarray]:
    from scipy.special import ndtr
    x = np.arange(-_TAB_REACH, _TAB_REACH + 0.5 * _TAB_STEP, _TAB_STEP)
    cdf = ndtr(x)
    pdf = np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)
    return cdf, x * cdf + pdf


def _psi(x):
    from scipy.special import ndtr
    x = np.asarray(x, float)
    return x * ndtr(x) + np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


@dataclass
class VisionModel:
    """The vision sensor model on a grid (see the module docstring for the equations).

    Parameters
    ----------
    grid : Grid
    prior : float
        u, prior occupancy of the cells along a ray, in ]0, 1[.
    outlier : float
        η, share of readings uniform over the ray, in ]0, 1[.
    far_as_free : bool
        Readings beyond ρmax are "no detection" (True) or ignored (False).
    max_range : float
        Readings beyond this distance (m) are ignored (the stereo rig's useful range).
    pixels_per_reading : float or None
        m of the column weight κ = min(Σλ / m, r); None (the default): the depth map's
        ``pixels_per_match`` (1 when it has none).
    readings_per_frame : float
        r of the column weight.
    sigma_min : float
        Floor of σ in log-index cells (keeps a perfect pixel finite).

    The model keeps its column accumulators between calls (no allocation per frame): use one
    model per thread.
    """

    grid: Grid
    prior: float = 0.1
    outlier: float = 0.01
    far_as_free: bool = True
    max_range: float = math.inf
    pixels_per_reading: float | None = None
    readings_per_frame: float = 1.0
    sigma_min: float = 1e-3
    _tables: tuple = field(init=False, repr=False)
    _acc: np.ndarray | None = field(init=False, repr=False, default=None)
    _acc_dirty: bool = field(init=False, repr=False, default=False)
    last_pixels_used: int = field(init=False, default=0)

    def __post_init__(self) -> None:
        if not isinstance(self.grid, Grid):
            raise TypeError("VisionModel: grid must be an impep.bvm.Grid")
        checks = (("prior", 0 < self.prior < 1, "in ]0, 1["),
                  ("outlier", 0 < self.outlier < 1, "in ]0, 1[ (a pure Gaussian has "
                                                    "zero tails: one pixel could veto a cell)"),
                  ("max_range", self.max_range > 0, "> 0 m"),
                  ("pixels_per_reading", self.pixels_per_reading is None
                   or self.pixels_per_reading > 0, "> 0 or None (the depth map's)"),
                  ("readings_per_frame", self.readings_per_frame > 0, "> 0"),
                  ("sigma_min", self.sigma_min > 0, "> 0 cells"))
        for name, ok, what in checks:
            if not ok:
                raise ValueError(f"VisionModel: {name} = {getattr(self, name)!r} must be {what}")
        self._tables = _phi_psi_tables()

    # ---------------------------------------------------------------------------- reference
    def elementary(self, z: float | None, sigma: float) -> np.ndarray:
        """P_j(Z), j = 1..N+1, of one reading: z in log-index cells, or None for "no
        detection"; σ in cells. Float64 (N + 1,), straight from the closed form."""
        n, eta = self.grid.n, self.outlier
        j = np.arange(1, n + 2, dtype=float)
        from scipy.special import ndtr
        if z is None:
            g = sigma * (_psi((j - n) / sigma) - _psi((j - 1 - n) / sigma))
        else:
            g = ndtr((j - z) / sigma) - ndtr((j - 1 - z) / sigma)
        inside = z is None or 0.0 <= z <= n          # the outliers' support: [0, N] ∪ {ND}
        return (1 - eta) * g + (eta / (n + 1) if inside else 0.0)

    def ray_likelihoods(self, z: float | None, sigma: float) -> tuple[np.ndarray, np.ndarray]:
        """(P(Z | O_c = 1), P(Z | O_c = 0)) for c = 1..N of one reading, float64 (N,) each,
        evaluated term by term from the occlusion formulas (the reference the fast kernel is
        tested against)."""
        p = self.elementary(z, sigma)          # p[j - 1] = P_j
        n, u = self.grid.n, self.prior
        occ = np.empty(n)
        free = np.empty(n)
        for c in range(1, n + 1):
            before = sum(u * (1 - u) ** (j - 1) * p[j - 1] for j in range(1, c))
            after = sum(u * (1 - u) ** (j - c - 1) * p[j - 1] for j in range(c + 1, n + 1))
            occ[c - 1] = before + (1 - u) ** (c - 1) * p[c - 1]
            free[c - 1] = before + (1 - u) ** (c - 1) * (after + (1 - u) ** (n - c) * p[n])
        return occ, free

    def posterior(self, z: float | None, sigma: float) -> np.ndarray:
        """P(O_c = 1 | Z) along one ray (c = 1..N) from the prior u: the papers' inference
        figure."""
        occ, free = self.ray_likelihoods(z, sigma)
        u = self.prior
        return u * occ / (u * occ + (1 - u) * free)

    # ---------------------------------------------------------------------------- frame
    def __call__(self, depth) -> tuple[np.ndarray, np.ndarray]:
        """(loglik_occupied, loglik_free) of a cyclopean depth map, float32 ``grid.shape``."""
        return self.loglik(depth)

    def loglik(self, depth) -> tuple[np.ndarray, np.ndarray]:
        arrays = []
        shape = None
        for name in ("theta", "phi", "rho", "sigma_rho", "confidence"):
            if not hasattr(depth, name):
                raise TypeError(f"VisionModel: the depth map has no attribute {name!r}; it needs "
                                f".theta, .phi, .rho, .sigma_rho, .confidence arrays "
                                f"(impep.vision.CyclopeanDepth)")
            a = np.asarray(getattr(depth, name))
            if shape is None:
                shape = a.shape
            elif a.shape != shape:
                raise ValueError(f"VisionModel: depth.{name} has shape {a.shape}, depth.theta "
                                 f"has {shape}; all five arrays must have the image's shape")
            arrays.append(np.ascontiguousarray(a, dtype=np.float32).ravel())
        far = getattr(depth, "beyond", None)
        g = self.grid
        if far is not None and self.far_as_free and np.size(far.rho) \
                and float(np.min(far.rho)) > g.rho_max:
            # lines of sight clear past the grid: "no detection" readings of their own,
            # pooled in their columns with the pixels that have a depth
            arrays = [np.concatenate([a, np.asarray(getattr(far, name), np.float32).ravel()])
                      for a, name in zip(arrays, ("theta", "phi", "rho", "sigma_rho",
                                                  "confidence"))]
        from impep.bvm import vision_kernels as kernels
        import numba
        chunks = max(1, numba.get_num_threads())
        cols = g.n_theta * g.n_phi
        if self._acc is None or self._acc.shape[0] != chunks:
            self._acc = np.zeros((chunks, cols, 2, g.n + 1), np.float64)
            self._wsum = np.zeros((chunks, cols), np.float64)
            self._used = np.zeros(chunks, np.int64)
        elif self._acc_dirty:     # a frame that failed between the two kernels
            self._acc.fill(0.0)
            self._wsum.fill(0.0)
        self._acc_dirty = True
        phi_tab, psi_tab = self._tables
        kernels.vision_accumulate(
            *arrays, self._acc, self._wsum, self._used,
            g.n, g.rho_min, g.log_base, g.theta_min, g.dtheta, g.n_theta, g.phi_min, g.dphi,
            g.n_phi, g.wraps_theta, self.prior, self.outlier, self.far_as_free,
            float(self.max_range) if math.isfinite(self.max_range) else 1e300,
            self.sigma_min, phi_tab, psi_tab, -_TAB_REACH, 1.0 / _TAB_STEP)
        self.last_pixels_used = int(self._used.sum())
        m = self.pixels_per_reading
        if m is None:
            m = float(getattr(depth, "pixels_per_match", 1.0))
            if not (math.isfinite(m) and m > 0):
                raise ValueError(f"VisionModel: depth.pixels_per_match = {m!r} must be > 0")
        # fresh arrays, the caller's to keep and change (the live loop adds audition in place)
        ll0 = np.empty(g.shape, np.float32)
        ll1 = np.empty(g.shape, np.float32)
        kernels.vision_finish(self._acc, self._wsum, ll0, ll1, self.outlier / (g.n + 1),
                              float(m), float(self.readings_per_frame))
        self._acc_dirty = False          # vision_finish cleared what the frame wrote
        return ll1, ll0


def vision_loglik(depth, grid: Grid, **params) -> tuple[np.ndarray, np.ndarray]:
    """One-shot :class:`VisionModel` ``(loglik_occupied, loglik_free)`` of a depth map (build
    the model once and call it per frame in a loop)."""
    return VisionModel(grid, **params)(depth)
