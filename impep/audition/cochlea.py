"""The monaural cochlear unit: a gammatone filterbank, ERB-spaced, stateful across buffers.

As in the binaural system of Pinho, Ferreira, Bessière & Dias ("A Bayesian binaural system
for 3D sound-source localisation", CogSys 2008), each ear's signal is split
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
from typing import Callable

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


@lru_cache(maxsize=32)
def _bank_sos(samplerate: float, centre_freqs: tuple[float, ...]) -> np.ndarray:
    """The sections (M, 4, 6) of a bank, read-only: a pure function of its arguments,
    memoised so that a fresh :class:`Cochlea` per buffer (``binaural_cues``) costs nothing."""
    sos = np.stack([gammatone_sos(cf, samplerate) for cf in centre_freqs])
    sos.flags.writeable = False
    return sos


@lru_cache(maxsize=1)
def _cascade_kernel():
    """The numba-compiled filterbank kernel, compiled (or loaded from cache) on first use so
    that importing this module does not import numba."""
    import numba

    @numba.njit(error_model="numpy", cache=True, fastmath=False, nogil=True)
    def cascade(coef, z, x, ear, out, sub, j0):  # pragma: no cover - compiled
        # coef (S, 5, K): b0 b1 b2 a1 a2 of section s of filter k; z (S, 2, K) state;
        # x (n, E) input; ear (K,) which input column filter k reads; out (K, J, W): sample
        # i goes to out[k, j0 + i // sub, i % sub] (J = 1, sub = W = n: plain (K, n) rows;
        # else cut into instants of ``sub`` frames, each row padded to W by the caller).
        # Transposed direct form II. The inner loop runs across the K independent filters,
        # so the recursion of each one does not stall the pipeline; coefficients and state
        # are copied into small local (S, K) arrays first, which LLVM can prove do not alias
        # the output, so that loop is vectorised (SIMD across channels, ~2.5x the strided
        # version). No fastmath: the same IEEE operations in the same order per filter.
        S, K = coef.shape[0], coef.shape[2]
        n = x.shape[0]
        b0 = np.empty((S, K))
        b1 = np.empty((S, K))
        b2 = np.empty((S, K))
        a1 = np.empty((S, K))
        a2 = np.empty((S, K))
        z0 = np.empty((S, K))
        z1 = np.empty((S, K))
        for s in range(S):
            for k in range(K):
                b0[s, k] = coef[s, 0, k]
                b1[s, k] = coef[s, 1, k]
                b2[s, k] = coef[s, 2, k]
                a1[s, k] = coef[s, 3, k]
                a2[s, k] = coef[s, 4, k]
                z0[s, k] = z[s, 0, k]
                z1[s, k] = z[s, 1, k]
        e = np.empty(K, dtype=np.int64)
        for k in range(K):
            e[k] = ear[k]
        v = np.empty(K)
        j = j0
        o = 0
        for i in range(n):
            if o == sub:
                j += 1
                o = 0
            for k in range(K):
                v[k] = x[i, e[k]]
            for s in range(S):
                for k in range(K):
                    vk = v[k]
                    y = b0[s, k] * vk + z0[s, k]
                    z0[s, k] = b1[s, k] * vk - a1[s, k] * y + z1[s, k]
                    z1[s, k] = b2[s, k] * vk - a2[s, k] * y
                    v[k] = y
            for k in range(K):
                out[k, j, o] = v[k]
            o += 1
        for s in range(S):
            for k in range(K):
                z[s, 0, k] = z0[s, k]
                z[s, 1, k] = z1[s, k]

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
        self.sos = _bank_sos(samplerate, tuple(self.centre_freqs.tolist())).copy()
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
            Channel outputs, channel-major, ascending centre frequency (C-contiguous with
            the numba backend).
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_ears:
            raise ValueError(f"expected a (n, {self.n_ears}) block, got shape {x.shape}")
        if self.backend == "numba":
            n = x.shape[0]
            flat = np.empty((self.n_channels * self.n_ears, 1, n))
            _cascade_kernel()(self._coef, self._z, np.ascontiguousarray(x), self._ear, flat,
                              max(n, 1), 0)
            return flat.reshape(self.n_channels, self.n_ears, n)
        from scipy import signal as sps

        xt = np.ascontiguousarray(x.T)
        out = np.empty((self.n_channels, self.n_ears, x.shape[0]))
        for k in range(self.n_channels):
            out[k], self._zi[k] = sps.sosfilt(self.sos[k], xt, axis=-1, zi=self._zi[k])
        return out

    def process_instants(self, x: np.ndarray, instants: int, sub: int, width: int, *,
                         out: np.ndarray | None = None,
                         done: Callable[[int], None] | None = None) -> np.ndarray:
        """Filter a buffer and cut the outputs into consecutive instants, zero-padded: what
        an FFT of each instant wants, written in place (no copy of the outputs).

        Parameters
        ----------
        x : (n, n_ears) float
            Samples, n ≤ instants · sub.
        instants, sub : int
            J instants of ``sub`` frames (the last one may be short: zeros after the data).
        width : int
            Row length ≥ sub: each instant's frames, then zeros.
        out : (M, n_ears, J, width) float64 or float32, C-contiguous, optional
            Where to write (a fresh float64 array by default). The filters run in float64
            whatever ``out`` is; float32 only rounds what is stored (for float32 FFTs).
        done : callable, optional
            Called with j as soon as instant j is written (the filters then run instant by
            instant, state carried: the same output), so that another thread can start on
            it while the next one is filtered (the numba kernel releases the GIL).

        Returns
        -------
        (M, n_ears, J, width) float64
            ``out[k, e, j, :sub]`` is :meth:`process`'s ``[k, e, j*sub:(j+1)*sub]``.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_ears:
            raise ValueError(f"expected a (n, {self.n_ears}) block, got shape {x.shape}")
        n = x.shape[0]
        if not (sub >= 1 and width >= sub and instants * sub >= n):
            raise ValueError(f"{instants} instants of {sub} frames in rows of {width} cannot "
                             f"hold {n} frames")
        M, E = self.n_channels, self.n_ears
        shape = (M, E, instants, width)
        if out is None:
            out = np.empty(shape)
        elif (out.shape != shape or out.dtype not in (np.float64, np.float32)
              or not out.flags.c_contiguous):
            raise ValueError(f"out must be a C-contiguous float64 or float32 array of shape "
                             f"{shape}")
        flat = out.reshape(M * E, instants, width)
        flat[:, :, sub:] = 0.0
        tail = instants * sub - n
        if tail:
            flat[:, -1, sub - tail:sub] = 0.0
        x = np.ascontiguousarray(x)
        if self.backend == "numba":
            kernel = _cascade_kernel()
            if done is None:
                kernel(self._coef, self._z, x, self._ear, flat, sub, 0)
            else:
                for j in range(instants):
                    kernel(self._coef, self._z, x[j * sub:(j + 1) * sub], self._ear, flat,
                           sub, j)
                    done(j)
        else:
            y = self.process(x).reshape(M * E, n)
            if tail:
                y = np.concatenate([y, np.zeros((M * E, tail))], axis=1)
            flat[:, :, :sub] = y.reshape(M * E, instants, sub)
            if done is not None:
                for j in range(instants):
                    done(j)
        return out

    def frequency_response(self, freqs: np.ndarray) -> np.ndarray:
        """Complex responses (M, F) of the channels at ``freqs`` (F,) Hz."""
        return np.stack([sos_response(s, freqs, self.samplerate) for s in self.sos])
