"""The Bayesian occupancy filter with local motion on the log-spherical grid.

Tay, Mekhnacha, Chen, Yguel and Laugier, "An efficient formulation of the Bayesian
occupation filter for target tracking in dynamic environments", IJAV 2008, as adapted to the
BVM by Ferreira et al. 2011 (sec. 4.1.1). Per cell c the state is the joint P(O_c, V_c) over occupancy
O ∈ {0, 1} and a finite set of local motions V (index displacements (dk, di, dj) per step
along (ρ, θ, φ)). Two models (``model``; docs/bvm.md states both with their equations):

**memory** (the default): a working memory after the static/dynamic split of Rummelhard,
Nègre and Laugier, "Conditional Monte Carlo Dense Occupancy Tracker", IEEE ITSC 2015. Free
space and static occupancy do not move; only moving occupancy is carried by its motion.
Slot (0, rest) holds P(free) F, (1, rest) P(static) S, (1, v) the occupancy moving by v, D_v;
the free slots of the other motions hold the floor; a cell with no history is F = 1 − u,
S = u (the unknown holds no motion). With ε = (1 − e^(−Δt/τ))/3 (τ =
``memory_s``, Δt = ``step_s``), the motion prior π (``motion_prior``), the prior occupancy u,
the moving mass arriving I = Σ_v D_v(c − v) (none from outside the grid) and leaving
L = Σ_v D_v(c), the newly occupied mass B = ε F + u L, and σ = 1 where the cell has evidence
this step, 0 where it is unobserved:

- F' = (1 − ε) F + ε (S + I) + (1 − u) L   (what left is unknown again: the prior);
- S' = (1 − ε) S + (1 − σ) B + m π_rest D;
- D'_v = (1 − m) [(1 − ε) D_v(c − v) + σ π_v B / (1 − π_rest)] + m π_v D,
  D = (1 − ε) I + σ B
  (m = ``motion_mix``: a moving cell redraws its motion; new occupancy of a cell the sensors
  see is moving, as CMCDOT's free cells turn dynamic, not static; of an unobserved cell it
  is static; so static mass grows only where occupancy persists);
- estimation as below.

So a cell with no evidence relaxes towards P(O = 1) = 1/2 no faster than e^(−t/τ) (the
flips, P − 1/2 ← (1 − 2ε)(P − 1/2) a step, and the moving births of seen free space that
may pass through it, at most ε a step), an object that moves keeps its learnt motion while
unobserved, and a cell seen free clears at the rate of its evidence.

**uniform** (today's kernel, kept as the speed reference): every slot moves with its motion,

- prediction   α(o, v) = Σ_o' P(o | o') P(o', v | a),  P(o | o') = [[1 − ε, ε], [ε, 1 − ε]];
  θ wraps around on a full turn, ρ and φ do not: outside the grid the antecedent is the prior
  P(o') / |V|;
- motion mixing (optional, m = ``motion_mix``) α(o, v) ← (1 − m) α(o, v) + m α(o) / |V|, so a
  cell's motion can change.

Both end with the estimation β(o, v) ∝ α(o, v) P(Z | o, c), normalised over (o, v) per cell.
Observations enter as log-likelihoods, shifted by their per-cell maximum before
exponentiation, so nothing underflows; values are floored at 1e-30 (far above float32
denormals). A cell is *unobserved* at a step when both its log-likelihoods are 0 (no sensor
gave evidence about it: out of view, occluded); it is *seen free* when log P(Z | O = 0) >
log P(Z | O = 1).

Outputs: P(O_c = 1) = Σ_v β(1, v) and the motion distribution Σ_o β(o, v).

Egomotion (rotation only, as in Ferreira et al. 2011) is an index shift of θ and φ with the sub-cell
remainder kept for the next shift. On a full turn of azimuth a θ shift is a relabelling of the
rows: the buffer holds grid row g in row (g + rot) mod n_θ, a pan only changes ``rot``, and
the kernels index the observations and outputs through it (no data moves; reading
:attr:`OccupancyFilter.state` first puts the rows back in grid order). φ shifts (tilts, which
fill with the prior) and θ shifts of a partial turn move the data.

The step's last pass also sums, per cell, P(O = 1) while the new values are in cache
(``marginals=True``, the default; the exploration needs it every step), and with
``fused_entropy=True`` the joint entropy −Σ_{o,v} P ln P as well. The entropy is a large share of
the step (one logarithm per state value; ``benchmarks/bench_bvm.py`` gives it), and the
exploration only needs it around each line of sight's frontier: with ``frontier_threshold``
set (:meth:`impep.bvm.exploration.Explorer.attach`) the last pass finds the frontier and sums
the entropy of only the distance runs its gradient reads (:meth:`frontier_terms`; the whole
entropy instead when that would be most of the map, ``FRONTIER_SWITCH``). Otherwise the
entropy is a pass of its own when :meth:`OccupancyFilter.marginals` asks for it.

Memory: one float32 state buffer (2|V| values per cell: 70 MB at 324,000 cells × 27 motions),
updated in place row by row (each thread keeps the two old rows it still needs); a second
buffer appears for φ shifts and for motion sets with |di| > 1 (double-buffered).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from impep.bvm.grid import Grid

FLOOR = 1e-30
CHUNKS_PER_THREAD = 4
#: the frontier terms sum the entropy of the distance runs their differences read; past this
#: fraction of all runs (frontiers at every distance: a cluttered or noisy map) the whole
#: map's entropy, fused in the last pass, is cheaper (benchmarks/bench_bvm.py compares both on
#: random evidence), so the step sums that instead and tries again RECHECK_STEPS later
FRONTIER_SWITCH = 0.7
RECHECK_STEPS = 10


def motion_set(spec: int | np.ndarray | list = 27) -> np.ndarray:
    """The local motions as a (V, 3) int64 array of (dk, di, dj) cells per step.

    ``27``: {−1, 0, 1}³ (the paper's); ``9``: dk = 0, (di, dj) ∈ {−1, 0, 1}² (angular motion at
    constant distance); ``7``: rest and one cell along each axis; ``1``: rest only (a static
    occupancy filter); or an explicit (V, 3) integer array (distinct rows).
    """
    if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
        r = (-1, 0, 1)
        if spec == 27:
            m = list(itertools.product(r, r, r))
        elif spec == 9:
            m = [(0, a, b) for a in r for b in r]
        elif spec == 7:
            m = [(0, 0, 0), (-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1)]
        elif spec == 1:
            m = [(0, 0, 0)]
        else:
            raise ValueError(f"motions = {spec} must be 1, 7, 9 or 27, or a (V, 3) integer array")
        return np.array(m, dtype=np.int64)
    a = np.asarray(spec)
    if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1 or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"motions must be 1, 7, 9, 27 or a (V, 3) integer array of cell "
                         f"displacements (dk, di, dj); got shape {a.shape} dtype {a.dtype}")
    if len(np.unique(a, axis=0)) != len(a):
        raise ValueError("motions: the (dk, di, dj) rows must be distinct")
    return a.astype(np.int64)


MODELS = ("memory", "uniform")


def motion_prior_array(spec, motions: np.ndarray) -> np.ndarray:
    """The motion prior π over ``motions`` (V, 3) as a (V,) float32 array summing to 1.

    ``spec``: [P(rest), P(moving)], the moving share spread evenly over the V − 1 motions
    other than (0, 0, 0) (with a single motion π = [1]); or one probability per motion.
    Probabilities must be finite, ≥ 0, sum to 1, and P(rest) > 0.
    """
    a = np.asarray(spec, dtype=float).ravel()
    V = len(motions)
    rest = np.flatnonzero((motions == 0).all(axis=1))
    if a.size == 0 or not np.all(np.isfinite(a)) or np.any(a < 0) or abs(a.sum() - 1) > 1e-6:
        raise ValueError(f"motion_prior = {spec!r} must be probabilities "
                         f">= 0 summing to 1: [P(rest), P(moving)] or one per motion ({V})")
    if a.size == 2 and V != 2:
        if V == 1:
            return np.ones(1, np.float32)
        if len(rest) == 0:
            raise ValueError("motion_prior = [P(rest), P(moving)] needs the rest motion "
                             "(0, 0, 0) among the motions")
        if a[0] <= 0:
            raise ValueError(f"motion_prior: P(rest) = {a[0]:g} must be > 0 (a static "
                             f"object must be possible)")
        pi = np.full(V, a[1] / (V - 1))
        pi[rest[0]] = a[0]
        return pi.astype(np.float32)
    if a.size != V:
        raise ValueError(f"motion_prior has {a.size} values; give [P(rest), P(moving)] or one "
                         f"per motion ({V})")
    if len(rest) and a[rest[0]] <= 0:
        raise ValueError("motion_prior: P(rest) must be > 0 (a static object must be "
                         "possible)")
    return (a / a.sum()).astype(np.float32)


def _count_non_finite(*arrays: np.ndarray) -> int:
    """Non-finite values (checked before the in-place step, which must not half-run)."""
    return int(sum(a.size - np.count_nonzero(np.isfinite(a)) for a in arrays))


def _kernels():
    # numba: compiled (or loaded from cache) on first use
    from impep.bvm import filter_kernels as kernels
    return kernels


class OccupancyFilter:
    """Bayesian occupancy filter with local motion on a :class:`Grid`.

    Parameters
    ----------
    grid : Grid
    motions : int or (V, 3) int array
        See :func:`motion_set` (default 27, {−1, 0, 1}³).
    epsilon : float
        Occupancy transition P(o | o') off-diagonal, in ]0, 1[.
    motion_mix : float
        Fraction m of the uniform motion distribution mixed back in at each prediction, [0, 1[.
    prior : float
        Prior occupancy P(O = 1) of a cell with no history, in ]0, 1[.
    marginals : bool
        Sum each cell's P(O = 1) in the step's last pass (see :meth:`occupancy`).
    fused_entropy : bool
        Sum each cell's joint entropy there too (see :meth:`marginals`); otherwise it is a
        separate pass when asked for.
    frontier_threshold : float or None
        When set (and ``fused_entropy`` is not), the last pass also finds the exploration's
        frontier for this P(O = 1) threshold and the entropy gradient there (see
        :meth:`frontier_terms`), summing the entropy only where those differences read it;
        when that was most of the map (``FRONTIER_SWITCH``), the next steps sum the whole
        entropy instead (:attr:`entropy_ready`).

    Attributes
    ----------
    state : (n, n_theta, n_phi, 2, V) float32 view
        The joint P(O, V) per cell (``state[k, i, j, o, v]``; o = 0 free, 1 occupied; v
        indexes :attr:`motions`); it sums to 1 over the last two axes. A view of the
        filter's buffer in its internal layout (see :mod:`impep.bvm.kernels`): read it, copy it
        to keep it.
    """

    def __init__(self, grid: Grid, motions: int | np.ndarray = 27, epsilon: float = 0.01,
                 motion_mix: float = 0.01, prior: float = 0.1, marginals: bool = True,
                 fused_entropy: bool = False, frontier_threshold: float | None = None,
                 model: str = "memory", memory_s: float = 30.0, step_s: float = 0.1,
                 motion_prior: tuple | list | np.ndarray = (0.9, 0.1)) -> None:
        if not isinstance(grid, Grid):
            raise TypeError(f"OccupancyFilter: grid must be an impep.bvm.Grid, got "
                            f"{type(grid).__name__}")
        for name, v, lo_open in (("epsilon", epsilon, True), ("prior", prior, True),
                                 ("motion_mix", motion_mix, False)):
            ok = (0 < v < 1) if lo_open else (0 <= v < 1)
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and ok):
                rng = "]0, 1[" if lo_open else "[0, 1["
                raise ValueError(f"OccupancyFilter: {name} = {v!r} must be in {rng}")
        if model not in MODELS:
            raise ValueError(f"OccupancyFilter: model = {model!r} must be one of "
                             f"{', '.join(MODELS)}")
        for name, v in (("memory_s", memory_s), ("step_s", step_s)):
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v) and v > 0):
                raise ValueError(f"OccupancyFilter: {name} = {v!r} must be a number of "
                                 f"seconds > 0")
        self.grid = grid
        self.motions = motion_set(motions)
        self.model = model
        self.memory_s = float(memory_s)
        self.step_s = float(step_s)
        self.motion_prior = motion_prior_array(motion_prior, self.motions)
        rest = np.flatnonzero((self.motions == 0).all(axis=1))
        if model == "memory" and len(rest) == 0:
            raise ValueError("OccupancyFilter: the memory model needs the rest motion "
                             "(0, 0, 0) among the motions")
        self.rest = int(rest[0]) if len(rest) else -1
        # memory: P(o | o') flips with ε = (1 − e^(−Δt/τ)) / 3: the flips (2ε) and the
        # moving births of seen free space that may pass through an unobserved cell (at most
        # ε: a seen cell's new occupancy all moves) together move it towards 1/2 no faster
        # than e^(−t/τ)
        self.epsilon = (-math.expm1(-self.step_s / self.memory_s) / 3.0
                        if model == "memory" else float(epsilon))
        self.motion_mix = float(motion_mix)
        self.prior = float(prior)
        n, nt, npf = grid.shape
        shape = (nt, len(self.motions), 2, n, npf)
        self._data = np.empty(shape, np.float32)
        self._spare: np.ndarray | None = None        # second buffer: shifts, wide motions
        self._inplace = bool(np.all(np.abs(self.motions[:, 1]) <= 1))
        self._edge: np.ndarray | None = None
        self._rot = 0                   # grid row g is buffer row (g + rot) mod n_theta
        self.fused_marginals = bool(marginals)
        self.fused_entropy = bool(fused_entropy)
        if frontier_threshold is not None and not 0 < frontier_threshold < 1:
            raise ValueError(f"OccupancyFilter: frontier_threshold = {frontier_threshold!r} "
                             f"must be in ]0, 1[ (or None)")
        self.frontier_threshold = frontier_threshold
        self._front = np.empty(grid.shape[1:], np.int32)       # frontier terms, grid order
        self._front_f = np.empty((4,) + grid.shape[1:], np.float32)   # grad, free, scratch×2
        self._fresh_front: float | None = None    # the threshold _front* describe now
        self._whole_entropy_until = 0    # steps before which the frontier sums it all
        self._ent = np.empty(grid.shape, np.float32)
        self._occ = np.empty(grid.shape, np.float32)
        self._fresh_occ = False         # _occ describes the current state
        self._fresh_ent = False         # _ent does
        self._zeros: np.ndarray | None = None
        self._remainder = [0.0, 0.0]
        self.steps = 0
        self.reset()

    @classmethod
    def from_config(cls, cfg, grid: Grid | None = None,
                    step_s: float | None = None) -> "OccupancyFilter":
        """The filter of an :class:`impep.config.BvmConfig` (the rig file's ``[bvm]``) or of a
        whole :class:`impep.config.RigConfig`; ``step_s`` the step period (s; default: the
        rig's ``runtime.rate_hz`` when given a whole rig, else 0.1 s)."""
        if step_s is None:
            rt = getattr(cfg, "runtime", None)
            step_s = 1.0 / rt.rate_hz if rt is not None else 0.1
        cfg = getattr(cfg, "bvm", cfg)
        return cls(grid if grid is not None else Grid.from_config(cfg), motions=cfg.motions,
                   epsilon=cfg.epsilon, motion_mix=cfg.motion_mix, prior=cfg.prior_occupancy,
                   model=cfg.model, memory_s=cfg.memory, step_s=step_s,
                   motion_prior=cfg.motion_prior)

    # ---------------------------------------------------------------------------- state
    @property
    def n_motions(self) -> int:
        return len(self.motions)

    @property
    def buffer(self) -> np.ndarray:
        """The state in its internal layout ``(n_theta, V, 2, n, n_phi)`` (float32, C order;
        see :mod:`impep.bvm.kernels`), its rows put back in grid order first: for other
        kernels to read without a copy (:attr:`rotated_buffer` avoids the reordering)."""
        self._unrotate()
        return self._data

    @property
    def rotated_buffer(self) -> tuple[np.ndarray, int]:
        """(buffer, rot): the internal buffer as it is, grid row g in buffer row
        (g + rot) mod n_theta (for kernels that take ``rot``)."""
        return self._data, self._rot

    @property
    def state(self) -> np.ndarray:
        self._unrotate()
        return self._data.transpose(3, 0, 4, 2, 1)

    @property
    def nbytes(self) -> int:
        """Bytes held by the filter: the state, the second buffer once a shift (or a motion
        set with |di| > 1) needed it, the per-thread edge rows."""
        return sum(a.nbytes for a in (self._data, self._spare, self._edge) if a is not None)

    @property
    def prior_joint(self) -> np.ndarray:
        """P(o, v) of a cell with no history, (2, V) float32: P(o) / |V| in the uniform
        model; in the memory model P(free) and P(O = 1) both at rest (the floor elsewhere):
        the unknown holds no motion, which would otherwise stream through every unobserved
        cell (and out of a remembered object, replaced by the mostly free prior)."""
        V = self.n_motions
        if self.model == "uniform":
            return (np.array([1 - self.prior, self.prior], np.float32)[:, None]
                    * np.full(V, 1.0 / V, np.float32)).astype(np.float32)
        pv = np.full((2, V), FLOOR, np.float32)
        pv[0, self.rest] = 1.0 - self.prior
        pv[1, self.rest] = self.prior
        return pv

    def reset(self) -> None:
        """Every cell back to the prior (:attr:`prior_joint`); the egomotion remainder
        cleared."""
        self._pv = self.prior_joint
        _kernels().fill_prior(self._data, self._pv)
        self._rot = 0
        self._stale()
        self._remainder = [0.0, 0.0]
        self.steps = 0
        self._whole_entropy_until = 0

    def _loglik(self, a, name: str) -> np.ndarray:
        if a is None:
            if self._zeros is None:
                self._zeros = np.zeros(self.grid.shape, np.float32)
            return self._zeros
        a = np.asarray(a)
        if a.shape != self.grid.shape:
            raise ValueError(f"OccupancyFilter.step: {name} has shape {a.shape}; it must be the "
                             f"grid's shape {self.grid.shape} (distance, azimuth, elevation)")
        return np.ascontiguousarray(a, dtype=np.float32)

    def step(self, loglik_occupied=None, loglik_free=None) -> None:
        """One prediction + estimation step.

        Parameters
        ----------
        loglik_occupied, loglik_free : (n, n_theta, n_phi) arrays or None
            log P(Z | O_c = 1) and log P(Z | O_c = 0), summed over the sensors (0 where a sensor
            saw nothing; only their difference per cell matters). None: no observation (a pure
            prediction). Non-finite values are an error.
        """
        l1 = self._loglik(loglik_occupied, "loglik_occupied")
        l0 = self._loglik(loglik_free, "loglik_free")
        bad = _count_non_finite(l1, l0)
        if bad:
            raise ValueError(f"OccupancyFilter.step: {bad} cells have non-finite "
                             f"log-likelihoods (NaN or inf); a sensor model must give finite "
                             f"values (0 for no evidence). The map was not updated.")
        k = _kernels()
        args = (l0, l1, self.motions, self.epsilon, self.motion_mix, self.prior,
                self.grid.wraps_theta, FLOOR, self._rot)
        if self._inplace:
            import numba
            # four chunks of rows per thread, handed out one at a time: a thread the OS
            # preempts (the live loop shares two cores with the cameras and the matcher)
            # leaves its other chunks to the rest instead of holding up the whole step
            chunks = max(1, min(CHUNKS_PER_THREAD * numba.get_num_threads(),
                                self.grid.n_theta))
            if self._edge is None or self._edge.shape[0] != chunks:
                self._edge = np.empty((chunks, 2) + self._data.shape[1:], np.float32)
            with numba.parallel_chunksize(1):
                stats = self._stats_wanted()
                thr = float(self.frontier_threshold) if stats == 3 else 0.5
                _, runs = k.bof_step_inplace(self._data, self._edge, *args, stats, self._ent,
                                             self._occ, thr, self._front, self._front_f[0],
                                             self._front_f[1], self._front_f[2:],
                                             self.model == "memory", self._pv[1],
                                             self.motion_prior, self.rest)
            if stats == 3 and runs > FRONTIER_SWITCH * self.grid.n * self.grid.n_theta:
                self._whole_entropy_until = self.steps + 1 + RECHECK_STEPS
            self._fresh_occ = stats >= 1
            self._fresh_ent = stats == 2
            self._fresh_front = thr if stats == 3 else None
        else:
            spare = self._spare_buffer()
            if self.model == "memory":
                k.bof_step_memory(self._data, spare, *args, self._pv[1], self.motion_prior,
                                  self.rest)
            else:
                k.bof_step(self._data, spare, *args)
            self._data, self._spare = spare, self._data
            self._stale()
        self.steps += 1

    def _stats_wanted(self) -> int:
        """The in-place step's ``stats``: 0 nothing, 1 P(O = 1), 2 and the entropy, 3 and
        the frontier terms."""
        if not self.fused_marginals:
            return 0
        if self.fused_entropy:
            return 2
        if self.frontier_threshold is None:
            return 1
        return 2 if self.steps < self._whole_entropy_until else 3

    def _stale(self) -> None:
        self._fresh_occ = False
        self._fresh_ent = False
        self._fresh_front = None

    @property
    def entropy_ready(self) -> bool:
        """True when :meth:`marginals` has the current state's entropy without a pass (the
        last step summed it)."""
        return self._fresh_ent

    def frontier_terms(self, threshold: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """(frontier, grad, free), each (n_theta, n_phi) in grid order, as the last step found
        them for ``threshold`` (see :func:`impep.bvm.explore_kernels.frontier_utility`), or None
        when it did not (no ``frontier_threshold``, another threshold, or the map changed
        since). The filter's own arrays: the next step overwrites them."""
        if self._fresh_front is None or self._fresh_front != threshold:
            return None
        return self._front, self._front_f[0], self._front_f[1]

    def _spare_buffer(self) -> np.ndarray:
        if self._spare is None:
            self._spare = np.empty_like(self._data)
        return self._spare

    # ---------------------------------------------------------------------------- outputs
    def occupancy(self, copy: bool = True) -> np.ndarray:
        """P(O_c = 1) per cell, float32 (n, n_theta, n_phi): a new array, or with
        ``copy=False`` the filter's own (summed by the last step when it could), which the
        next step overwrites."""
        if not self._fresh_occ:
            _kernels().occupancy(self._data, self._occ, self._rot)
            self._fresh_occ = True
        return self._occ.copy() if copy else self._occ

    def marginals(self) -> tuple[np.ndarray, np.ndarray]:
        """(entropy, occupancy) per cell, float32 (n, n_theta, n_phi): the joint entropy
        H(C) = −Σ_{o,v} P(o, v) ln P(o, v) (nats; 1.3e-5 nats accurate, see
        :mod:`impep.bvm.kernels`) and P(O_c = 1).

        Computed by the last step when it could (``fused_entropy=True``, in-place step) or
        by a pass over the state now. The arrays belong to the filter and are overwritten by
        the next step: copy them to keep them."""
        if not self._fresh_ent:
            from impep.bvm import explore_kernels
            explore_kernels.entropy_and_occupancy(self._data, self._ent, self._occ, self._rot)
            self._fresh_ent = self._fresh_occ = True
        return self._ent, self._occ

    def motion_distribution(self, occupied: bool = False) -> np.ndarray:
        """Per cell the motion distribution, float32 (n, n_theta, n_phi, V): Σ_o P(o, v), or
        P(v | O = 1) with ``occupied=True``. Motion v is ``motions[v]`` (dk, di, dj)."""
        out = np.empty(self.grid.shape + (self.n_motions,), np.float32)
        _kernels().motion_marginal(self._data, out, bool(occupied), self._rot)
        return out

    # ---------------------------------------------------------------------------- egomotion
    @property
    def remainder(self) -> tuple[float, float]:
        """(θ, φ) sub-cell rotation (rad) not yet applied, kept for the next shift."""
        return (self._remainder[0], self._remainder[1])

    def shift(self, dtheta: float, dphi: float = 0.0) -> tuple[int, int]:
        """Move the map's content by (dtheta, dphi) rad: what was at (θ, φ) is now at
        (θ + dtheta, φ + dphi). θ wraps around on a full turn; cells entering from beyond the
        φ (or partial θ) range get the prior. Whole cells are moved now; the sub-cell remainder
        is added to the next shift. Returns the whole cells moved (di, dj).

        For a head rotation use :meth:`rotate_head` (a head turning left by α sees the world
        move right: ``shift(-α)``). Rotation about the gaze axis (roll) is not an index shift
        and is not modelled (Ferreira et al. 2011 restrict egomotion to θ and φ shifts).
        """
        g = self.grid
        for name, v in (("dtheta", dtheta), ("dphi", dphi)):
            if not (isinstance(v, (int, float, np.floating)) and math.isfinite(v)):
                raise ValueError(f"OccupancyFilter.shift: {name} = {v!r} must be a finite angle "
                                 f"in radians")
        cells = []
        for ax, (d, step) in enumerate(((dtheta, g.dtheta), (dphi, g.dphi))):
            total = self._remainder[ax] + float(d)
            c = math.floor(total / step + 0.5)
            self._remainder[ax] = total - c * step
            cells.append(int(c))
        si, sj = cells
        if si or sj:
            self._stale()
        if g.wraps_theta:
            # a pan on a full turn relabels the rows: what was grid row g − si is now row g
            self._rot = (self._rot - si) % g.n_theta
            si = 0
        if si or sj:
            spare = self._spare_buffer()
            _kernels().shift_state(self._data, spare, si, sj, self._pv, g.wraps_theta)
            self._data, self._spare = spare, self._data
        return cells[0], cells[1]

    def _unrotate(self) -> None:
        """Put the buffer's rows back in grid order (rot = 0)."""
        if self._rot:
            spare = self._spare_buffer()
            _kernels().shift_state(self._data, spare, -self._rot, 0, self._pv, True)
            self._data, self._spare = spare, self._data
            self._rot = 0

    def rotate_head(self, dpan: float, dtilt: float = 0.0) -> tuple[int, int]:
        """Egomotion: the head turned by ``dpan`` (rad, positive left) and tilted by ``dtilt``
        (rad, positive up) since the last call; the map moves the other way."""
        return self.shift(-dpan, -dtilt)

    def __repr__(self) -> str:
        return (f"OccupancyFilter({self.grid!r}, motions={self.n_motions}, "
                f"model={self.model!r}, epsilon={self.epsilon:g}, "
                f"motion_mix={self.motion_mix:g}, prior={self.prior:g})")
