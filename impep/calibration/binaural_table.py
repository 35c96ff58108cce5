"""The binaural cue table: what the binaural calibration writes and the auditory model reads.

Seed 000, "Binaural System Calibration" and "IASM": a broadband source is placed at each
calibration cell (distance d, azimuth θ, elevation φ) of a plan, N_m measurements of the cues
Z = [τ, ΔL(f_1) … ΔL(f_M)] are taken, and normal distributions are fitted per cell for
S = 1 (source at the cell: that cell's measurements) and S = 0 (source elsewhere: the
measurements of every other cell of the plan).

Format (version 1)
------------------
One ``.npz`` file (``numpy.savez``, no pickles). Its ``header`` entry is a 0-d unicode array
holding a small JSON object::

    {"format": "impep-binaural-table", "version": 1,
     "axes": ["s", "distance", "azimuth", "elevation", "channel"],
     "units": {"distances": "m", "azimuths": "rad", "elevations": "rad",
               "centre_freqs": "Hz", "tau": "s", "ild": "dB"},
     "quadrant": true, "meta": {...free-form: rig, date, repetitions, samplerate...}}

and the arrays (D distances, A azimuths, E elevations, M ILD channels; axis 0 of the
statistics is S: index 0 = S = 0 "source elsewhere", index 1 = S = 1 "source at the cell"):

==============  ===================  ====  =============================================
name            shape                unit  meaning
==============  ===================  ====  =============================================
distances       (D,)                 m     calibration distances, increasing
azimuths        (A,)                 rad   θ of the plan, increasing (positive left)
elevations      (E,)                 rad   φ of the plan, increasing (positive up)
centre_freqs    (M,)                 Hz    centre frequency of each ILD channel
tau_mean        (2, D, A, E)         s     mean ITD τ (left minus right)
tau_std         (2, D, A, E)         s     its standard deviation (> 0)
ild_mean        (2, D, A, E, M)      dB    mean ILD ΔL(f_k) per channel
ild_std         (2, D, A, E, M)      dB    its standard deviation (> 0)
counts          (D, A, E)            1     measurements taken at each cell (N_m)
==============  ===================  ====  =============================================

``quadrant`` is true when the plan covers one quadrant only (the seed's 0°–90° azimuths, the
left side, θ ≥ 0); :meth:`BinauralTable.expand_symmetry` then builds the whole sphere's table:

- front-back symmetry (cones of confusion): the cues at θ are those at π − θ;
- left-right antisymmetry: at −θ, τ → −τ and ΔL → −ΔL (standard deviations unchanged).

The expanded azimuths are sorted over ]−π, π]; where two images land on the same azimuth
(θ = 0 and θ = π/2 images of themselves, θ = 0 ↔ π) the directly measured one is kept.
Elevation is not mirrored (no up-down symmetry is assumed). The S = 0 statistics ("source
elsewhere") are then recomputed over the whole circle, pooling the S = 1 moments of every
other expanded cell weighted by its count (the moments of the union of their measurement
sets), since the quadrant's own S = 0 statistics only pooled that quadrant.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

FORMAT = "impep-binaural-table"
VERSION = 1
_ARRAYS = ("distances", "azimuths", "elevations", "centre_freqs", "tau_mean", "tau_std",
           "ild_mean", "ild_std", "counts")


def _pool_others(mean: np.ndarray, std: np.ndarray, counts: np.ndarray):
    """Mean and std of the union of every other cell's measurements, per cell, from the
    cells' means, stds and counts (all of the same shape)."""
    cells = (0, 1, 2)                       # distance, azimuth, elevation
    n = counts.astype(float)
    s1 = n * mean
    s2 = n * (std ** 2 + mean ** 2)
    n0 = n.sum(axis=cells, keepdims=True) - n
    m0 = (s1.sum(axis=cells, keepdims=True) - s1) / n0
    v0 = (s2.sum(axis=cells, keepdims=True) - s2) / n0 - m0 ** 2
    return m0, np.sqrt(np.maximum(v0, 0.0))


class BinauralTableError(ValueError):
    """A cue table that cannot be used; the message says what to fix."""


@dataclass(frozen=True)
class BinauralTable:
    """Normal distributions of the binaural cues per calibration cell (see module docstring
    for the shapes and units)."""

    distances: np.ndarray
    azimuths: np.ndarray
    elevations: np.ndarray
    centre_freqs: np.ndarray
    tau_mean: np.ndarray
    tau_std: np.ndarray
    ild_mean: np.ndarray
    ild_std: np.ndarray
    counts: np.ndarray
    quadrant: bool = True
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in _ARRAYS:
            object.__setattr__(self, name, np.asarray(getattr(self, name),
                                                      np.int64 if name == "counts" else float))
        self.validate()

    # ---------------------------------------------------------------------------- shape
    @property
    def n_channels(self) -> int:
        return len(self.centre_freqs)

    @property
    def plan_shape(self) -> tuple[int, int, int]:
        """(D, A, E)."""
        return (len(self.distances), len(self.azimuths), len(self.elevations))

    def validate(self) -> None:
        """Raise :class:`BinauralTableError` naming the first inconsistent field."""
        for name in ("distances", "azimuths", "elevations", "centre_freqs"):
            a = getattr(self, name)
            if a.ndim != 1 or a.size < 1 or not np.all(np.isfinite(a)):
                raise BinauralTableError(f"binaural table: {name} must be a non-empty 1-D "
                                         f"array of finite numbers, got shape {a.shape}")
            if a.size > 1 and not np.all(np.diff(a) > 0):
                raise BinauralTableError(f"binaural table: {name} must be strictly increasing")
        if np.any(self.distances <= 0):
            raise BinauralTableError("binaural table: distances must be > 0 m")
        if np.any(np.abs(self.azimuths) > math.pi + 1e-9):
            raise BinauralTableError("binaural table: azimuths must be radians in [-pi, pi]")
        if np.any(np.abs(self.elevations) > math.pi / 2 + 1e-9):
            raise BinauralTableError("binaural table: elevations must be radians in "
                                     "[-pi/2, pi/2]")
        d, a, e = self.plan_shape
        m = self.n_channels
        want = {"tau_mean": (2, d, a, e), "tau_std": (2, d, a, e),
                "ild_mean": (2, d, a, e, m), "ild_std": (2, d, a, e, m), "counts": (d, a, e)}
        for name, shape in want.items():
            got = getattr(self, name).shape
            if got != shape:
                raise BinauralTableError(f"binaural table: {name} has shape {got}, expected "
                                         f"{shape} (S, distance, azimuth, elevation[, channel])")
        for name in ("tau_mean", "ild_mean"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise BinauralTableError(f"binaural table: {name} has non-finite values")
        for name in ("tau_std", "ild_std"):
            s = getattr(self, name)
            if not (np.all(np.isfinite(s)) and np.all(s > 0)):
                raise BinauralTableError(f"binaural table: {name} must be finite and > 0 "
                                         f"everywhere (floor it when a cell's cues never varied)")
        if self.quadrant and (np.any(self.azimuths < -1e-9)
                              or np.any(self.azimuths > math.pi / 2 + 1e-9)):
            raise BinauralTableError("binaural table: a quadrant table's azimuths must lie in "
                                     "[0, pi/2] (set quadrant=False for a full-circle table)")

    # ---------------------------------------------------------------------------- build
    @classmethod
    def from_measurements(cls, distances, azimuths, elevations, centre_freqs, tau, ild,
                          quadrant: bool = True, min_std: tuple[float, float] = (1e-6, 0.05),
                          meta: dict | None = None) -> "BinauralTable":
        """Fit the table from raw measurements.

        Parameters
        ----------
        distances, azimuths, elevations : (D,), (A,), (E,) the plan (m, rad, rad)
        centre_freqs : (M,) Hz
        tau : (D, A, E, R) s, R repetitions per cell (NaN: a missing repetition)
        ild : (D, A, E, R, M) dB
        min_std : (s, dB) floors of the standard deviations (a cell whose cues never varied
            would otherwise get σ = 0)

        S = 1 statistics come from the cell's own measurements, S = 0 from all the other cells'
        measurements (seed 000, "measurement sets definitions").
        """
        tau = np.asarray(tau, float)
        ild = np.asarray(ild, float)
        d, a, e = len(distances), len(azimuths), len(elevations)
        if tau.ndim != 4 or tau.shape[:3] != (d, a, e):
            raise BinauralTableError(f"from_measurements: tau has shape {tau.shape}, expected "
                                     f"({d}, {a}, {e}, repetitions)")
        r = tau.shape[3]
        if ild.shape != (d, a, e, r, len(centre_freqs)):
            raise BinauralTableError(f"from_measurements: ild has shape {ild.shape}, expected "
                                     f"({d}, {a}, {e}, {r}, {len(centre_freqs)})")

        def stats(x, axis_r, floor):
            ok = np.isfinite(x)
            n = ok.sum(axis=axis_r)
            s1 = np.where(ok, x, 0).sum(axis=axis_r)
            s2 = np.where(ok, x * x, 0).sum(axis=axis_r)
            if np.any(n < 2):
                raise BinauralTableError("from_measurements: every cell needs at least two "
                                         "finite measurements")
            mean1 = s1 / n
            sd1 = np.sqrt(np.maximum(s2 / n - mean1 ** 2, 0) * n / (n - 1))
            # S = 0: every other cell's measurements
            tot_n = n.sum(axis=(0, 1, 2))
            n0 = tot_n - n
            m0 = (s1.sum(axis=(0, 1, 2)) - s1) / np.maximum(n0, 1)
            v0 = ((s2.sum(axis=(0, 1, 2)) - s2) / np.maximum(n0, 1) - m0 ** 2)
            sd0 = np.sqrt(np.maximum(v0, 0) * n0 / np.maximum(n0 - 1, 1))
            if np.any(n0 < 2):
                raise BinauralTableError("from_measurements: the S = 0 statistics need at "
                                         "least two calibration cells")
            return (np.stack([m0, mean1]), np.maximum(np.stack([sd0, sd1]), floor), n)

        tm, ts, n = stats(tau, 3, min_std[0])
        im, isd, _ = stats(ild, 3, min_std[1])
        return cls(np.asarray(distances, float), np.asarray(azimuths, float),
                   np.asarray(elevations, float), np.asarray(centre_freqs, float), tm, ts, im,
                   isd, n, quadrant=quadrant, meta=dict(meta or {}, repetitions=int(r)))

    # ---------------------------------------------------------------------------- symmetry
    def expand_symmetry(self) -> "BinauralTable":
        """The whole circle of azimuths from a quadrant table (front-back symmetry θ ↔ π − θ,
        left-right antisymmetry θ → −θ with τ → −τ, ΔL → −ΔL). A full-circle table
        (``quadrant`` False) is returned unchanged."""
        if not self.quadrant:
            return self
        images = []   # (azimuth, source index, sign, priority: 0 = measured)
        for idx, th in enumerate(self.azimuths):
            images += [(th, idx, 1.0, 0), (math.pi - th, idx, 1.0, 1), (-th, idx, -1.0, 2),
                       (th - math.pi, idx, -1.0, 3)]
        best: dict[int, tuple[float, int, float, int]] = {}
        for th, idx, sign, prio in images:
            w = math.remainder(th, 2 * math.pi)
            if w <= -math.pi + 1e-12:
                w = math.pi
            key = round(w * 1e9)
            if key not in best or prio < best[key][3]:
                best[key] = (w, idx, sign, prio)
        rows = sorted(best.values())
        az = np.array([r[0] for r in rows])
        src = np.array([r[1] for r in rows])
        sign = np.array([r[2] for r in rows])
        sgn4 = sign[None, None, :, None]
        counts = self.counts[:, src]
        tm1 = self.tau_mean[1][:, src] * sgn4[0]
        ts1 = self.tau_std[1][:, src]
        im1 = self.ild_mean[1][:, src] * sgn4[0][..., None]
        is1 = self.ild_std[1][:, src]
        tm0, ts0 = _pool_others(tm1, ts1, counts)
        im0, is0 = _pool_others(im1, is1, counts[..., None])
        floor_t = float(self.tau_std.min())
        floor_l = float(self.ild_std.min())
        return replace(self, azimuths=az,
                       tau_mean=np.stack([tm0, tm1]),
                       tau_std=np.stack([np.maximum(ts0, floor_t), ts1]),
                       ild_mean=np.stack([im0, im1]),
                       ild_std=np.stack([np.maximum(is0, floor_l), is1]),
                       counts=counts, quadrant=False,
                       meta=dict(self.meta, expanded_from_quadrant=True))

    # ---------------------------------------------------------------------------- files
    def header(self) -> dict:
        return {"format": FORMAT, "version": VERSION,
                "axes": ["s", "distance", "azimuth", "elevation", "channel"],
                "units": {"distances": "m", "azimuths": "rad", "elevations": "rad",
                          "centre_freqs": "Hz", "tau": "s", "ild": "dB"},
                "quadrant": bool(self.quadrant), "meta": self.meta}

    def save(self, path: str | Path) -> Path:
        """Write the table (``.npz``; the suffix is added if missing). Written to a temporary
        file and renamed, so a crash never leaves half a table."""
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_suffix(p.suffix + ".npz")
        tmp = p.with_name(p.name + ".part")
        arrays = {name: getattr(self, name) for name in _ARRAYS}
        with open(tmp, "wb") as fh:
            np.savez(fh, header=np.array(json.dumps(self.header())), **arrays)
        tmp.replace(p)
        return p

    @classmethod
    def load(cls, path: str | Path) -> "BinauralTable":
        """Read a table written by :meth:`save`; :class:`BinauralTableError` if it is not one."""
        import zipfile

        p = Path(path)
        try:
            with open(p, "rb") as fh:
                magic = fh.read(4)
        except FileNotFoundError:
            raise BinauralTableError(f"{p}: no such binaural table (run impep-calibrate "
                                     f"binaural, or set audio.calibration)") from None
        except OSError as exc:
            raise BinauralTableError(f"{p}: cannot read the binaural table "
                                     f"({exc.strerror or exc})") from None
        if magic != b"PK\x03\x04":
            raise BinauralTableError(f"{p}: not a readable binaural table (not an .npz "
                                     f"file; impep-calibrate binaural writes "
                                     f"binaural_table.npz)")
        try:
            with np.load(p, allow_pickle=False) as z:
                if "header" not in z:
                    raise BinauralTableError(f"{p}: not an impep binaural table (no header)")
                head = json.loads(str(z["header"]))
                missing = [n for n in _ARRAYS if n not in z]
                arrays = {n: z[n] for n in _ARRAYS if n in z}
        except FileNotFoundError:
            raise BinauralTableError(f"{p}: no such binaural table (run impep-calibrate "
                                     f"binaural, or set audio.calibration)") from None
        except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
            if isinstance(exc, BinauralTableError):
                raise
            raise BinauralTableError(f"{p}: not a readable .npz binaural table (truncated or "
                                     f"damaged: {type(exc).__name__}); write it again with "
                                     f"impep-calibrate binaural") from None
        if not isinstance(head, dict):
            raise BinauralTableError(f"{p}: not an impep binaural table (bad header)")
        if head.get("format") != FORMAT:
            raise BinauralTableError(f"{p}: format {head.get('format')!r} is not {FORMAT!r}")
        if head.get("version") != VERSION:
            raise BinauralTableError(f"{p}: table version {head.get('version')} is not "
                                     f"supported (this impep reads version {VERSION})")
        if missing:
            raise BinauralTableError(f"{p}: missing arrays {', '.join(missing)}")
        try:
            return cls(**arrays, quadrant=bool(head.get("quadrant", True)),
                       meta=dict(head.get("meta", {})))
        except (BinauralTableError, ValueError, TypeError) as exc:
            raise BinauralTableError(f"{p}: {exc}") from None
