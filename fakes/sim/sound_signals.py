"""What the fake's sound sources emit, as pure functions of the absolute sample index.

``noise`` (white Gaussian), ``speech`` (a seeded babble of syllables: voiced harmonic
segments at 90–220 Hz with formant resonances and unvoiced fricative noise, ~4 syllables/s),
``tone``, ``silence``; and a one-off recorded emission (the calibration loudspeaker's
stimulus). Drawn page by page from generators seeded by the source's seed, so a rendered
stream does not depend on how it was read.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from typing import Callable

import numpy as np
from scipy import signal as sps


class SourceSignal:
    """The emitted waveform of one source, in full-scale units at 1 m, as a pure function of
    absolute sample index (page-wise seeded generation, a few pages cached)."""

    PAGE = 11025  # samples per page (0.25 s at 44.1 kHz: one syllable slot of speech)

    def __init__(self, kind: str, samplerate: float, amplitude: float, seed: int,
                 frequency: float = 1000.0,
                 active: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        if kind not in ("noise", "speech", "tone", "silence"):
            raise ValueError(f"signal must be noise, speech, tone or silence, got {kind!r}")
        self.kind = kind
        self.fs = float(samplerate)
        self.amplitude = float(amplitude)
        self.seed = int(seed)
        self.frequency = float(frequency)
        self.active = active
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()

    def segment(self, n0: int, n: int) -> np.ndarray:
        """Samples n0 … n0 + n − 1 (n,), float64."""
        if self.kind == "silence" or n <= 0:
            return np.zeros(max(n, 0))
        if self.kind == "tone":
            t = (n0 + np.arange(n)) / self.fs
            y = self.amplitude * math.sqrt(2.0) * np.sin(2 * np.pi * self.frequency * t)
        else:
            P = self.PAGE
            k0, k1 = n0 // P, (n0 + n - 1) // P
            pages = [self._page(k) for k in range(k0, k1 + 1)]
            y = np.concatenate(pages)[n0 - k0 * P: n0 - k0 * P + n]
        if self.active is not None:
            y = y * self.active((n0 + np.arange(n)) / self.fs)
        return y

    def _page(self, k: int) -> np.ndarray:
        page = self._cache.get(k)
        if page is not None:
            self._cache.move_to_end(k)
            return page
        rng = np.random.default_rng([self.seed, k & 0x7FFFFFFFFFFFFFFF, k < 0])
        if self.kind == "noise":
            page = self.amplitude * rng.standard_normal(self.PAGE)
        else:
            page = self.amplitude * _syllable(rng, self.PAGE, self.fs)
        self._cache[k] = page
        if len(self._cache) > 16:
            self._cache.popitem(last=False)
        return page


def _syllable(rng: np.random.Generator, n: int, fs: float) -> np.ndarray:
    """One syllable slot of speech-like sound (n,), unit rms over its sounding part.

    A voiced nucleus (glottal pulse train as harmonics of f0 with 1/k roll-off and jitter,
    shaped by three formant resonators with vowel-like formants) of 100–200 ms, optionally led
    by a fricative (high-passed noise) of 30–80 ms, in a raised-cosine envelope; the rest of
    the slot is silence (pauses between syllables).
    """
    out = np.zeros(n)
    f0 = rng.uniform(90.0, 220.0)
    n_voiced = int(rng.uniform(0.10, 0.20) * fs)
    n_fric = int(rng.uniform(0.03, 0.08) * fs) if rng.random() < 0.5 else 0
    start = int(rng.uniform(0.0, 0.03) * fs)
    t = np.arange(n_voiced) / fs
    f0_t = f0 * (1.0 + 0.05 * np.sin(2 * np.pi * rng.uniform(2, 6) * t) +
                 0.01 * rng.standard_normal())
    phase = 2 * np.pi * np.cumsum(f0_t) / fs
    src = np.zeros(n_voiced)
    for h in range(1, int(4000.0 / f0) + 1):
        src += np.sin(h * phase + rng.uniform(0, 2 * np.pi)) / h
    voiced = src
    for fmt, bw in ((rng.uniform(300, 800), 80.0), (rng.uniform(900, 2200), 120.0),
                    (rng.uniform(2300, 3200), 180.0)):
        r = math.exp(-math.pi * bw / fs)
        w = 2 * math.pi * fmt / fs
        voiced = voiced + 0.5 * sps.lfilter([1.0 - r], [1.0, -2 * r * math.cos(w), r * r], src)
    voiced *= np.hanning(n_voiced)
    pieces = []
    if n_fric:
        b, a = sps.butter(2, 3000.0 / (fs / 2), btype="high")
        fric = sps.lfilter(b, a, rng.standard_normal(n_fric)) * np.hanning(n_fric)
        pieces.append(fric / (np.sqrt(np.mean(fric ** 2)) + 1e-12) * 0.5)
    v = voiced / (np.sqrt(np.mean(voiced ** 2)) + 1e-12)
    pieces.append(v)
    sound = np.concatenate(pieces)[: n - start]
    out[start:start + len(sound)] = sound
    return out


class _BufferSignal:
    """A recorded emission: samples from absolute index ``n_start``, zero elsewhere."""

    kind = "buffer"

    def __init__(self, data: np.ndarray, n_start: int, amplitude: float) -> None:
        self.data = data * amplitude
        self.n_start = n_start

    def segment(self, n0: int, n: int) -> np.ndarray:
        out = np.zeros(max(n, 0))
        a = max(n0, self.n_start)
        b = min(n0 + n, self.n_start + len(self.data))
        if b > a:
            out[a - n0:b - n0] = self.data[a - self.n_start:b - self.n_start]
        return out
