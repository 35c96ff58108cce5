"""The fake binaural audio: the world's sound sources as the IMPEP head's microphones hear them.

Physics (per source, per microphone):

- **Head**: a rigid sphere of radius ``a`` centred at ``head_centre`` in {E}; the microphones
  sit on its surface where :class:`impep.geometry.HeadGeometry` puts them. They are *not*
  diametrically opposite (by default the centre lies 4 cm in front of and 2 cm below the
  microphones' midpoint, so the two ear vectors are 118° apart and point backwards and up):
  front/back and elevation then change the cues, as on the real head.
- **Head-related transfer function**: the exact series solution for a point source at
  distance r from the centre of a rigid sphere (R. O. Duda & W. L. Martens, "Range dependence
  of the response of a spherical head model", JASA 104(5), 1998, eq. 8 and the recurrences of
  its appendix), normalised to the free-field pressure at the head centre. It makes level
  differences grow for sources closer than about 1 m (the proximity effect).
- **Propagation**: delay r/c and 1/r spherical spreading (c = 343 m/s); the source level is dB
  SPL at 1 m; 0 dBFS rms is ``full_scale_spl`` dB SPL at the microphone.
- **Microphone noise**: white Gaussian, ``noise_spl`` dB SPL per microphone, independent.
- **Reflections** (optional): first-order image sources in every plane of the scene (and an
  optional floor), with pressure reflection coefficient ``reflection_gain``.

Signals (``SoundSource.signal``): ``noise`` (white Gaussian; bursts come from the source's
``active`` intervals), ``speech`` (a seeded babble of syllables: voiced harmonic segments at
90–220 Hz with formant resonances and unvoiced fricative noise, ~4 syllables/s), ``tone`` at
``frequency`` Hz, ``silence``. Every signal is a pure function of absolute sample index, drawn
page by page from generators seeded by the source's seed, so a rendered stream does not depend
on how it was read.

Rendering is in hops of ``hop`` samples aligned to absolute sample indices: per hop the head
pose and source position are taken at the hop's centre, and each ear's FIR (bulk integer delay
plus a ``n_fir``-tap filter holding the fractional delay, 1/r and the sphere's response) is
convolved with the emitted signal; when the filter changes between hops the two outputs are
cross-faded over the hop. Runs of hops with the same geometry are convolved in one go.

Device (:class:`FakeAudio`): 44.1 or 48 kHz, two inputs; frame k is captured at k / fs on the
world clock. Reading is a follower of the clock (``wait_until``); with ``advance_clock=True``
a read on an as-fast-as-possible clock advances time itself, as a controller's blocking read.
The capture ring holds ``buffer_s`` seconds: frames older than that when read are lost, counted
in ``stats.overruns`` / ``stats.dropped`` and logged. Samples beyond ±1 are clipped and
counted in ``stats.extra["clipped"]``. ``playrec`` plays the stimulus on the calibration
loudspeaker at ``speaker_position`` ({W}, settable) and advances the clock by its duration
(``playrec`` is the controller's blocking call); the stimulus is heard on the stream too.
"""

from __future__ import annotations

import logging
import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy import fft as sfft
from scipy import signal as sps

from impep.drivers.base import AudioBlock, AudioDevice, DeviceTimeout
from impep.geometry import HeadGeometry

from .world import SoundSource, World

log = logging.getLogger("impep.fakes.audio")

SPEED_OF_SOUND = 343.0  # m/s, air at 20 °C
P_REF = 20e-6            # Pa, 0 dB SPL
SUPPORTED_RATES = (44100.0, 48000.0)   # the FA-66's rates used by IMPEP (issue 4)


# --------------------------------------------------------------------------------------------
# The rigid sphere (Duda & Martens 1998)


def sphere_response(f: np.ndarray, r: float, theta: float, a: float,
                    c: float = SPEED_OF_SOUND, threshold: float = 1e-8) -> np.ndarray:
    """Pressure on a rigid sphere relative to the free field at its centre.

    Duda & Martens (1998), eq. (8): H(ρ, μ, θ) = −(ρ/μ) e^{−iμρ} Σ_m (2m+1) P_m(cos θ)
    h_m(μρ) / h'_m(μ), evaluated with the recurrences of their appendix (normalised Hankel
    functions, so no overflow), terms added until they fall below ``threshold`` of the sum.

    Parameters
    ----------
    f : (F,) float
        Frequencies (Hz); f = 0 gives the limit (its value at 0.5 Hz, real to 1e-4).
    r : float
        Source distance from the sphere's centre (m), > a.
    theta : float
        Angle of incidence (rad): between the microphone's direction and the source's
        direction, both seen from the centre (0: source straight out from the microphone).
    a : float
        Sphere radius (m).

    Returns
    -------
    (F,) complex
        In numpy's sign convention (a delay d multiplies by e^{−i2πfd}); its phase holds the
        arrival time relative to the centre (ipsilateral early, contralateral late), its
        magnitude the shadowing (≈ +6 dB straight out at high frequency).
    """
    f = np.atleast_1d(np.asarray(f, dtype=float))
    if r <= a:
        raise ValueError(f"source distance {r} m must exceed the sphere radius {a} m")
    # f = 0: the limit, taken at 0.5 Hz (a near source's pressure ratio is not 1 at DC)
    f = np.where(f > 0, f, 0.5)
    out = np.ones(f.shape, dtype=complex)
    pos = f > 0
    x = math.cos(theta)
    mu = 2.0 * np.pi * f[pos] * a / c
    rho = r / a
    zr = 1.0 / (1j * mu * rho)
    za = 1.0 / (1j * mu)
    qr2, qr1 = zr, zr * (1.0 - zr)
    qa2, qa1 = za, za * (1.0 - za)
    p2, p1 = 1.0, x
    total = zr / (za * (za - 1.0))
    total = total + 3.0 * x * zr * (zr - 1.0) / (za * (2.0 * za * za - 2.0 * za + 1.0))
    m = 2
    m_min = float(mu.max()) + 3.0
    while True:
        qr = -(2 * m - 1) * zr * qr1 + qr2
        qa = -(2 * m - 1) * za * qa1 + qa2
        p = ((2 * m - 1) * x * p1 - (m - 1) * p2) / m
        term = (2 * m + 1) * p * qr / ((m + 1) * za * qa - qa1)
        total = total + term
        m += 1
        qr2, qr1, qa2, qa1, p2, p1 = qr1, qr, qa1, qa, p1, p
        if m > m_min and np.all(np.abs(term) <= threshold * np.abs(total)):
            break
        if m > 1000:  # pragma: no cover - the series converges well before
            break
    # D&M's sign convention is e^{+iωt}; conjugate to numpy's (delay ↔ e^{−iωt})
    out[pos] = np.conj(rho * np.exp(-1j * mu) * total / (1j * mu))
    out[np.asarray(f) == 0.5] = np.abs(out[np.asarray(f) == 0.5])
    return out


def woodworth_delay(r: float, theta: float, a: float, c: float = SPEED_OF_SOUND) -> float:
    """Geometric (high-frequency) arrival time at a microphone on a sphere, relative to the
    arrival at the centre without the head (s): the straight path when the source sees the
    microphone, else the tangent path plus the arc around the sphere (Woodworth's model,
    extended to a source at finite distance r)."""
    if theta <= math.acos(min(a / r, 1.0)):
        path = math.sqrt(r * r + a * a - 2.0 * a * r * math.cos(theta))
    else:
        path = math.sqrt(r * r - a * a) + a * (theta - math.acos(a / r))
    return (path - r) / c


@dataclass(frozen=True)
class SphereHead:
    """The spherical head: ``centre`` (3,) m and microphone positions (2, 3) m in {E},
    ``radius`` m. Built by :meth:`from_geometry`."""

    centre: np.ndarray
    mics: np.ndarray
    radius: float

    @staticmethod
    def from_geometry(geometry: HeadGeometry,
                      centre: np.ndarray | None = None) -> "SphereHead":
        """The sphere through both of ``geometry``'s microphones, centred at ``centre`` ({E};
        default: 4 cm in front of and 2 cm below their midpoint)."""
        mics = np.stack([np.asarray(geometry.mic_left, float),
                         np.asarray(geometry.mic_right, float)])
        if centre is None:
            centre = mics.mean(axis=0) + np.array([0.0, -0.02, -0.03])
        centre = np.asarray(centre, float)
        radii = np.linalg.norm(mics - centre, axis=1)
        if abs(radii[0] - radii[1]) > 1e-3:
            raise ValueError(f"the microphones must both lie on the sphere: their distances "
                             f"from the head centre {centre.tolist()} are {radii.tolist()} m; "
                             f"put the centre on their median plane")
        return SphereHead(centre, mics, float(radii.mean()))

    def incidence(self, p_e: np.ndarray) -> tuple[float, np.ndarray]:
        """Distance of a point (3,) in {E} from the centre (m) and its incidence angle at
        each microphone (2,) rad."""
        v = np.asarray(p_e, float) - self.centre
        r = float(np.linalg.norm(v))
        u = (self.mics - self.centre) / self.radius
        cos_t = np.clip(u @ v / max(r, 1e-12), -1.0, 1.0)
        return r, np.arccos(cos_t)


# --------------------------------------------------------------------------------------------
# Source signals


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


# --------------------------------------------------------------------------------------------
# The renderer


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
    # the FIR's real FFTs by transform size, filled on first use (see _convolve_pair)
    spectra: dict = field(default_factory=dict, compare=False, repr=False)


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
        self.static_spans = True
        # the head centre's distance from the pan-tilt origin, the same in every pose
        # ({PT} <- {E} is R (p + tilt_axis_to_eyes)): bounds any source's distance
        self._centre_radius = float(np.linalg.norm(
            self.head.centre + np.asarray(world.head.geometry.tilt_axis_to_eyes, float)))
        self._noise_seed = int(world.rng("audio.mic").integers(2 ** 62))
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
        head = self.world.head
        pose = head.geometry.pt_from_e(*head.joint_angles(t))     # {W} <- {E} at t
        p_e = pose.inverse().apply(p_w)
        r, theta = self.head.incidence(p_e)
        r = max(r, 1.05 * self.head.radius)
        key = (round(r * 1e4), round(float(theta[0]) * 1e5), round(float(theta[1]) * 1e5))
        cached = self._filters.get(key)
        if cached is not None:
            self._filters.move_to_end(key)
            return cached
        r_k = key[0] * 1e-4
        total = r_k / SPEED_OF_SOUND * self.fs
        bulk = int(math.floor(total)) - self.PRE
        frac = total - bulk
        shift = np.exp(-2j * np.pi * self._freqs * frac / self.fs) / r_k
        pair = []
        for e in range(2):
            H = sphere_response(self._freqs, r_k, key[1 + e] * 1e-5, self.head.radius)
            # the Nyquist bin must be real for a real FIR
            G = H * shift
            G[-1] = G[-1].real
            fir = np.fft.irfft(G, self.n_fir) * self._taper
            pair.append(_EarFilter(bulk, fir))
        result = (pair[0], pair[1])
        self._filters[key] = result
        if len(self._filters) > 512:
            self._filters.popitem(last=False)
        return result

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
        prev = self.ear_filters(em.position(tp), tp)
        filt = []
        for s in starts:
            tc = (s + H / 2) / self.fs
            filt.append(self.ear_filters(em.position(tc), tc))
        # runs of hops sharing one filter pair
        i = 0
        while i < len(starts):
            j = i
            while j + 1 < len(starts) and filt[j + 1] is filt[i]:
                j += 1
            a = max(starts[i], n0)
            b = min(starts[j] + H, n0 + n)
            before = prev if i == 0 else filt[i - 1]
            for e in range(2):
                y = self._convolve(em, filt[i][e], a, b - a)
                if before is not filt[i]:
                    # cross-fade the first hop of the run from the previous filter
                    m = min(starts[i] + H, b) - a
                    ramp_pos = (np.arange(a, a + m) - starts[i] + 0.5) / H
                    y_old = self._convolve(em, before[e], a, m)
                    y[:m] = y_old + (y[:m] - y_old) * ramp_pos
                out[a - n0:b - n0, e] += em.gain * y
            i = j + 1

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
        spectra = []
        for f in pair:
            F = f.spectra.get(N)
            if F is None:
                F = f.spectra[N] = sfft.rfft(f.fir, N)
                if len(f.spectra) > 8:
                    f.spectra.pop(next(iter(f.spectra)))
            spectra.append(F)
        S = sfft.rfft(s, N)
        y = sfft.irfft(np.stack(spectra) * S, N, axis=-1)
        return y[:, L - 1:L - 1 + m].T

    def _mic_noise(self, n0: int, n: int) -> np.ndarray:
        P = SourceSignal.PAGE
        sigma = 10.0 ** ((self.noise_spl - self.full_scale_spl) / 20.0)
        k0, k1 = n0 // P, (n0 + n - 1) // P
        pages = [np.random.default_rng([self._noise_seed, k & 0x7FFFFFFFFFFFFFFF, k < 0])
                 .standard_normal((P, 2)) for k in range(k0, k1 + 1)]
        return sigma * np.concatenate(pages)[n0 - k0 * P: n0 - k0 * P + n]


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


# --------------------------------------------------------------------------------------------
# The device


class FakeAudio(AudioDevice):
    """The simulated FA-66 with its two microphones and the calibration loudspeaker.

    Parameters
    ----------
    world : World
    samplerate : {44100, 48000}
    speaker_position : (3,) m in {W}
        Where the calibration loudspeaker stands (default 1 m straight ahead of the PTU
        base); set :attr:`speaker_position` to move it.
    speaker_spl : float
        dB SPL at 1 m for an output of rms 1.
    buffer_s : float
        Capture ring length (s): older unread frames are lost (an overrun).
    advance_clock : bool
        On an as-fast-as-possible clock, a read advances time itself instead of waiting for
        a controller.
    block, channels_in :
        The real driver's options, accepted and checked so a rig file opens either.
    **render_opts :
        Passed to :class:`BinauralRenderer` (``noise_spl``, ``reflections`` …).
    """

    def __init__(self, world: World, *, samplerate: float = 44100.0,
                 speaker_position: np.ndarray | None = None, speaker_spl: float = 94.0,
                 buffer_s: float = 2.0, advance_clock: bool = False, port: str = "fake://",
                 timeout: float = 2.0, block: int = 2048, channels_in: tuple = (0, 1),
                 **render_opts: Any) -> None:
        super().__init__(port=port, clock=world.clock, timeout=timeout)
        # the real driver's options, checked the same way (the fake has no callback blocks)
        if int(block) <= 0:
            raise ValueError(f"block must be a positive number of frames, got {block!r}")
        if len(tuple(channels_in)) != 2:
            raise ValueError(f"channels_in must be two device channels (left, right), "
                             f"got {channels_in!r}")
        self.block = int(block)
        samplerate = float(samplerate)
        if samplerate not in SUPPORTED_RATES:
            raise ValueError(f"sample rate {samplerate:g} Hz is not supported by the FA-66 "
                             f"setup; use 44100 or 48000")
        if not buffer_s > 0:
            raise ValueError(f"buffer_s must be > 0 s, got {buffer_s}")
        self.world = world
        self._fs = samplerate
        self.renderer = BinauralRenderer(world, samplerate, **render_opts)
        self.speaker_position = (np.array([0.0, 0.0, 1.0]) if speaker_position is None
                                 else np.asarray(speaker_position, float))
        self.speaker_spl = float(speaker_spl)
        self.buffer_frames = int(buffer_s * samplerate)
        self.advance_clock = bool(advance_clock)
        self._next = int(math.ceil(self.clock.now() * samplerate - 1e-9))
        self.stats.extra["clipped"] = 0

    @property
    def speaker_position(self) -> np.ndarray:
        """Where the calibration loudspeaker stands: (3,) m in {W} (the PTU base frame)."""
        return self._speaker

    @speaker_position.setter
    def speaker_position(self, p: np.ndarray) -> None:
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"speaker_position must be 3 finite numbers (m, {{W}}), got {p!r}")
        if np.linalg.norm(p - self.world.head.pose("E").t) < 1.05 * self.renderer.head.radius:
            raise ValueError(f"speaker_position {p.tolist()} is inside the head")
        self._speaker = p.copy()

    def _samplerate(self) -> float:
        return self._fs

    def info(self) -> dict[str, Any]:
        return {"port": self.port, "model": "fake FA-66 (spherical head, Duda & Martens 1998)",
                "samplerate": self._fs, "channels": 2,
                "head_radius_m": round(self.renderer.head.radius, 4),
                "sources": [s.name for s in self.world.scene.sources],
                "overruns": self.stats.overruns}

    def available(self) -> int:
        """Frames captured and not yet read (what a read can return without waiting), capped
        by the capture ring."""
        self._check_open()
        n = int(math.floor(self.clock.now() * self._fs + 1e-9)) - self._next
        return max(0, min(n, self.buffer_frames))

    def _finish(self, data: np.ndarray) -> np.ndarray:
        clipped = int(np.count_nonzero(np.abs(data) > 1.0))
        if clipped:
            self.stats.extra["clipped"] += clipped
            log.warning("fake audio: %d samples clipped at full scale", clipped)
        return np.clip(data, -1.0, 1.0).astype(np.float32)

    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock:
        fs = self._fs
        t_end = (self._next + n_frames) / fs
        if self.advance_clock and getattr(self.clock, "fast", False):
            self.clock.advance_to(t_end)
        elif not self.clock.wait_until(t_end, wall_timeout=timeout):
            raise self.error(DeviceTimeout, f"no {n_frames} frames within {timeout:g} s",
                             "on a simulated clock running as fast as possible, a controller "
                             "must advance time (or open with advance_clock=True)")
        oldest = int(math.floor(self.clock.now() * fs)) - self.buffer_frames
        if self._next < oldest:
            lost = oldest - self._next
            self.stats.overruns += 1
            self.stats.dropped += lost
            log.warning("fake audio: capture ring overrun, %d frames (%.3f s) lost", lost,
                        lost / fs)
            self._next = oldest
        n0 = self._next
        data = self._finish(self.renderer.render(n0, n_frames))
        self._next = n0 + n_frames
        self.stats.samples += n_frames
        return AudioBlock(n0 / fs, data, fs)

    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray:
        fs = self._fs
        n0 = int(math.ceil(self.clock.now() * fs - 1e-9))
        mono = signal[:, 0].astype(np.float64)
        self.renderer.add_transient(n0, mono, self.speaker_position, self.speaker_spl)
        rec = self._finish(self.renderer.render(n0, len(mono)))
        self.clock.advance_to((n0 + len(mono)) / fs)
        return rec


def open_fake_audio(url: str = "fake://", *, world: World | None = None,
                    **opts: Any) -> FakeAudio:
    """``open_audio("fake://")``: the fake on ``world`` (a fresh empty world by default).

    ``fake://SCENARIO`` loads that shipped scenario when no world is given.
    """
    if world is None:
        rest = url.split("://", 1)[1] if "://" in url else ""
        world = World.from_scenario(rest) if rest else World()
    return FakeAudio(world, port=url, **opts)
