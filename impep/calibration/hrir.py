"""Head-related impulse responses from the sweep's recordings, and their cues.

Each measurement of a sweep plan (``stimulus_type = "sweep"``) plays Farina's exponential
sine sweep (:func:`~.binaural_plan.exponential_sweep`) and records both microphones for as
long as it plays; its impulse response is the recording deconvolved by the stimulus: the
inverse filter conj(X) / (|X|² + ε(f)), applied in the frequency domain on a transform twice
the recording's length (a linear, not circular, deconvolution), regularised as Kirkeby et
al. do ("Fast deconvolution of multichannel systems using regularization", IEEE Trans.
Speech and Audio Processing, 1998): a small ε inside the swept band, a large one outside it,
so nothing is divided by the sweep's empty spectrum. The loudspeaker's harmonic distortion
lands at negative times (Farina, AES 108th Convention, 2000), at the end of the transform,
which the response's window (its first ``n_taps`` samples) leaves out. What the band leaves
out, the response's DC and lowest frequencies, is missing from both ears alike: a response
of a few ms cannot hold them anyway, and the ILDs (ratios of the ears) keep them.

Time zero of a response is the stimulus's first sample leaving the output (the audio device's
latency is compensated by ``playrec``): the responses hold the flight time from the
loudspeaker to each microphone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from .binaural_plan import SweepPlan, stimulus, stimulus_level, sweep_band

SPEED_OF_SOUND = 343.0   # m/s, at 20 °C

#: regularisation of the inverse filter, relative to the sweep's peak power: inside the band
#: (the sweep's pink spectrum spans 30 dB over 20 Hz–20 kHz, so this costs < 0.01 dB at the
#: top) and outside it
EPS_IN = 1e-6
EPS_OUT = 1.0
#: the response after the direct sound's flight time over the farthest distance (s): a
#: rigid head's diffraction rings out within about 3 ms (Duda & Martens 1998)
RESPONSE_S = 0.006


def hrir_taps(plan: SweepPlan, margin_m: float = 0.3) -> int:
    """Length of the plan's responses (samples, a multiple of 64): the flight time over the
    farthest distance (plus ``margin_m`` for the head's offset from the pan-tilt axes) and
    ``RESPONSE_S``."""
    t = (max(plan.distances) + margin_m) / SPEED_OF_SOUND + RESPONSE_S
    return int(64 * math.ceil(t * plan.samplerate / 64))


class InverseFilter:
    """The regularised inverse of a stimulus ``x`` (n,) at ``samplerate`` Hz over its band
    ``band`` (f1, f2) Hz: :meth:`apply` deconvolves a recording (n, C) of it."""

    def __init__(self, x: np.ndarray, samplerate: float, band: tuple[float, float]) -> None:
        x = np.asarray(x, float)
        self.n = len(x)
        self.N = sfft.next_fast_len(2 * self.n, real=True)
        X = sfft.rfft(x, self.N)
        f = np.fft.rfftfreq(self.N, 1.0 / samplerate)
        f1, f2 = band
        # inside the band 1, outside 0, octave-wide raised-cosine edges below f1 and above
        # f2 (a steeper edge rings longer than the response's window)
        lo = np.clip(np.log2(np.maximum(f, 1e-9) / f1) + 1, 0, 1)
        hi = np.clip(np.log2(f2 / np.maximum(f, 1e-9)) + 1, 0, 1)
        w = (0.5 - 0.5 * np.cos(np.pi * lo)) * (0.5 - 0.5 * np.cos(np.pi * hi))
        p = np.abs(X) ** 2
        peak = float(p.max()) if p.size else 1.0
        eps = peak * (EPS_IN * w + EPS_OUT * (1 - w))
        self.spectrum = np.conj(X) / (p + eps)

    def apply(self, recording: np.ndarray, n_taps: int) -> np.ndarray:
        """Impulse responses (C, n_taps) of a recording (n, C) of the stimulus."""
        y = np.asarray(recording, float)
        Y = sfft.rfft(y, self.N, axis=0)
        h = sfft.irfft(Y * self.spectrum[:, None], self.N, axis=0)
        return np.ascontiguousarray(h[:n_taps].T)


@dataclass(frozen=True)
class HrirSet:
    """A measured set: one response pair per direction (the mean over its repetitions).

    Attributes
    ----------
    irs : (M, 2, N) float64
        Left, right; time zero at the stimulus's start; scaled by ``gain`` (see
        :func:`hrir_set`).
    positions : (M, 3) float64
        The source in SOFA's spherical convention seen from the interaural centre: azimuth
        (deg, counter-clockwise from the front, [0, 360[), elevation (deg, up), distance (m).
    source_view : (M, 3) float64
        Where the loudspeaker faces (at the pan-tilt axes), SOFA's cartesian axes (x front,
        y left, z up), unit vectors.
    receivers : (2, 3) float64
        The microphones relative to the interaural centre, SOFA's cartesian axes (m).
    cells : (M, 3) int
        (distance, azimuth, elevation) indices of the plan.
    plan_distance : (M,) float64
        The plan's distance (m, loudspeaker to the pan-tilt axes).
    repetitions : (M,) int
        Measurements averaged.
    samplerate : float
        Hz.
    """

    irs: np.ndarray
    positions: np.ndarray
    source_view: np.ndarray
    receivers: np.ndarray
    cells: np.ndarray
    plan_distance: np.ndarray
    repetitions: np.ndarray
    samplerate: float


def sofa_axes(p_e: np.ndarray) -> np.ndarray:
    """Points (..., 3) in {E} (X left, Y up, Z forward) to SOFA's axes (x front, y left, z
    up)."""
    p = np.asarray(p_e, float)
    return np.stack([p[..., 2], p[..., 0], p[..., 1]], axis=-1)


def e_axes(p_sofa: np.ndarray) -> np.ndarray:
    """The inverse of :func:`sofa_axes`."""
    p = np.asarray(p_sofa, float)
    return np.stack([p[..., 1], p[..., 2], p[..., 0]], axis=-1)


def sofa_spherical(p_sofa: np.ndarray) -> np.ndarray:
    """SOFA's spherical coordinates (..., 3): azimuth (deg, counter-clockwise from x, in
    [0, 360[), elevation (deg, from the x-y plane up), distance (m) of cartesian points."""
    p = np.asarray(p_sofa, float)
    r = np.linalg.norm(p, axis=-1)
    az = np.degrees(np.arctan2(p[..., 1], p[..., 0])) % 360.0
    el = np.degrees(np.arcsin(np.clip(p[..., 2] / np.maximum(r, 1e-300), -1.0, 1.0)))
    return np.stack([np.where(az >= 360.0, 0.0, az), el, r], axis=-1)


def sofa_cartesian(sph: np.ndarray) -> np.ndarray:
    """The inverse of :func:`sofa_spherical`: (..., 3) azimuth, elevation (deg), r (m)."""
    s = np.asarray(sph, float)
    az, el, r = np.radians(s[..., 0]), np.radians(s[..., 1]), s[..., 2]
    return np.stack([r * np.cos(el) * np.cos(az), r * np.cos(el) * np.sin(az),
                     r * np.sin(el)], axis=-1)


def interaural_centre(geometry) -> np.ndarray:
    """The microphones' midpoint in {E} (m): the SOFA listener's origin."""
    return 0.5 * (np.asarray(geometry.mic_left, float) + np.asarray(geometry.mic_right, float))


def source_direction(geometry, pan: float, tilt: float, source_pt: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The loudspeaker at ``source_pt`` ({PT}, m) with the head at (pan, tilt) rad, seen from
    the interaural centre: SOFA spherical (3,) (deg, deg, m), and the direction it faces (the
    pan-tilt axes' origin) as a SOFA cartesian unit vector (3,). Exact for the head's
    geometry: {E} ← {PT} through the neck's pan-then-tilt rotation and the eyes' offset."""
    e_from_pt = geometry.pt_from_e(pan, tilt).inverse()
    c = interaural_centre(geometry)
    p = e_from_pt.apply(np.asarray(source_pt, float)) - c
    o = e_from_pt.apply(np.zeros(3)) - c
    view = sofa_axes(o - p)
    return sofa_spherical(sofa_axes(p)), view / np.linalg.norm(view)


def hrir_set(journal, plan: SweepPlan, geometry, source_pt: dict[int, np.ndarray],
             gain: float = 1.0, n_taps: int | None = None) -> HrirSet:
    """Every direction's response from the journal's recordings (kept with ``keep_raw``):
    each measurement deconvolved (:class:`InverseFilter`), the repetitions averaged, divided
    by ``gain`` (the loudspeaker's output to pressure at 1 m where it is known — the fake's;
    1 on a real rig: the responses are then full scale in over full scale out).

    ``source_pt``: the loudspeaker's position ({PT}, m) per distance index. The direction
    comes from the PTU's journaled angles (their mean over the cell's repetitions).
    """
    from .journal import decode_raw

    if plan.stimulus_type != "sweep":
        raise ValueError("the responses need a sweep plan (stimulus_type = \"sweep\")")
    fs = float(plan.samplerate)
    n_taps = hrir_taps(plan) if n_taps is None else int(n_taps)
    inverse: dict[int, InverseFilter] = {}
    sums: dict[tuple, np.ndarray] = {}
    angles: dict[tuple, list] = {}
    missing = 0
    for row in journal.records():
        if row["tau"] is None:
            continue
        if row["raw"] is None:
            missing += 1
            continue
        d = int(row["distance"])
        cell = (d, int(row["azimuth"]), int(row["elevation"]))
        if d not in inverse:
            x = stimulus(plan, _any_measurement(plan, d), 0, stimulus_level(plan.distances[d]))
            inverse[d] = InverseFilter(x, fs, sweep_band(fs))
        h = inverse[d].apply(decode_raw(row["raw"]), n_taps)
        if cell in sums:
            sums[cell] += h
        else:
            sums[cell] = h.copy()
        angles.setdefault(cell, []).append((row["pan"], row["tilt"]))
    if missing or not sums:
        raise ValueError(f"{journal.path}: {missing} measurement(s) journaled without their "
                         f"recording (measured without --sofa or --keep-raw): their responses "
                         f"cannot be computed; run the sweep again into a new --out with "
                         f"--sofa")
    cells = sorted(sums)
    irs = np.stack([sums[c] / len(angles[c]) for c in cells]) / float(gain)
    pos, view = [], []
    for c in cells:
        pan, tilt = np.mean(np.asarray(angles[c], float), axis=0)
        p, v = source_direction(geometry, float(pan), float(tilt), source_pt[c[0]])
        pos.append(p)
        view.append(v)
    centre = interaural_centre(geometry)
    receivers = sofa_axes(np.stack([np.asarray(geometry.mic_left, float) - centre,
                                    np.asarray(geometry.mic_right, float) - centre]))
    return HrirSet(irs, np.array(pos), np.array(view), receivers, np.array(cells, int),
                   np.array([plan.distances[c[0]] for c in cells]),
                   np.array([len(angles[c]) for c in cells]), fs)


def _any_measurement(plan: SweepPlan, d: int):
    return next(iter(plan.measurements(d)))


#: the fade at the end of a response's direct part (s): a half-Hann ramp, short against the
#: direct part and long enough not to ring (its spectrum's main lobe is ~2 kHz wide)
FADE_S = 0.0005
#: a response's direct sound starts at its first sample this close to its peak (amplitude),
#: taken over both ears: the near ear's, which arrives first
ONSET_FRACTION = 0.1


def direct_part(irs: np.ndarray, samplerate: float, keep_s: np.ndarray | float,
                fade_s: float = FADE_S) -> np.ndarray:
    """Responses (M, 2, N) cut to their direct part: each kept unchanged up to ``keep_s``
    (s, per response (M,) or one for all) after its direct sound's onset less ``fade_s``,
    faded out over ``fade_s`` (a half-Hann ramp) and zero after, the same window on both
    ears so their ratio (the ILD) and delay (the ITD) are the head's. This is how an HRIR set
    is measured in an ordinary room: the room's reflections arrive after the head's response
    and the window leaves them out (Algazi, Duda, Thompson & Avendano, "The CIPIC HRTF
    database", IEEE WASPAA 2001). What the window costs is resolution below about
    1 / ``keep_s`` Hz, where a head's ILD is small anyway. ``keep_s`` 0 keeps the whole
    response."""
    h = np.array(irs, float, copy=True)
    M, _, N = h.shape
    keep = np.broadcast_to(np.asarray(keep_s, float), (M,))
    nf = max(1, int(round(fade_s * samplerate)))
    ramp = 0.5 + 0.5 * np.cos(np.pi * np.arange(1, nf + 1) / nf)        # 1 → 0
    for m in range(M):
        if not keep[m] > 0:
            continue
        a = np.abs(h[m]).max(axis=0)
        peak = float(a.max())
        if peak == 0.0:
            continue
        onset = int(np.argmax(a >= ONSET_FRACTION * peak))
        end = min(N, onset + max(nf, int(round(keep[m] * samplerate))))
        w = np.zeros(N)
        w[:end] = 1.0
        lo = end - nf
        w[lo:end] = ramp[:end - lo]
        h[m] *= w
    return h


def hrir_cues(irs: np.ndarray, samplerate: float, seconds: float = 0.5, seed: int = 0,
              level: float = 0.1):
    """ITD (M,) s and ILDs (M, channels) dB of responses (M, 2, N), from the cue extractor
    itself (:func:`impep.audition.binaural_cues`) on seeded white noise at rms ``level``
    through each response pair: the cues a broadband source would give at that direction in
    free field, with no microphone noise and no room beyond what the responses hold."""
    from scipy.signal import oaconvolve

    from impep.audition import binaural_cues

    n = int(round(seconds * samplerate))
    x = np.random.default_rng(seed).standard_normal(n + irs.shape[-1]) * level
    tau, ild = [], []
    for h in np.asarray(irs, float):
        y = np.stack([oaconvolve(x, h[e], mode="valid")[:n] for e in range(2)], axis=1)
        c = binaural_cues(y, samplerate)
        tau.append(float(c.tau))
        ild.append(np.asarray(c.ild, float))
    return np.array(tau), np.array(ild)


def normalised_rms_error(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """‖a − b‖ / ‖b‖ per direction of two response sets (M, 2, N) (both ears together)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    num = np.sqrt(np.sum((a - b) ** 2, axis=(1, 2)))
    return num / np.sqrt(np.sum(b ** 2, axis=(1, 2)))

