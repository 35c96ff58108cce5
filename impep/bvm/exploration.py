"""Entropy-based active exploration (Ferreira, Pinho and Dias, "Active exploration using Bayesian
models for multimodal perception", ICIAR 2008, eq. 1; Ferreira et al. 2011, sec. 4.1.1).

Per cell the joint entropy of occupancy and local motion,
H(C) = −Σ_{o, v} P(o, v | z, c) log P(o, v | z, c). On each line of sight (θ, φ) the frontier
cell is the one just before the first cell with P(O = 1) > 0.5 (so the cells before it are
believed empty and it is not yet believed occupied); a line of sight with no such cell has its
frontier at the farthest cell (the edge of what was explored), and one whose first cell is
occupied has none. The exploration utility is

    U_C = (1 − P(O_C = 1)) · ‖∇H(C)‖ / max_F ‖∇H‖   on the frontier F, 0 elsewhere,

with ∇H from backward differences along ρ, θ, φ in index units, and the gaze goes to the
argmax of U within the PTU's limits. :class:`GazeChooser` adds the damping a real head needs:
a minimum fixation time (Ferreira et al. 2011 cite fixations of a few hundred ms), hysteresis (a new
site must beat the current one's utility by a margin), a dead zone (a site already within
a few degrees of the gaze is being looked at), and inhibition of return: directions fixated
in the last seconds have their utility lowered (a Gaussian of ``ior_width`` around each past
fixation, fading with ``ior_time``), so that the silhouette edges of the object in view, which
vision keeps uncertain, do not hold the gaze forever while another site (a voice heard off to
the side) waits. The seed does not describe this term; it is our addition, and
``ior_strength=0`` turns it off.

Sound captures the gaze (Ferreira et al. 2011, Fig. 16: "sound coming from the speaker on the right
triggers an estimate for occupancy from the binaural sensor model, and a consecutive
exploratory gaze shift"). In the map alone the auditory evidence is a soft blob whose entropy
gradient is far weaker than the silhouette edges stereo carves, so the entropy term by itself
rarely turns the head to a voice. :meth:`GazeChooser.choose` therefore takes an optional
``salience`` map in [0, 1] per line of sight — the runtime passes the support of the latest
binaural cues, normalised — added to U with the weight ``salience_weight`` (our addition, named
as such; 0 turns it off).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from impep.geometry import head_rotation

from .filter import OccupancyFilter
from .grid import Grid


def _kernels():
    from . import explore_kernels
    return explore_kernels


@dataclass
class ExplorationMap:
    """One evaluation. entropy, occupancy: (n, n_theta, n_phi) (nats, probability; entropy
    None when only the frontier's was computed, see :meth:`Explorer.evaluate`); frontier:
    (n_theta, n_phi) distance index of the frontier cell (−1: none); utility: (n_theta,
    n_phi) U of the frontier cell of each line of sight, in [0, 1]."""

    entropy: np.ndarray | None
    occupancy: np.ndarray
    frontier: np.ndarray
    utility: np.ndarray

    def mean_entropy(self) -> float:
        if self.entropy is None:
            raise ValueError("ExplorationMap.mean_entropy: this evaluation computed the "
                             "entropy around the frontier only; evaluate with "
                             "full_entropy=True (or use OccupancyFilter.marginals())")
        return float(self.entropy.mean())


class Explorer:
    """Evaluates the map's entropy, frontier and utility; buffers are reused between calls."""

    def __init__(self, grid: Grid, threshold: float = 0.5) -> None:
        if not 0 < threshold < 1:
            raise ValueError(f"Explorer: threshold must be in ]0, 1[, got {threshold}")
        self.grid = grid
        self.threshold = float(threshold)
        n, nt, npf = grid.shape
        self._ent = np.empty((n, nt, npf), np.float32)
        self._occ = np.empty((n, nt, npf), np.float32)
        self._frontier = np.empty((nt, npf), np.int32)
        self._grad = np.empty((nt, npf), np.float32)
        self._free = np.empty((nt, npf), np.float32)

    def attach(self, filt: OccupancyFilter) -> None:
        """Have ``filt``'s steps find this explorer's frontier terms in their last pass, while
        the new values are in cache (:meth:`OccupancyFilter.frontier_terms`), for
        ``evaluate(filt, full_entropy=False)``: a separate pass would fetch them again."""
        filt.frontier_threshold = self.threshold

    def evaluate(self, filt: OccupancyFilter, full_entropy: bool = True) -> ExplorationMap:
        """Entropy, frontier and utility of the filter's current state.

        ``full_entropy=False`` computes the entropy only where the utility needs it (the
        frontier cells and their backward neighbours: a fraction of the 17.5 million
        logarithms of the whole map), the same frontier and utility, with ``entropy`` None:
        taken from the filter's last step when it found them (a filter with
        ``frontier_threshold`` equal to this explorer's threshold), else read from its buffer
        (:func:`impep.bvm.explore_kernels.frontier_utility_from_state`). The live loop does
        that every step."""
        if filt.grid.shape != self.grid.shape:
            raise ValueError(f"Explorer: the filter's grid {filt.grid.shape} is not the "
                             f"explorer's {self.grid.shape}")
        k = _kernels()
        if full_entropy:
            # the step has summed them already when the filter fuses the entropy
            ent, occ = filt.marginals()
            np.copyto(self._ent, ent)
            np.copyto(self._occ, occ)
            k.frontier_utility(self._ent, self._occ, self.grid.wraps_theta, self.threshold,
                               self._frontier, self._grad, self._free)
        else:
            np.copyto(self._occ, filt.occupancy(copy=False))   # summed by the step
            terms = filt.frontier_terms(self.threshold)
            if terms is not None:          # found by the step's last pass, in cache
                for dst, src in zip((self._frontier, self._grad, self._free), terms):
                    np.copyto(dst, src)
            elif filt.entropy_ready:       # the step summed the whole map's entropy
                k.frontier_utility(filt.marginals()[0], self._occ, self.grid.wraps_theta,
                                   self.threshold, self._frontier, self._grad, self._free)
            else:
                buf, rot = filt.rotated_buffer
                k.frontier_utility_from_state(buf, rot, self._occ, self.grid.wraps_theta,
                                              self.threshold, self._frontier, self._grad,
                                              self._free, self._ent)
        on = self._frontier >= 0
        gmax = float(self._grad[on].max()) if on.any() else 0.0
        util = np.zeros_like(self._grad)
        if gmax > 0:
            np.multiply(self._free, self._grad / gmax, out=util, where=on)
        return ExplorationMap(self._ent if full_entropy else None, self._occ, self._frontier,
                              util)


def _times_transpose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b.T for a (..., 3) and b (m, 3) float32, as three broadcast multiply-adds: a matrix
    product this thin starts OpenBLAS's thread pool, whose threads then spin (a third of both
    cores in the live loop, perf 2026-12-12)."""
    return (a[..., 0:1] * b[:, 0] + a[..., 1:2] * b[:, 1]) + a[..., 2:3] * b[:, 2]


class GazeChooser:
    """Turns a utility map into a gaze target (pan, tilt), with damping.

    Parameters
    ----------
    grid : the BVM grid (its lines of sight).
    limits : ((pan_min, pan_max), (tilt_min, tilt_max)) rad, the PTU's.
    dwell : s, the shortest fixation before a new gaze shift.
    hysteresis : a new site must have U > (1 + hysteresis) · U(current site).
    dead_zone : rad; a best site closer than this to the current gaze does not move the head.
    min_utility : below this nothing is worth a saccade.
    """

    def __init__(self, grid: Grid, limits, dwell: float = 0.4, hysteresis: float = 0.2,
                 dead_zone: float = math.radians(3.0), min_utility: float = 1e-3,
                 ior_strength: float = 0.8, ior_width: float = math.radians(12.0),
                 ior_time: float = 4.0, salience_weight: float = 1.0) -> None:
        self.grid = grid
        self.salience_weight = float(salience_weight)
        self.ior_strength = float(ior_strength)
        self.ior_width = float(ior_width)
        self.ior_time = float(ior_time)
        self.fixations: list[tuple[float, np.ndarray]] = []   # (t, gaze direction in {PT})
        self.limits = limits
        self.dwell = float(dwell)
        self.hysteresis = float(hysteresis)
        self.dead_zone = float(dead_zone)
        self.min_utility = float(min_utility)
        T, P = np.meshgrid(grid.theta_centres(), grid.phi_centres(), indexing="ij")
        c = np.cos(P)
        # float32: the chooser runs every step past the dwell, over every line of sight
        self._dirs = np.stack([c * np.sin(T), np.sin(P), c * np.cos(T)],
                              axis=-1).astype(np.float32)                 # {E}
        self.target: tuple[float, float] | None = None
        self.t_last = -math.inf
        self.shifts = 0

    def _in_pt(self, pan: float, tilt: float) -> np.ndarray:
        """Every line of sight's direction in {PT} (n_theta, n_phi, 3) float32."""
        R = head_rotation(pan, tilt).astype(np.float32)
        return _times_transpose(self._dirs, R)

    def _targets(self, pan: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
        """Head angles that put each line of sight on the gaze axis: with pan-then-tilt the
        gaze direction in {PT} is (sin p cos t, sin t, cos p cos t), so p = atan2(x, z),
        t = asin(y) of the line of sight rotated into {PT}."""
        d = self._in_pt(pan, tilt)
        return np.arctan2(d[..., 0], d[..., 2]), np.arcsin(np.clip(d[..., 1], -1, 1))

    def _target_of(self, i: int, j: int, pan: float, tilt: float) -> tuple[float, float]:
        """The head angles of line of sight (i, j) in float64, held within the limits (the
        float32 test of the whole map may admit one a rounding beyond them)."""
        th, ph = self.grid.theta_centres()[i], self.grid.phi_centres()[j]
        d = head_rotation(pan, tilt) @ np.array([math.cos(ph) * math.sin(th), math.sin(ph),
                                                 math.cos(ph) * math.cos(th)])
        (p0, p1), (t0, t1) = self.limits
        return (min(max(math.atan2(d[0], d[2]), p0), p1),
                min(max(math.asin(max(-1.0, min(1.0, d[1]))), t0), t1))

    def reachable(self, pan: float, tilt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        tp, tt = self._targets(pan, tilt)
        (p0, p1), (t0, t1) = self.limits
        return (tp >= p0) & (tp <= p1) & (tt >= t0) & (tt <= t1), tp, tt

    def _gaze_terms(self, t: float, pan: float, tilt: float) -> tuple[np.ndarray, np.ndarray]:
        """(reachable, inhibition), each (n_theta, n_phi), in one pass
        (:func:`impep.bvm.explore_kernels.gaze_terms`: numpy's matrix products here would wake
        OpenBLAS's spinning threads every step)."""
        from impep.bvm import explore_kernels
        self.fixations = [(tf, g) for tf, g in self.fixations if t - tf < 3 * self.ior_time]
        fix = self.fixations if self.ior_strength > 0 else []
        G = np.array([g for _, g in fix], np.float32).reshape(len(fix), 3)
        amp = np.array([self.ior_strength * math.exp(-(t - tf) / self.ior_time)
                        for tf, _ in fix], np.float32)
        (p0, p1), (t0, t1) = self.limits
        half = math.pi / 2
        shape = self._dirs.shape[:2]
        ok = np.empty(shape, np.bool_)
        inhib = np.empty(shape, np.float32)
        explore_kernels.gaze_terms(self._dirs, head_rotation(pan, tilt).astype(np.float32),
                                   float(p0), float(p1), math.sin(max(t0, -half)),
                                   math.sin(min(t1, half)), G, amp,
                                   1.0 / self.ior_width ** 2, ok, inhib)
        return ok, inhib

    def inhibition(self, t: float, pan: float, tilt: float) -> np.ndarray:
        """(n_theta, n_phi) factor in [1 − strength, 1] on each line of sight: the product
        over the fixations g of the last 3 ``ior_time`` of 1 − a_g exp(−angle²/2w²),
        angle² ≈ 2(1 − d·g) for small angles, a_g = strength · exp(−age / ior_time)."""
        return self._gaze_terms(t, pan, tilt)[1]

    def choose(self, t: float, utility: np.ndarray, pan: float, tilt: float,
               salience: np.ndarray | None = None,
               gaze: tuple[float, float] | None = None) -> tuple[float, float] | None:
        """The next gaze (pan, tilt) in rad, or None to stay. ``pan, tilt``: the orientation
        of the map's frame in {PT} (the map is egocentric: its lines of sight turn with the
        head; a map stabilised in tilt passes tilt = 0); ``gaze``: where the head looks now,
        if not that. ``salience``: optional (n_theta, n_phi) map in [0, 1] added with
        ``salience_weight``."""
        gaze = (pan, tilt) if gaze is None else gaze
        if t - self.t_last < self.dwell:
            return None
        ok, inhib = self._gaze_terms(t, pan, tilt)
        score = utility if salience is None else utility + self.salience_weight * salience
        u = np.where(ok, score * inhib, 0.0)
        flat = int(np.argmax(u))
        i, j = np.unravel_index(flat, u.shape)
        best = float(u[i, j])
        if best < self.min_utility:
            return None
        cand = self._target_of(i, j, pan, tilt)
        if math.hypot(cand[0] - gaze[0], cand[1] - gaze[1]) < self.dead_zone:
            return None
        if self.target is not None:
            # the current site's utility now (its line of sight has turned with the head)
            R = head_rotation(pan, tilt)
            p, q = self.target
            d_pt = np.array([math.sin(p) * math.cos(q), math.sin(q), math.cos(p) * math.cos(q)])
            d_e = R.T @ d_pt
            th = math.atan2(d_e[0], d_e[2])
            ph = math.asin(max(-1.0, min(1.0, d_e[1])))
            ci = int(np.clip(self.grid.theta_index(th), 0, u.shape[0] - 1))
            cj = int(np.clip(self.grid.phi_index(ph), 0, u.shape[1] - 1))
            if best <= (1.0 + self.hysteresis) * float(u[ci, cj]):
                return None
        if self.target is not None:
            p, q = self.target
            self.fixations.append((t, np.array([math.sin(p) * math.cos(q), math.sin(q),
                                                math.cos(p) * math.cos(q)])))
        self.target = cand
        self.t_last = t
        self.shifts += 1
        return cand
