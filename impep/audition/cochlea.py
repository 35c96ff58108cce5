"""The monaural cochlear unit: a gammatone filterbank, ERB-spaced, stateful across buffers.

Seed 002 §3 (Fig. 2) and seed 000 ("Binaural Sensor Description"): each ear's signal is split
into M frequency channels by a model of the cochlea before the binaural unit compares them.

The filters are 4th-order gammatone filters (Patterson et al. 1987) in Slaney's cascade of
four second-order sections obtained by the impulse-invariant transform (M. Slaney, "An
efficient implementation of the Patterson-Holdsworth auditory filter bank", Apple TR 35,
1993). Each channel is normalised to unit gain at its centre frequency. Unlike the single
high-order IIR of :func:`scipy.signal.gammatone` (unstable below about 200 Hz at 44.1 kHz:
its 8th-order polynomial loses the poles in rounding), the cascade keeps every pole pair in its
own section and is stable down to a few Hz.

Bandwidths follow Glasberg & Moore (1990): ERB(f) = 24.7 (4.37 f/1000 + 1) Hz; the filter's
bandwidth parameter is b = 1.019 ERB, which makes the equivalent rectangular bandwidth of
the 4th-order gammatone equal to ERB(f).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Glasberg & Moore (1990), "Derivation of auditory filter shapes from notched-noise data",
# Hearing Research 47: ERB = 24.7 (4.37 F + 1), F in kHz; the ERB-number scale below is its
# integral, E(f) = 21.4 log10(4.37 f / 1000 + 1).
MIN_BW = 24.7


def erb(f: np.ndarray | float) -> np.ndarray:
    """Equivalent rectangular bandwidth (Hz) of the auditory filter at ``f`` (Hz)."""
    return MIN_BW * (4.37 * np.asarray(f, dtype=float) / 1000.0 + 1.0)


def erb_number(f: np.ndarray | float) -> np.ndarray:
    """The ERB-number (Cams) of frequency ``f`` (Hz), Glasberg & Moore (1990)."""
    return 21.4 * np.log10(4.37 * np.asarray(f, dtype=float) / 1000.0 + 1.0)


def erb_space(f_low: float = 100.0, f_high: float = 8000.0, n: int = 16) -> np.ndarray:
    """``n`` centre frequencies (Hz), (n,), equally spaced on the ERB-number scale from
    ``f_low`` to ``f_high`` inclusive, ascending."""
    if not (0 < f_low < f_high):
        raise ValueError(f"need 0 < f_low < f_high, got f_low={f_low}, f_high={f_high}")
    if n < 1:
        raise ValueError(f"need at least one channel, got n={n}")
    if n == 1:
        return np.array([float(np.sqrt(f_low * f_high))])
    e = np.linspace(erb_number(f_low), erb_number(f_high), n)
    return (10.0 ** (e / 21.4) - 1.0) * 1000.0 / 4.37


def gammatone_sos(cf: float, samplerate: float) -> np.ndarray:
    """Second-order sections (4, 6) of a 4th-order gammatone filter centred on ``cf`` Hz,
    unit gain at ``cf`` (Slaney 1993, impulse-invariant cascade; see module docstring)."""
    if not (0 < cf < samplerate / 2):
        raise ValueError(f"centre frequency {cf} Hz must be in ]0, {samplerate / 2}[ Hz "
                         f"(half the sample rate)")
    T = 1.0 / samplerate
    B = 2.0 * np.pi * 1.019 * float(erb(cf))
    w = 2.0 * np.pi * cf * T
    decay = np.exp(-B * T)
    b1 = -2.0 * np.cos(w) * decay
    b2 = decay * decay
    c = np.cos(w) * decay * T
    s = np.sin(w) * decay * T
    r_plus = np.sqrt(3.0 + 2.0 ** 1.5)
    r_minus = np.sqrt(3.0 - 2.0 ** 1.5)
    zeros_a1 = [-(c + r_plus * s), -(c - r_plus * s), -(c + r_minus * s), -(c - r_minus * s)]
    sos = np.array([[T, a1, 0.0, 1.0, b1, b2] for a1 in zeros_a1])
    g = abs(sos_response(sos, np.array([cf]), samplerate)[0]) ** 0.25
    sos[:, :3] /= g
    return sos


def sos_response(sos: np.ndarray, freqs: np.ndarray, samplerate: float) -> np.ndarray:
    """Complex response (F,) of a cascade of second-order sections (S, 6) at ``freqs`` Hz."""
    zi = np.exp(-2j * np.pi * np.asarray(freqs, float) / samplerate)   # z^-1
    h = np.ones(zi.shape, dtype=complex)
    for b0, b1, b2, a0, a1, a2 in sos:
        h *= (b0 + b1 * zi + b2 * zi * zi) / (a0 + a1 * zi + a2 * zi * zi)
    return h


@lru_cache(maxsize=1)
def _cascade_kernel():
    """The numba-compiled filterbank kernel, compiled (or loaded from cache) on first use so
    that importing this module does not import numba."""
    import numba

    @numba.njit(cache=True, fastmath=False, nogil=True)
    def cascade(coef, z, x, ear, out):  # pragma: no cover - compiled
        # coef (S, 5, K): b0 b1 b2 a1 a2 of section s of filter k; z (S, 2, K) state;
        # x (n, E) input; ear (K,) which input column filter k reads; out (n, K).
        # Transposed direct form II. The inner loop runs across the K independent filters,
        # so the recursion of each one does not stall the pipeline (SIMD across channels).
        S, K = coef.shape[0], coef.shape[2]
        n = x.shape[0]
        v = np.empty(K)
        for i in range(n):
            for k in range(K):
                v[k] = x[i, ear[k]]
            for s in range(S):
                for k in range(K):
                    vk = v[k]
                    y = coef[s, 0, k] * vk + z[s, 0, k]
                    z[s, 0, k] = coef[s, 1, k] * vk - coef[s, 3, k] * y + z[s, 1, k]
                    z[s, 1, k] = coef[s, 2, k] * vk - coef[s, 4, k] * y
                    v[k] = y
            for k in range(K):
                out[i, k] = v[k]

    return cascade


class Cochlea:
    """M gammatone channels for ``n_ears`` signals, with state carried across buffers.

    Parameters
    ----------
    samplerate : float
        Hz.
    n_channels, f_low, f_high :
        Channel count and the first and last centre frequency (Hz), ERB-spaced.
    n_ears : int
        Signals filtered together (2 for a binaural pair).
    backend : {"numba", "scipy"}
        The numba kernel (one pass over all channels) or :func:`scipy.signal.sosfilt` per
        channel; both compute the same cascade (the benchmark compares them).

    Calling :meth:`process` on consecutive buffers gives the same output as one call on their
    concatenation. The filters run in float64, as a numba kernel across all
    M × n_ears filters at once (default) or as scipy's ``sosfilt`` per channel.
    """

    def __init__(self, samplerate: float, n_channels: int = 16, f_low: float = 100.0,
                 f_high: float = 8000.0, n_ears: int = 2, backend: str = "numba") -> None:
        samplerate = float(samplerate)
        if not (samplerate > 0 and np.isfinite(samplerate)):
            raise ValueError(f"samplerate must be a positive number of Hz, got {samplerate!r}")
        if f_high >= samplerate / 2:
            raise ValueError(f"f_high = {f_high} Hz must lie below half the sample rate "
                             f"({samplerate / 2} Hz)")
        self.samplerate = samplerate
        self.centre_freqs = erb_space(f_low, f_high, n_channels)
        self.n_ears = int(n_ears)
        if backend not in ("numba", "scipy"):
            raise ValueError(f"backend must be 'numba' or 'scipy', got {backend!r}")
        self.backend = backend
        self.sos = np.stack([gammatone_sos(cf, samplerate) for cf in self.centre_freqs])
        self._zi = np.zeros((len(self.centre_freqs), 4, self.n_ears, 2))
        # the numba kernel's layout: filter k = channel * n_ears + ear
        M, E = len(self.centre_freqs), self.n_ears
        c = self.sos[:, :, [0, 1, 2, 4, 5]]                       # (M, S, 5)
        self._coef = np.ascontiguousarray(np.repeat(c.transpose(1, 2, 0), E, axis=2))
        self._z = np.zeros((4, 2, M * E))
        self._ear = np.tile(np.arange(E), M)

    @property
    def n_channels(self) -> int:
        return len(self.centre_freqs)

    def reset(self) -> None:
        """Forget the filter state (silence before the next buffer)."""
        self._zi[:] = 0.0
        self._z[:] = 0.0

    def process(self, x: np.ndarray) -> np.ndarray:
        """Filter a buffer.

        Parameters
        ----------
        x : (n, n_ears) float
            Samples, one column per ear.

        Returns
        -------
        (M, n_ears, n) float64
            Channel outputs, channel-major, ascending centre frequency.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_ears:
            raise ValueError(f"expected a (n, {self.n_ears}) block, got shape {x.shape}")
        if self.backend == "numba":
            flat = np.empty((x.shape[0], self.n_channels * self.n_ears))
            _cascade_kernel()(self._coef, self._z, np.ascontiguousarray(x), self._ear, flat)
            return flat.T.reshape(self.n_channels, self.n_ears, x.shape[0])
        from scipy import signal as sps

        xt = np.ascontiguousarray(x.T)
        out = np.empty((self.n_channels, self.n_ears, x.shape[0]))
        for k in range(self.n_channels):
            out[k], self._zi[k] = sps.sosfilt(self.sos[k], xt, axis=-1, zi=self._zi[k])
        return out

    def frequency_response(self, freqs: np.ndarray) -> np.ndarray:
        """Complex responses (M, F) of the channels at ``freqs`` (F,) Hz."""
        return np.stack([sos_response(s, freqs, self.samplerate) for s in self.sos])
