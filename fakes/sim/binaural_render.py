"""The fake's renderer: the world's sound sources at the IMPEP head's two microphones.

Per source and microphone (see :mod:`.audio` for the whole model): the rigid sphere's
response (:mod:`.sphere_head`, Duda & Martens 1998), delay r/c and 1/r spreading, optional
first-order image sources, white microphone noise.

Rendering is in hops of ``hop`` samples aligned to absolute sample indices: per hop the head
pose and source position are taken at the hop's centre, and each ear's FIR (bulk integer
delay plus a ``n_fir``-tap filter holding the fractional delay, 1/r and the sphere's response)
is convolved with the emitted signal; when the filter changes between hops the two outputs
are cross-faded over the hop. A span's hops are computed together: their geometry vectorised,
their new filters made by one inverse FFT, and every hop's convolutions done as one batch of
FFT convolutions (overlap-save), not hop by hop in Python. When neither the head (no motion segment of either joint over
the span) nor the source moves, the span has one filter pair: one FFT convolution of the
whole span, both ears from one transform of the signal (a 1 s calibration playback: one
filter look-up instead of ~170). Emissions that ended before the span can reach the
microphones are skipped.

The sphere's response is kept on a grid of incidence angle (``SPHERE_STEP`` = 0.1°) and
log-distance (``SPHERE_RSTEP`` = 1 %) and interpolated bilinearly: a turning head needs new
filters at every hop, and the series costs ~0.2 ms each, while the angles and distances a head
sweeps back and forth between its gaze targets repeat. Between two grid angles the response's
phase moves by at most 2πf·aΔθ/c = 0.06 rad at 22 kHz; the interpolated response is within
1e-3 (relative, worst bin, 0.3–4 m: 0.01 dB, 1 mrad) of the exact series
(``tests/fakes/test_audio.py``).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy import fft as sfft
from scipy import signal as sps

from .sound_signals import SourceSignal, _BufferSignal
from .sphere_head import SPEED_OF_SOUND, SphereHead, sphere_response
from .world import SoundSource, World
from impep.geometry import head_rotation

P_REF = 20e-6            # Pa, 0 dB SPL


def _mix64(seed: int, k: int) -> int:
    """SplitMix64's finaliser of (seed, k): a well-spread 64-bit hash (k may be negative)."""
    x = (seed ^ ((k * 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF)) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
    x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
    return x ^ (x >> 31)


@dataclass(frozen=True)
class _Emitter:
    """A point that sounds: where it is at time t ({W}), what it emits (anything with
    ``segment(n0, n)``: a :class:`SourceSignal` or a played stimulus), how loud."""

    position: Callable[[float], np.ndarray]
    signal: Any
    gain: float
    name: str
    static: bool = False  # the position does not depend on t


@dataclass(frozen=True)
class _EarFilter:
    delay: int            # bulk integer delay (samples)
    fir: np.ndarray       # (n_fir,)
    key: tuple = ()       # the geometry it was made for (the renderer's cache key)


def _axis_static(axis: Any, t0: float, t1: float) -> bool:
    """True when the :class:`~fakes.motor.Axis` has no motion segment touching [t0, t1]: its
    position is then one value over the whole interval."""
    segments = axis.segments          # a snapshot: a move replaces the list, never edits it
    return all(s.t1 < t0 or s.t0 > t1 for s in segments)


class BinauralRenderer:
    """Renders the microphones' signals from the world (see the module docstring).

    Parameters
    ----------
    world : World
    samplerate : float
        Hz.
    full_scale_spl : float
        dB SPL at a microphone that gives 0 dBFS rms.
    noise_spl : float
        Self-noise of each microphone (dB SPL, white), None for none.
    reflections : bool
        Add first-order image sources of the scene's planes (and ``floor_y`` if given).
    reflection_gain : float
        Pressure reflection coefficient of every plane, in [0, 1].
    head_centre : (3,) m in {E}, optional
        Centre of the spherical head (default: see :meth:`SphereHead.from_geometry`).
    hop, n_fir : int
        Geometry update interval and FIR length (samples).

    Attributes
    ----------
    static_spans : bool
        Render a span over which the head and a source do not move with one filter pair and
        one FFT convolution of the whole span (default True); False renders every span hop by
        hop (the general path, kept for the benchmark's comparison). Either way the output is
        a pure function of the call (span, poses, sources): a repeated call is bit-identical.
    """

    PRE = 48  # samples of the FIR before the (fractional) direct arrival at the head centre
    SPECTRA_KEPT = 8
    SPHERE_STEP = math.radians(0.1)   # the sphere responses' grid (see the docstring):
    SPHERE_RSTEP = math.log(1.01)     # angle (rad) and log-distance
    SPHERE_KEPT = 16384               # responses kept (2 kB each)

    def __init__(self, world: World, samplerate: float = 44100.0, *,
                 full_scale_spl: float = 110.0, noise_spl: float | None = 25.0,
                 reflections: bool = False, reflection_gain: float = 0.5,
                 floor_y: float | None = None, head_centre: np.ndarray | None = None,
                 hop: int = 256, n_fir: int = 256) -> None:
        self.world = world
        self.fs = float(samplerate)
        self.full_scale_spl = float(full_scale_spl)
        self.noise_spl = noise_spl
        self.reflections = bool(reflections)
        if not (0.0 <= reflection_gain <= 1.0):
            raise ValueError(f"reflection_gain must be in [0, 1], got {reflection_gain}")
        self.reflection_gain = float(reflection_gain)
        self.floor_y = floor_y
        self.head = SphereHead.from_geometry(world.head.geometry, head_centre)
        self.hop = int(hop)
        self.n_fir = int(n_fir)
        self._freqs = np.fft.rfftfreq(self.n_fir, 1.0 / self.fs)
        self._taper = np.ones(self.n_fir)
        tail = self.n_fir // 4
        self._taper[-tail:] = 0.5 * (1 + np.cos(np.linspace(0, np.pi, tail)))
        self._filters: OrderedDict[tuple, tuple[_EarFilter, _EarFilter]] = OrderedDict()
        self._sphere: OrderedDict[tuple[int, int], np.ndarray] = OrderedDict()
        self.static_spans = True
        # the filter pairs' FFTs at a span's transform size (2, N/2 + 1), by (pair, N): a few
        # (a 1 s span's pair is 0.7 MB; one geometry is used for a whole static stretch)
        self._spectra: OrderedDict[tuple, np.ndarray] = OrderedDict()
        # the head centre's distance from the pan-tilt origin, the same in every pose
        # ({PT} <- {E} is R (p + tilt_axis_to_eyes)): bounds any source's distance
        self._centre_radius = float(np.linalg.norm(
            self.head.centre + np.asarray(world.head.geometry.tilt_axis_to_eyes, float)))
        self._noise_seed = int(world.rng("audio.mic").integers(2 ** 62))
        self._mic_bank: np.ndarray | None = None
        self._emitters: list[_Emitter] = []
        self._scene_emitters = [self._emitter_of(s) for s in world.scene.sources]
        self._transient: list[tuple[int, int, _Emitter]] = []   # (n_start, n_end, emitter)

    # -- levels
    def amplitude(self, spl_at_1m: float) -> float:
        """Full-scale rms at 1 m of a source of ``spl_at_1m`` dB SPL."""
        return 10.0 ** ((spl_at_1m - self.full_scale_spl) / 20.0)

    def _emitter_of(self, src: SoundSource) -> _Emitter:
        scene = self.world.scene

        def active(t: np.ndarray, src=src) -> np.ndarray:
            if not src.active:
                return np.ones_like(t)
            m = np.zeros_like(t)
            for a, b in src.active:
                m[(t >= a) & (t < b)] = 1.0
            return m

        sig = SourceSignal(src.signal, self.fs, self.amplitude(src.level_db), src.seed,
                           src.frequency, active if src.active else None)
        static = (not src.attached_to or
                  not np.any(scene._by_name[src.attached_to].velocity))
        return _Emitter(lambda t, src=src: scene.source_position(src, t), sig, 1.0, src.name,
                        static)

    def add_transient(self, n_start: int, samples: np.ndarray, position: np.ndarray,
                      spl_at_1m_rms1: float, name: str = "speaker") -> None:
        """A one-off emission (the calibration loudspeaker): ``samples`` (n,) full-scale
        output starting at absolute sample ``n_start``, from ``position`` ({W}), where an
        output of rms 1 gives ``spl_at_1m_rms1`` dB SPL at 1 m."""
        data = np.asarray(samples, float)
        n_start = int(n_start)
        sig = _BufferSignal(data, n_start, self.amplitude(spl_at_1m_rms1))
        pos = np.asarray(position, float).copy()
        em = _Emitter(lambda t, pos=pos: pos, sig, 1.0, name, static=True)
        self._transient.append((n_start, n_start + len(data), em))

    def _images(self, em: _Emitter) -> list[_Emitter]:
        """First-order image sources of ``em`` in the scene's planes (and the floor)."""
        if not self.reflections:
            return []
        planes = [(o.position, o.normal / np.linalg.norm(o.normal))
                  for o in self.world.scene.objects if o.shape == "plane"]
        if self.floor_y is not None:
            planes.append((np.array([0.0, self.floor_y, 0.0]), np.array([0.0, 1.0, 0.0])))
        out = []
        for k, (p0, nrm) in enumerate(planes):
            def pos(t: float, em=em, p0=p0, nrm=nrm) -> np.ndarray:
                p = em.position(t)
                return p - 2.0 * float((p - p0) @ nrm) * nrm
            # (the planes stand still: an image of a static source is static)
            out.append(_Emitter(pos, em.signal, em.gain * self.reflection_gain,
                                f"{em.name}~{k}", em.static))
        return out

    # -- filters
    def ear_filters(self, p_w: np.ndarray, t: float) -> tuple[_EarFilter, _EarFilter]:
        """The two microphones' filters for a source at ``p_w`` ({W}) at time ``t``."""
        return self.ear_filters_at(np.asarray(p_w, float)[None, :], [t])[0]

    def ear_filters_at(self, p_w: np.ndarray, times) -> list[tuple[_EarFilter, _EarFilter]]:
        """:meth:`ear_filters` for K instants at once: source positions ``p_w`` (K, 3) in
        {W} at ``times`` (K,). The geometry is vectorised and the new filters made with one
        inverse FFT; instants with the same (rounded) geometry share one filter pair object."""
        head = self.world.head
        g = head.geometry
        eyes = np.asarray(g.tilt_axis_to_eyes, float)
        Rs = np.stack([head_rotation(*head.joint_angles(t)) for t in times])   # {PT} <- {E}
        # p_e = R^T (p_w − R·eyes) = R^T p_w − eyes
        p_e = np.einsum("kji,kj->ki", Rs, p_w) - eyes
        v = p_e - self.head.centre
        r = np.maximum(np.linalg.norm(v, axis=1), 1.05 * self.head.radius)
        u = (self.head.mics - self.head.centre) / self.head.radius            # (2, 3)
        cos_t = np.clip((v @ u.T) / np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None],
                        -1.0, 1.0)
        theta = np.arccos(cos_t)                                               # (K, 2)
        keys = [(round(float(rk) * 1e4), round(float(a) * 1e5), round(float(b) * 1e5))
                for rk, (a, b) in zip(r, theta)]
        out: list = [None] * len(keys)
        new: dict[tuple, list[int]] = {}
        for k, key in enumerate(keys):
            cached = self._filters.get(key)
            if cached is not None:
                self._filters.move_to_end(key)
                out[k] = cached
            else:
                new.setdefault(key, []).append(k)
        if new:
            G = np.empty((len(new), 2, len(self._freqs)), complex)
            bulks = []
            for q, key in enumerate(new):
                r_k = key[0] * 1e-4
                total = r_k / SPEED_OF_SOUND * self.fs
                bulk = int(math.floor(total)) - self.PRE
                shift = np.exp(-2j * np.pi * self._freqs * (total - bulk) / self.fs) / r_k
                for e in range(2):
                    G[q, e] = self.sphere_at(r_k, key[1 + e] * 1e-5) * shift
                bulks.append(bulk)
            G[..., -1] = G[..., -1].real        # the Nyquist bin must be real for a real FIR
            firs = np.fft.irfft(G, self.n_fir, axis=-1) * self._taper
            for q, (key, ks) in enumerate(new.items()):
                pair = (_EarFilter(bulks[q], firs[q, 0], key + (0,)),
                        _EarFilter(bulks[q], firs[q, 1], key + (1,)))
                self._filters[key] = pair
                for k in ks:
                    out[k] = pair
            while len(self._filters) > 512:
                self._filters.popitem(last=False)
        return out

    def sphere_at(self, r: float, theta: float) -> np.ndarray:
        """The sphere's response (F,) at the FIR's frequencies for a source at ``r`` m and
        incidence ``theta`` rad: bilinear on the (log r, θ) grid."""
        x = min(max(theta, 0.0), math.pi) / self.SPHERE_STEP
        b = min(int(x), int(math.pi / self.SPHERE_STEP))
        w = x - b
        y = math.log(r) / self.SPHERE_RSTEP
        c = math.floor(y)
        v = y - c
        lo = self._sphere_bin(c, b)
        lo = lo + w * (self._sphere_bin(c, b + 1) - lo)
        hi = self._sphere_bin(c + 1, b)
        hi = hi + w * (self._sphere_bin(c + 1, b + 1) - hi)
        return lo + v * (hi - lo)

    def _sphere_bin(self, c: int, b: int) -> np.ndarray:
        key = (c, b)
        H = self._sphere.get(key)
        if H is None:
            r = max(math.exp(c * self.SPHERE_RSTEP), 1.001 * self.head.radius)
            H = sphere_response(self._freqs, r, min(b * self.SPHERE_STEP, math.pi),
                                self.head.radius)
            self._sphere[key] = H
            if len(self._sphere) > self.SPHERE_KEPT:
                self._sphere.popitem(last=False)
        else:
            self._sphere.move_to_end(key)
        return H

    # -- rendering
    def render(self, n0: int, n: int, noise: bool = True) -> np.ndarray:
        """Microphone signals for absolute samples n0 … n0 + n − 1: (n, 2) float64, full
        scale, unclipped."""
        out = np.zeros((n, 2))
        emitters = list(self._scene_emitters)
        self._transient = [tr for tr in self._transient
                           if tr[1] + 4 * self.fs > n0]   # keep until it has surely arrived
        emitters += [tr[2] for tr in self._transient if tr[0] < n0 + n]
        for em in list(emitters):
            emitters += self._images(em)
        for em in emitters:
            if isinstance(em.signal, SourceSignal) and em.signal.kind == "silence":
                continue
            if not self._may_reach(em, n0, n):
                continue
            self._render_one(em, n0, n, out)
        if noise and self.noise_spl is not None:
            out += self._mic_noise(n0, n)
        return out

    def _may_reach(self, em: _Emitter, n0: int, n: int) -> bool:
        """False when ``em`` is a static one-off emission that cannot be heard in samples
        n0 … n0 + n − 1 whatever the head's pose (it ended before, or starts after): its
        contribution would be exactly zero."""
        if not (em.static and isinstance(em.signal, _BufferSignal)):
            return True
        d = float(np.linalg.norm(em.position(n0 / self.fs)))
        r_min = max(d - self._centre_radius, 1.05 * self.head.radius)
        r_max = max(d + self._centre_radius, 1.05 * self.head.radius)
        k_min = int(math.floor(r_min / SPEED_OF_SOUND * self.fs)) - self.PRE - 2
        k_max = int(math.ceil(r_max / SPEED_OF_SOUND * self.fs)) - self.PRE + 2
        first = n0 - k_max - self.n_fir + 1          # the signal samples the span reads
        last = n0 + n - k_min
        sig = em.signal
        return first < sig.n_start + len(sig.data) and last > sig.n_start

    def _head_static(self, t0: float, t1: float) -> bool:
        head = self.world.head
        return _axis_static(head.pan_axis, t0, t1) and _axis_static(head.tilt_axis, t0, t1)

    def _render_one(self, em: _Emitter, n0: int, n: int, out: np.ndarray) -> None:
        if n <= 0:
            return
        H = self.hop
        h0 = (n0 // H) * H
        starts = range(h0, n0 + n, H)
        tp = (h0 - H + H / 2) / self.fs            # the hop before: where the fade starts
        t_last = (starts[-1] + H / 2) / self.fs
        if self.static_spans and em.static and self._head_static(tp, t_last):
            # one geometry over the span (and the hop before it): every hop would get the
            # same cached filter pair, so no cross-fade; one convolution of the whole span
            pair = self.ear_filters(em.position(tp), tp)
            out += em.gain * self._convolve_pair(em, pair, n0, n)
            return
        times = [tp] + [(s + H / 2) / self.fs for s in starts]
        pairs = self.ear_filters_at(np.stack([em.position(t) for t in times]), times)
        out += em.gain * self._convolve_hops(em, pairs, starts, n0, n)

    def _convolve_hops(self, em: _Emitter, pairs: list, starts: range, n0: int,
                       n: int) -> np.ndarray:
        """Output samples n0 … n0 + n − 1 (n, 2) of the signal through hop k's filter pair
        ``pairs[k + 1]`` (``pairs[0]``: the hop before), each hop whose pair changed
        cross-faded from the previous pair's output over the hop. All hops at once: one
        batch of FFT convolutions (overlap-save, N ≥ hop + n_fir − 1) instead of two direct
        convolutions per hop and ear."""
        H, L = self.hop, self.n_fir
        K = len(starts)
        s0 = np.asarray(starts, np.int64)
        a = np.maximum(s0, n0)
        m = np.minimum(s0 + H, n0 + n) - a
        # the emitted signal the whole span reads, fetched once (a pure function of the
        # sample indices, so slicing it is the same as asking for each hop's part)
        delays = np.array([p[0].delay for p in pairs], np.int64)   # both ears share it
        base = n0 - int(delays.max()) - L + 1
        sig = em.signal.segment(base, n0 + n - int(delays.min()) - base)
        N = sfft.next_fast_len(H + L - 1, real=True)
        # each distinct pair's spectra, once
        index: dict[int, int] = {}          # by identity: a pair holds arrays, not hashable
        firs = []
        for p in pairs:
            if id(p) not in index:
                index[id(p)] = len(firs)
                firs.append((p[0].fir, p[1].fir))
        spectra = sfft.rfft(np.array(firs), N, axis=-1)             # (P, 2, N/2 + 1)
        new_i = np.array([index[id(p)] for p in pairs[1:]])
        old_i = np.array([index[id(p)] for p in pairs[:-1]])
        fade = new_i != old_i
        taps = np.arange(H + L - 1)

        def through(hops: np.ndarray, offset: int) -> np.ndarray:
            # hop k through pairs[k + offset] (1: its own, 0: the one before): segments
            # a − delay − L + 1 … (+ H + L − 2); reading past a short last hop's end only
            # touches outputs beyond it (clipped to the signal)
            lo = a[hops] - delays[hops + offset] - L + 1 - base
            idx = np.minimum(lo[:, None] + taps[None, :], len(sig) - 1)
            S = sfft.rfft(sig[idx], N, axis=-1)                    # (h, N/2 + 1)
            which = (new_i if offset else old_i)[hops]
            y = sfft.irfft(S[:, None, :] * spectra[which], N, axis=-1)
            return y[:, :, L - 1:L - 1 + H]                         # (h, 2, H)

        y = through(np.arange(K), 1)
        if fade.any():
            hops = np.flatnonzero(fade)
            y_old = through(hops, 0)
            pos = (a[hops] - s0[hops])[:, None] + np.arange(H)[None, :] + 0.5
            ramp = (pos / H)[:, None, :]
            y[hops] = y_old + (y[hops] - y_old) * ramp
        valid = np.arange(H)[None, :] < m[:, None]                  # (K, H), hops in order
        return y.transpose(0, 2, 1)[valid]

    def _convolve(self, em: _Emitter, f: _EarFilter, a: int, m: int) -> np.ndarray:
        """Output samples a … a + m − 1 of signal ∗ filter."""
        L = len(f.fir)
        s = em.signal.segment(a - f.delay - L + 1, m + L - 1)
        if m + L > 4096:
            return sps.oaconvolve(s, f.fir, mode="valid")
        return np.convolve(s, f.fir, mode="valid")

    def _convolve_pair(self, em: _Emitter, pair: tuple[_EarFilter, _EarFilter], a: int,
                       m: int) -> np.ndarray:
        """Output samples a … a + m − 1 of signal ∗ each ear's filter, (m, 2): both ears
        share the bulk delay (it depends on the distance only), so one segment of the
        signal, one real FFT of it and one inverse FFT of both products."""
        L = self.n_fir
        if pair[0].delay != pair[1].delay or m + L <= 4096:
            return np.stack([self._convolve(em, f, a, m) for f in pair], axis=1)
        s = em.signal.segment(a - pair[0].delay - L + 1, m + L - 1)
        N = sfft.next_fast_len(m + L - 1, real=True)   # ≥ m + L − 1: no wrap in the valid part
        ckey = (pair[0].key, pair[1].key, N)
        spectra = self._spectra.get(ckey)
        if spectra is None:
            spectra = sfft.rfft(np.stack([pair[0].fir, pair[1].fir]), N, axis=-1)
            self._spectra[ckey] = spectra
            if len(self._spectra) > self.SPECTRA_KEPT:
                self._spectra.popitem(last=False)
        else:
            self._spectra.move_to_end(ckey)
        S = sfft.rfft(s, N)
        y = sfft.irfft(spectra * S, N, axis=-1)
        return y[:, L - 1:L - 1 + m].T

    MIC_BANK = 1 << 20   # frames of the microphones' noise bank (16 MB)

    def _mic_noise(self, n0: int, n: int) -> np.ndarray:
        """The microphones' self-noise for samples n0 … n0 + n − 1, (n, 2): white, one
        column per microphone (independent). A pure function of the sample index: page k
        (``SourceSignal.PAGE`` frames) is a window of a bank of standard normal draws, made
        once, at an offset hashed from (seed, k) — no generator per page (that cost ~2 ms per
        second of audio)."""
        P = SourceSignal.PAGE
        sigma = 10.0 ** ((self.noise_spl - self.full_scale_spl) / 20.0)
        if self._mic_bank is None:
            self._mic_bank = np.random.default_rng([self._noise_seed, 1]).standard_normal(
                (self.MIC_BANK, 2))
        k0, k1 = n0 // P, (n0 + n - 1) // P
        span = self.MIC_BANK - P + 1
        pages = [self._mic_bank[o:o + P] for o in
                 (_mix64(self._noise_seed, k) % span for k in range(k0, k1 + 1))]
        return sigma * np.concatenate(pages)[n0 - k0 * P: n0 - k0 * P + n]
