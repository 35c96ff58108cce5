"""The binaural calibration plan of Pinho, Ferreira, Bessière & Dias, "A Bayesian binaural
system for 3D sound-source localisation" (CogSys 2008).

A broadband noise source stands at a fixed distance straight in front of the pan-tilt base;
the PTU turns the head so that the source lies at each plan position relative to the head
("rotating the sound-source ⇔ rotating the binaural system"), and at each position the
stimulus is played N_m times. Their plan: N_d = 2 distances (≈ 0.32 m and ≈ 3.2 m, one
session each, the source moved by hand in between) × 45 azimuths (0°, 2°, …, 88°) × 6
elevations (−25°, −15°, …, 25°: [−(N_φ−1)Δφ/2 … (N_φ−1)Δφ/2]) × N_m = 20 repetitions
= 10,800 measurements, 1 s of stimulus and 1 s of pause each: 3 h per distance.

Head angles. As in their calibration, azimuth is performed by the pan motor and elevation by
the tilt motor: for a plan position (θ, φ) the head goes to pan = −θ, tilt = −φ (the head
turns away so the source appears at +θ, +φ). With the pan-then-tilt neck this places the source at lateral
angle θ (from the median plane) and polar angle φ (about the interaural axis) in the head's
frame — the interaural-polar coordinates in which binaural cues are naturally organised (a
cone of confusion is a constant lateral angle). For each measurement the journal also stores
the source's true (ρ, θ, φ) in {E} computed from the PTU's reported angles and the head
geometry, so that the BVM's auditory model can place calibration cells exactly.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass
from typing import Iterator

import numpy as np

from impep.geometry import HeadGeometry, cartesian_to_spherical


@dataclass(frozen=True)
class Measurement:
    """One entry of the plan: which session (distance), which cell, which repetition.

    ``index`` is the position in the plan's order (the order the sweep runs in).
    """

    index: int
    distance_index: int
    azimuth_index: int
    elevation_index: int
    repetition: int

    @property
    def cell(self) -> tuple[int, int, int]:
        return self.distance_index, self.azimuth_index, self.elevation_index


@dataclass(frozen=True)
class SweepPlan:
    """Distances (m), azimuths and elevations (rad), repetitions, and the timing (s)."""

    distances: tuple[float, ...]
    azimuths: tuple[float, ...]
    elevations: tuple[float, ...]
    repetitions: int
    stimulus: float = 1.0
    pause: float = 1.0
    settle: float = 0.3
    samplerate: int = 44100
    stimulus_type: str = "noise"    # "noise" or "sweep" (:func:`stimulus`)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg, samplerate: int = 44100) -> "SweepPlan":
        """From :class:`impep.config.BinauralCalibrationConfig`."""
        az = tuple(k * cfg.azimuth_step for k in range(cfg.azimuth_count))
        n_el = cfg.elevation_count
        el = tuple((k - (n_el - 1) / 2.0) * cfg.elevation_step for k in range(n_el))
        return cls(tuple(float(d) for d in cfg.distances), az, el, int(cfg.repetitions),
                   float(cfg.stimulus), float(cfg.pause), float(cfg.settle), int(samplerate),
                   str(cfg.stimulus_type))

    def __post_init__(self) -> None:
        if not self.distances or not self.azimuths or not self.elevations:
            raise ValueError("a plan needs at least one distance, azimuth and elevation")
        if self.repetitions < 2:
            raise ValueError("a plan needs at least 2 repetitions per cell (a deviation is "
                             "fitted)")
        if self.stimulus_type not in STIMULUS_TYPES:
            raise ValueError(f"stimulus_type {self.stimulus_type!r}; allowed: "
                             f"{', '.join(STIMULUS_TYPES)}")

    # ------------------------------------------------------------------ size and order
    @property
    def shape(self) -> tuple[int, int, int, int]:
        """(distances, azimuths, elevations, repetitions)."""
        return (len(self.distances), len(self.azimuths), len(self.elevations),
                self.repetitions)

    @property
    def size(self) -> int:
        d, a, e, r = self.shape
        return d * a * e * r

    def session_size(self) -> int:
        return self.size // len(self.distances)

    def measurements(self, distance_index: int | None = None) -> Iterator[Measurement]:
        """The plan in the order the sweep runs: session by session (distance), elevation by
        elevation, azimuths back and forth (serpentine, so the pan never swings back across
        the whole range), all repetitions of a cell in a row."""
        d_n, a_n, e_n, r_n = self.shape
        per_session = a_n * e_n * r_n
        for d in range(d_n):
            if distance_index is not None and d != distance_index:
                continue
            k = d * per_session
            for e in range(e_n):
                order = range(a_n) if e % 2 == 0 else range(a_n - 1, -1, -1)
                for a in order:
                    for r in range(r_n):
                        yield Measurement(k, d, a, e, r)
                        k += 1

    def head_angles(self, m: Measurement) -> tuple[float, float]:
        """(pan, tilt) in rad that put the source at the cell's (θ, φ): (−θ, −φ)."""
        return -self.azimuths[m.azimuth_index], -self.elevations[m.elevation_index]

    def unreachable(self, limits) -> list[tuple[Measurement, float, float]]:
        """Cells whose head angles lie outside the PTU's ``limits``; one entry per cell."""
        (p0, p1), (t0, t1) = limits
        out, seen = [], set()
        for m in self.measurements():
            if m.cell in seen:
                continue
            seen.add(m.cell)
            pan, tilt = self.head_angles(m)
            if not (p0 - 1e-9 <= pan <= p1 + 1e-9 and t0 - 1e-9 <= tilt <= t1 + 1e-9):
                out.append((m, pan, tilt))
        return out

    # ------------------------------------------------------------------ time
    def seconds_per_measurement(self) -> float:
        """Stimulus and pause: the real-time cost of a measurement, moves and settling apart."""
        return self.stimulus + self.pause

    def estimated_seconds(self, n: int | None = None, move_speed: float = math.radians(50)
                          ) -> float:
        """Real time for ``n`` measurements (default: all), counting settles and moves."""
        n = self.size if n is None else n
        cells = n / self.repetitions
        step = abs(self.azimuths[1] - self.azimuths[0]) if len(self.azimuths) > 1 else 0.0
        return n * self.seconds_per_measurement() + cells * (self.settle + step / move_speed)

    # ------------------------------------------------------------------ identity
    def as_dict(self) -> dict:
        d = asdict(self)
        if d["stimulus_type"] == "noise":
            del d["stimulus_type"]      # a noise sweep's identity (fingerprint) as it always was
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    def fingerprint(self) -> str:
        """A hash of everything that makes two sweeps comparable."""
        text = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def describe(self) -> str:
        d, a, e, r = self.shape
        deg = math.degrees
        return (f"{d} distance(s) {', '.join(f'{x:g} m' for x in self.distances)} x "
                f"{a} azimuths {deg(self.azimuths[0]):g}..{deg(self.azimuths[-1]):g} deg x "
                f"{e} elevations {deg(self.elevations[0]):g}..{deg(self.elevations[-1]):g} deg"
                f" x {r} repetitions = {self.size} measurements"
                + (", exponential sine sweeps" if self.stimulus_type == "sweep" else ""))


def source_in_head(geometry: HeadGeometry, pan: float, tilt: float,
                   source_w: np.ndarray) -> tuple[float, float, float]:
    """The source's (ρ, θ, φ) in {E} with the head at (pan, tilt); source in {PT} (m)."""
    p_e = geometry.pt_from_e(pan, tilt).inverse().apply(np.asarray(source_w, float))
    rho, theta, phi = cartesian_to_spherical(p_e)
    return float(rho), float(theta), float(phi)


def stimulus_level(distance: float, level_at_1m: float = 0.25) -> float:
    """Output rms for a session at ``distance`` (m): scaled down for a near source so that
    the sound level at the head, and so the recording's headroom, stays that of the source at
    1 m (free field, 1/r); never louder than ``level_at_1m``."""
    return level_at_1m * min(1.0, float(distance))


#: the stimuli a plan can play
STIMULUS_TYPES = ("noise", "sweep")

#: the exponential sweep's band (Hz; the top at most 0.95 of Nyquist) and the silence that
#: ends the stimulus so the recording (as long as the stimulus) holds the sweep's last
#: frequencies after the flight time and the response's decay
SWEEP_F1 = 20.0
SWEEP_F2 = 20000.0
SWEEP_TAIL_S = 0.1


def sweep_band(samplerate: float) -> tuple[float, float]:
    """(f1, f2) Hz of the plan's sweep at ``samplerate``."""
    return SWEEP_F1, min(SWEEP_F2, 0.95 * samplerate / 2)


def exponential_sweep(n: int, samplerate: float, f1: float, f2: float, n_sweep: int,
                      amplitude: float = 1.0) -> np.ndarray:
    """Farina's exponential sine sweep (Farina, "Simultaneous measurement of impulse
    response and distortion with a swept-sine technique", AES 108th Convention, 2000):
    x(t) = A sin(2π f1 L (exp(t / L) − 1)), L = T / ln(f2 / f1), over the first ``n_sweep``
    of ``n`` samples (float64 (n,)), the rest silent; 5 ms raised-cosine fade in and a
    fade out over the last 1 % so the loudspeaker does not click."""
    T = n_sweep / samplerate
    L = T / math.log(f2 / f1)
    t = np.arange(n_sweep) / samplerate
    x = np.zeros(n)
    x[:n_sweep] = amplitude * np.sin(2 * np.pi * f1 * L * (np.exp(t / L) - 1.0))
    a = min(n_sweep // 4, int(0.005 * samplerate))
    b = max(1, min(n_sweep // 4, n_sweep // 100))
    if a > 0:
        x[:a] *= 0.5 - 0.5 * np.cos(np.pi * np.arange(a) / a)
    x[n_sweep - b:n_sweep] *= 0.5 + 0.5 * np.cos(np.pi * np.arange(b) / b)
    return x


def sweep_stimulus(plan: SweepPlan, level: float) -> np.ndarray:
    """The plan's sweep stimulus, float64 (n,): the sweep at rms ``level`` (amplitude
    level·√2, the noise's rms) followed by ``SWEEP_TAIL_S`` (at most a quarter) of silence."""
    n = int(round(plan.stimulus * plan.samplerate))
    tail = min(int(round(SWEEP_TAIL_S * plan.samplerate)), n // 4)
    f1, f2 = sweep_band(plan.samplerate)
    return exponential_sweep(n, plan.samplerate, f1, f2, n - tail, level * math.sqrt(2.0))


def stimulus(plan: SweepPlan, m: Measurement, seed: int, level: float | None = None
             ) -> np.ndarray:
    """The stimulus of one measurement, float32 (n,): the plan's sweep
    (:func:`sweep_stimulus`, the same at every measurement), or broadband noise.

    Seeded by the sweep's seed and the measurement's cell and repetition, so a resumed sweep
    plays exactly what an uninterrupted one would have. White Gaussian noise at rms ``level``
    (default :func:`stimulus_level` of the session's distance), with 5 ms raised-cosine ramps
    so the loudspeaker does not click.
    """
    if level is None:
        level = stimulus_level(plan.distances[m.distance_index])
    if plan.stimulus_type == "sweep":
        return sweep_stimulus(plan, level).astype(np.float32)
    n = int(round(plan.stimulus * plan.samplerate))
    rng = np.random.default_rng([seed, m.distance_index, m.azimuth_index, m.elevation_index,
                                 m.repetition])
    x = rng.standard_normal(n) * level
    ramp = min(n // 2, int(0.005 * plan.samplerate))
    if ramp > 0:
        w = 0.5 - 0.5 * np.cos(np.pi * np.arange(ramp) / ramp)
        x[:ramp] *= w
        x[n - ramp:] *= w[::-1]
    return x.astype(np.float32)
