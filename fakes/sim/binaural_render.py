"""The fake's renderer: the world's sound sources at the IMPEP head's two microphones.

Per source and microphone (see :mod:`.audio` for the whole model): the rigid sphere's
response (:mod:`.sphere_head`, Duda & Martens 1998), delay r/c and 1/r spreading, optional
first-order image sources in the scene's planes, white microphone noise; and, when the
scenario has a room (:mod:`.room`), its reverberation and background:

- the early reflections: every image source of the shoebox up to the mixing time, each
  through the sphere's far-field response for the direction it arrives from in the head,
  delayed and attenuated by its path and walls, summed into one filter pair per geometry
  (source position, joint angles on a 0.25° grid). They follow the head: while it (or the
  source) moves they are updated every ``ROOM_HOP`` samples and cross-faded like the direct
  sound's hops; while neither moves, one FFT convolution of the span.
- the late tail: Gaussian noise with the room's exponential decay and energy density, made
  once per source (a diffuse field looks the same from every direction, so it does not
  depend on the head's pose), through the filter pair that gives it the diffuse field's
  power and interaural coherence on this sphere (both computed from the sphere's own
  response averaged over 2,000 directions); convolved in chunks of ``TAIL_CHUNK`` output
  samples aligned to absolute indices and kept, so a stream read in small blocks transforms
  each stretch once.
- the background (``noise_db``): two independent white streams through the same diffuse
  pair, coloured like a fan's noise (flat to 200 Hz, then −3 dB an octave to 8 kHz).

Why this and not image sources throughout (or pyroomacoustics' simulator): a second of
RT60 needs image order ~120 in a lab-sized room (about a million images), each through the
sphere's directional response and recomputed whenever the head turns; beyond the mixing time
the reflections' directions no longer matter, only their statistics, which the diffuse tail
reproduces exactly, at a cost that does not grow with the RT60 or the head's motion.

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

A scenario's ``head = "FILE.sofa"`` replaces the sphere's direct sound by the file's measured
responses (:class:`impep.calibration.sofa.SofaHead`): per hop, the response of the file's
nearest direction (seen from the microphones' midpoint, as the file's SourcePosition is) among
the file's distance nearest the source's, scaled by r_file / r and shifted by the flight
time's difference (r − r_file) / c (fractional, in the frequency domain). Nearest, not
interpolated: two measured responses hold their direct sound at different delays, and a
weighted sum of them is a comb filter, not the response in between (interpolating properly
means aligning their onsets first); and a file measured on the sweep's grid is probed at its
own directions, where nearest is exact. A head turning across the grid switches response at
the midpoints, cross-faded over the hop like any other change of filter. The room's early
reflections and diffuse field keep the sphere's responses.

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
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from scipy import fft as sfft
from scipy import signal as sps

from .room import Room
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
        self.sofa = getattr(world.scenario, "head", None)
        if self.sofa is not None:
            self._sofa_setup(world)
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
        self.room: Room | None = getattr(world.scenario, "room", None)
        self._room_seed = int(world.rng("audio.room").integers(2 ** 62))
        self._room_bank: np.ndarray | None = None
        self._diffuse: _Diffuse | None = None
        self._images_cache: OrderedDict[tuple, tuple] = OrderedDict()
        self._early: OrderedDict[tuple, tuple[_EarFilter, _EarFilter]] = OrderedDict()
        self._tails: OrderedDict[tuple, _Tail] = OrderedDict()
        self._tail_chunks: OrderedDict[tuple, tuple[Any, np.ndarray]] = OrderedDict()
        self._noise_spectra: dict[int, np.ndarray] = {}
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

    # -- a SOFA head
    def _sofa_setup(self, world: World) -> None:
        from impep.calibration.sofa import SofaError
        from .world import ScenarioError

        try:
            self.sofa.check_samplerate(self.fs)
        except SofaError as exc:
            raise ScenarioError(f"{world.scenario.source_path}: scenario.head: {exc}"
                                ) from None
        g = world.head.geometry
        self._sofa_centre = 0.5 * (np.asarray(g.mic_left, float)
                                   + np.asarray(g.mic_right, float))
        # the responses padded for the fractional shift's ringing; their spectra once
        n = self.sofa.irs.shape[-1] + 64
        self._sofa_len = n
        self._sofa_freqs = np.fft.rfftfreq(n, 1.0 / self.fs)
        self._sofa_spectra = np.fft.rfft(self.sofa.irs, n, axis=-1)          # (M, 2, F)
        radii = np.round(self.sofa.distances, 3)
        self._sofa_groups = [np.flatnonzero(radii == r) for r in np.unique(radii)]
        self._sofa_radii = np.array([float(np.mean(self.sofa.distances[i]))
                                     for i in self._sofa_groups])

    def sofa_entry(self, v_e: np.ndarray) -> np.ndarray:
        """The file's response index (K,) for sources at ``v_e`` (K, 3) m in {E} relative to
        the microphones' midpoint: the nearest direction among the file's distance nearest in
        log-distance."""
        from impep.calibration.hrir import sofa_axes

        v = sofa_axes(v_e)
        r = np.linalg.norm(v, axis=1)
        u = v / np.maximum(r, 1e-12)[:, None]
        group = np.argmin(np.abs(np.log(np.maximum(r, 1e-6))[:, None]
                                 - np.log(self._sofa_radii)[None, :]), axis=1)
        out = np.empty(len(v), np.int64)
        for g in np.unique(group):
            idx = self._sofa_groups[g]
            k = np.flatnonzero(group == g)
            out[k] = idx[np.argmax(u[k] @ self.sofa.directions[idx].T, axis=1)]
        return out

    def _sofa_filters_at(self, p_e: np.ndarray) -> list[tuple[_EarFilter, _EarFilter]]:
        v = p_e - self._sofa_centre
        r = np.maximum(np.linalg.norm(v, axis=1), 1.05 * self.head.radius)
        entry = self.sofa_entry(v)
        out: list = []
        for rk, m in zip(r, entry):
            key = ("sofa", int(m), round(float(rk) * 1e4))
            pair = self._filters.get(key)
            if pair is not None:
                self._filters.move_to_end(key)
                out.append(pair)
                continue
            r_k = key[2] * 1e-4
            r_m = float(self.sofa.distances[m])
            shift = (r_k - r_m) / SPEED_OF_SOUND * self.fs
            bulk = int(math.floor(shift))
            G = self._sofa_spectra[m] * (np.exp(-2j * np.pi * self._sofa_freqs
                                                * (shift - bulk) / self.fs) * (r_m / r_k))
            if self._sofa_len % 2 == 0:
                G[..., -1] = G[..., -1].real
            firs = np.fft.irfft(G, self._sofa_len, axis=-1)
            pair = (_EarFilter(bulk, firs[0], key + (0,)), _EarFilter(bulk, firs[1], key + (1,)))
            self._filters[key] = pair
            out.append(pair)
            while len(self._filters) > 512:
                self._filters.popitem(last=False)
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
        if self.sofa is not None:
            return self._sofa_filters_at(p_e)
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
            room = self.room is not None and "~" not in em.name
            if room and self._may_reach(em, n0, n, tail=True):
                self._render_tail(em, n0, n, out)
            if not self._may_reach(em, n0, n):
                continue
            self._render_one(em, n0, n, out)
            if room:
                self._render_early(em, n0, n, out)
        if noise and self.noise_spl is not None:
            out += self._mic_noise(n0, n)
        if noise and self.room is not None and self.room.noise_spl is not None:
            out += self._room_noise(n0, n)
        return out

    def _may_reach(self, em: _Emitter, n0: int, n: int, tail: bool = False) -> bool:
        """False when ``em`` is a static one-off emission that cannot be heard in samples
        n0 … n0 + n − 1 whatever the head's pose (it ended before, or starts after): its
        contribution would be exactly zero. ``tail``: its room's late tail instead (which
        sounds on for the room's T60 after the emission)."""
        if not (em.static and isinstance(em.signal, _BufferSignal)):
            return True
        d = float(np.linalg.norm(em.position(n0 / self.fs)))
        r_min = max(d - self._centre_radius, 1.05 * self.head.radius)
        r_max = max(d + self._centre_radius, 1.05 * self.head.radius)
        k_min = int(math.floor(r_min / SPEED_OF_SOUND * self.fs)) - self.PRE - 2
        k_max = int(math.ceil(r_max / SPEED_OF_SOUND * self.fs)) - self.PRE + 2
        if self.sofa is not None:     # the file's responses: their own delays and length
            m = 0.05                  # m: the microphones' midpoint is off the sphere's centre
            k_min = int(math.floor((r_min - m - float(self.sofa.distances.max()))
                                   / SPEED_OF_SOUND * self.fs)) - 2
            k_max = (int(math.ceil((r_max + m - float(self.sofa.distances.min()))
                                   / SPEED_OF_SOUND * self.fs)) + 2
                     + max(0, self._sofa_len - self.n_fir))
        if self.room is not None:         # the early reflections, and the tail
            k_max += self._early_length()
            if tail:
                k_max += int(math.ceil((self.room.mixing_time + self.room.rt60) * self.fs))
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
                       n: int, hop: int | None = None) -> np.ndarray:
        """Output samples n0 … n0 + n − 1 (n, 2) of the signal through hop k's filter pair
        ``pairs[k + 1]`` (``pairs[0]``: the hop before), each hop whose pair changed
        cross-faded from the previous pair's output over the hop. All hops at once: one
        batch of FFT convolutions (overlap-save, N ≥ hop + n_fir − 1) instead of two direct
        convolutions per hop and ear. ``hop`` (default ``self.hop``) and the pairs' FIR
        length may differ (the room's early reflections: longer hops, longer filters)."""
        H = self.hop if hop is None else int(hop)
        L = len(pairs[0][0].fir)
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
        L = len(pair[0].fir)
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
        sigma = 10.0 ** ((self.noise_spl - self.full_scale_spl) / 20.0)
        if self._mic_bank is None:
            self._mic_bank = np.random.default_rng([self._noise_seed, 1]).standard_normal(
                (self.MIC_BANK, 2))
        return sigma * _bank_pages(self._mic_bank, self._noise_seed, n0, n)

    # -- the room (see fakes.sim.room): early reflections through the head, late tail, noise
    ROOM_HOP = 2048        # samples between updates of the early reflections while moving
    ROOM_POSE_STEP = math.radians(0.25)
    TAIL_CHUNK = 16384     # samples of the late tail's output computed (and kept) at once
    FAR_STEP = math.radians(1.0)
    FAR_R = 3.0            # m: the reflections' sphere response is taken at this distance

    def _room_diffuse(self) -> "_Diffuse":
        """The sphere's far-field response on a 1° grid of incidence, and the diffuse field's
        filters from it (made once)."""
        if self._diffuse is None:
            self._diffuse = _Diffuse.make(self, self.room)
        return self._diffuse

    def _room_images(self, p_w: np.ndarray, max_path: float) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(np.round(p_w * 1e3).astype(np.int64).tolist())
        hit = self._images_cache.get(key)
        if hit is None:
            pos, gain, _ = self.room.images(p_w, max_path)
            hit = (pos, gain)
            self._images_cache[key] = hit
            while len(self._images_cache) > 256:
                self._images_cache.popitem(last=False)
        else:
            self._images_cache.move_to_end(key)
        return hit

    def _early_length(self) -> int:
        return int(math.ceil(self.room.mixing_time * self.fs)) + self.n_fir + 2 * self.PRE

    def early_filters_at(self, p_w: np.ndarray, times) -> list[tuple[_EarFilter, _EarFilter]]:
        """The room's early reflections at the two microphones for a source at ``p_w``
        (K, 3) {W} at ``times`` (K,): per instant a filter pair (bulk delay, FIR of
        :meth:`_early_length` taps) summing every image source whose path is at most the
        mixing time longer than the direct one, each through the sphere's response for the
        direction it arrives from, delayed r/c, scaled by its walls' β and 1/r."""
        head = self.world.head
        eyes = np.asarray(head.geometry.tilt_axis_to_eyes, float)
        room = self.room
        dif = self._room_diffuse()
        Le = self._early_length()
        u = (self.head.mics - self.head.centre) / self.head.radius            # (2, 3)
        out = []
        for p, t in zip(np.asarray(p_w, float), times):
            # the reflections' directions taken on a 0.25° grid of the joints: between two
            # nodes they move by less than the hop's cross-fade smooths
            q = self.ROOM_POSE_STEP
            pan, tilt = (round(a / q) * q for a in head.joint_angles(t))
            key = (tuple(np.round(p * 1e3).astype(np.int64).tolist()),
                   round(pan / q), round(tilt / q))
            hit = self._early.get(key)
            if hit is not None:
                self._early.move_to_end(key)
                out.append(hit)
                continue
            R = head_rotation(pan, tilt)
            pos, gain = self._room_images(p, float(np.linalg.norm(p))
                                          + SPEED_OF_SOUND * room.mixing_time)
            c_w = R @ (self.head.centre + eyes)                  # the head centre in {W}
            r_dir = max(float(np.linalg.norm(p - c_w)), 1.05 * self.head.radius)
            bulk = int(math.floor(r_dir / SPEED_OF_SOUND * self.fs)) - self.PRE - self.PRE
            fir = np.zeros((2, Le))
            if len(pos):
                v = (pos - c_w) @ R                               # image − centre, in {E}
                r = np.maximum(np.linalg.norm(v, axis=1), 1.05 * self.head.radius)
                cos_t = np.clip((v @ u.T) / r[:, None], -1.0, 1.0)            # (K, 2)
                total = r / SPEED_OF_SOUND * self.fs
                lag = np.floor(total).astype(np.int64) - self.PRE - bulk
                ok = (lag >= 0) & (lag + self.n_fir <= Le)
                if ok.any():
                    H = dif.far_response(np.arccos(cos_t[ok]))                # (k, 2, F)
                    frac = (total[ok] - np.floor(total[ok]) + self.PRE)[:, None]
                    shift = (np.exp(-2j * np.pi * frac * dif.freqs[None, :] / self.fs)
                             * (gain[ok] / r[ok])[:, None])
                    G = H * shift[:, None, :]
                    G[..., -1] = G[..., -1].real
                    taps = np.fft.irfft(G, self.n_fir, axis=-1) * self._taper      # (k, 2, L)
                    idx = (lag[ok][:, None] + np.arange(self.n_fir)[None, :]).ravel()
                    for e in range(2):
                        fir[e] = np.bincount(idx, taps[:, e].ravel(), minlength=Le)
            pair = (_EarFilter(bulk, fir[0], ("early",) + key + (0,)),
                    _EarFilter(bulk, fir[1], ("early",) + key + (1,)))
            self._early[key] = pair
            while len(self._early) > 256:
                self._early.popitem(last=False)
            out.append(pair)
        return out

    def _render_early(self, em: _Emitter, n0: int, n: int, out: np.ndarray) -> None:
        """The early reflections of ``em`` over n0 … n0 + n − 1, added to ``out``: one
        filter pair and one FFT convolution when neither the head nor the source moves, else
        in hops of ``ROOM_HOP`` cross-faded as the direct sound's hops are."""
        if n <= 0:
            return
        H = self.ROOM_HOP
        h0 = (n0 // H) * H
        starts = range(h0, n0 + n, H)
        tp = (h0 - H + H / 2) / self.fs
        t_last = (starts[-1] + H / 2) / self.fs
        if em.static and self._head_static(tp, t_last):
            pair = self.early_filters_at(em.position(tp)[None, :], [tp])[0]
            out += em.gain * self._convolve_pair(em, pair, n0, n)
            return
        times = [tp] + [(s0 + H / 2) / self.fs for s0 in starts]
        pairs = self.early_filters_at(np.stack([em.position(t) for t in times]), times)
        out += em.gain * self._convolve_hops(em, pairs, starts, n0, n, hop=H)

    def _tail_of(self, em: _Emitter, t: float) -> "_Tail":
        """The late tail of ``em`` (made once per emitter name and distance): it does not
        depend on the head's pose (a diffuse field looks the same from every direction)."""
        p = em.position(t)
        # the tail's start follows the source's distance; a moving source's, in 0.5 m steps
        key = (em.name, round(float(np.linalg.norm(p)) * 2.0))
        tail = self._tails.get(key)
        if tail is None:
            seed = [self._room_seed, zlib.crc32(em.name.encode())]     # stable across runs
            tail = _Tail.make(self, self.room, float(np.linalg.norm(p)), seed)
            self._tails[key] = tail
            while len(self._tails) > 16:
                self._tails.popitem(last=False)
        else:
            self._tails.move_to_end(key)
        return tail

    def _render_tail(self, em: _Emitter, n0: int, n: int, out: np.ndarray) -> None:
        """The late tail of ``em`` over n0 … n0 + n − 1, added to ``out``, from chunks of
        ``TAIL_CHUNK`` output samples aligned to absolute indices, each one FFT convolution
        of the emitted signal with the (long, static) tail, kept for the next calls."""
        C = self.TAIL_CHUNK
        tail = self._tail_of(em, n0 / self.fs)
        for k in range(n0 // C, (n0 + n - 1) // C + 1):
            key = (id(em.signal), tail.key, k)
            hit = self._tail_chunks.get(key)
            if hit is None:
                a = k * C - tail.delay - tail.length + 1
                sig = em.signal.segment(a, C + tail.length - 1)
                if not sig.any():
                    y = None
                else:
                    S = sfft.rfft(sig, tail.nfft)
                    y = sfft.irfft(S[None, :] * tail.spectra, tail.nfft, axis=-1)
                    y = np.ascontiguousarray(y[:, tail.length - 1:tail.length - 1 + C].T)
                hit = (em.signal, y)          # the signal kept: its id stays its own
                self._tail_chunks[key] = hit
                while len(self._tail_chunks) > 24:
                    self._tail_chunks.popitem(last=False)
            else:
                self._tail_chunks.move_to_end(key)
            y = hit[1]
            if y is None:
                continue
            a = max(n0, k * C)
            b = min(n0 + n, (k + 1) * C)
            out[a - n0:b - n0] += em.gain * y[a - k * C:b - k * C]

    def _room_noise(self, n0: int, n: int) -> np.ndarray:
        """The room's diffuse background over n0 … n0 + n − 1, (n, 2): two independent white
        streams (a pure function of the sample index) through the diffuse field's filter
        pair, coloured like a fan's noise."""
        dif = self._room_diffuse()
        if self._room_bank is None:
            self._room_bank = np.random.default_rng([self._room_seed, 2]).standard_normal(
                (self.MIC_BANK // 4, 2))
        L = dif.noise_p.shape[0]
        w = _bank_pages(self._room_bank, self._room_seed, n0 - L + 1, n + L - 1)
        N = sfft.next_fast_len(n + 2 * L - 2, real=True)
        W = sfft.rfft(w, N, axis=0)                                       # (F, 2)
        PQ = self._noise_spectra.get(N)
        if PQ is None:
            PQ = sfft.rfft(np.stack([dif.noise_p, dif.noise_q]), N, axis=-1)
            self._noise_spectra = {N: PQ}          # one span length at a time, usually
        Y0 = W[:, 0] * PQ[0] + W[:, 1] * PQ[1]
        Y1 = W[:, 0] * PQ[1] + W[:, 1] * PQ[0]
        y = sfft.irfft(np.stack([Y0, Y1]), N, axis=-1)[:, L - 1:L - 1 + n].T
        sigma = 10.0 ** ((self.room.noise_spl - self.full_scale_spl) / 20.0)
        return sigma * y


def _bank_pages(bank: np.ndarray, seed: int, n0: int, n: int) -> np.ndarray:
    """Samples n0 … n0 + n − 1 (n, 2) of a stream of standard normal pairs: page k
    (``SourceSignal.PAGE`` frames) is a window of ``bank`` at an offset hashed from
    (seed, k), so the stream is a pure function of the sample index."""
    P = SourceSignal.PAGE
    k0, k1 = n0 // P, (n0 + n - 1) // P
    span = len(bank) - P + 1
    pages = [bank[o:o + P] for o in (_mix64(seed, k) % span for k in range(k0, k1 + 1))]
    return np.concatenate(pages)[n0 - k0 * P: n0 - k0 * P + n]


def _fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (n, 3) (the golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    rho = np.sqrt(1.0 - z * z)
    return np.stack([rho * np.cos(phi), rho * np.sin(phi), z], axis=1)


@dataclass(frozen=True)
class _Diffuse:
    """The sphere's far-field response over incidence and what a diffuse field does with it.

    ``far`` (n_θ, F): the response (:func:`sphere_response` at ``FAR_R``) on a 1° grid of
    incidence, for the early reflections. The diffuse field: over N uniform directions, the
    mean power at a microphone D²(f) and the interaural coherence
    γ(f) = Re E[H_L H_R*] / D² (real: the microphones are mirror images in the median
    plane). Two independent white signals w₁, w₂ through P = D cos φ and Q = D sin φ with
    sin 2φ = γ, left = P w₁ + Q w₂, right = Q w₁ + P w₂, have exactly that power and
    coherence (zero-phase filters, centred in ``taps`` samples).
    """

    freqs: np.ndarray
    far: np.ndarray
    step: float
    coherence: np.ndarray
    power: np.ndarray
    tail_p: np.ndarray      # (taps,) FIR of P, for the tail
    tail_q: np.ndarray
    noise_p: np.ndarray     # (taps,) FIR of P coloured by the background's spectrum
    noise_q: np.ndarray

    @classmethod
    def make(cls, r: "BinauralRenderer", room: Room, n_dirs: int = 2000) -> "_Diffuse":
        freqs = r._freqs
        thetas = np.arange(0.0, math.pi + 1e-9, r.FAR_STEP)
        radius = r.head.radius
        far = np.stack([sphere_response(freqs, r.FAR_R, th, radius) for th in thetas])
        dirs = _fibonacci_sphere(n_dirs)
        u = (r.head.mics - r.head.centre) / radius
        th = np.arccos(np.clip(dirs @ u.T, -1.0, 1.0))                  # (N, 2)
        tmp = cls(freqs, far, r.FAR_STEP, np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0),
                  np.zeros(0), np.zeros(0))
        H = tmp.far_response(th)                                         # (N, 2, F)
        p_l = np.mean(np.abs(H[:, 0]) ** 2, axis=0)
        p_r = np.mean(np.abs(H[:, 1]) ** 2, axis=0)
        power = 0.5 * (p_l + p_r)
        gamma = np.clip(np.real(np.mean(H[:, 0] * np.conj(H[:, 1]), axis=0)) / power, -1, 1)
        phi = 0.5 * np.arcsin(gamma)
        D = np.sqrt(power)
        taps = r.n_fir
        win = np.hanning(taps + 1)[:taps]

        def fir(G: np.ndarray) -> np.ndarray:
            return np.roll(np.fft.irfft(G, taps), taps // 2) * win

        tp, tq = fir(D * np.cos(phi)), fir(D * np.sin(phi))
        # a fan's hum: flat up to 200 Hz, then falling 3 dB an octave (pink), to 8 kHz
        f = np.maximum(freqs, 1.0)
        colour = np.where(f < 200.0, 1.0, np.sqrt(200.0 / f)) * (f < 8000.0)
        npf, nqf = fir(colour * D * np.cos(phi)), fir(colour * D * np.sin(phi))
        norm = math.sqrt(float(np.sum(npf ** 2 + nqf ** 2)))     # 1 rms at each microphone
        return cls(freqs, far, r.FAR_STEP, gamma, power, tp, tq, npf / norm, nqf / norm)

    def far_response(self, theta: np.ndarray) -> np.ndarray:
        """The sphere's response (..., F) at incidences ``theta`` (...) rad, linear in θ."""
        x = np.clip(theta, 0.0, math.pi) / self.step
        i = np.minimum(x.astype(np.int64), len(self.far) - 2)
        w = (x - i)[..., None]
        return self.far[i] * (1 - w) + self.far[i + 1] * w



@dataclass(frozen=True)
class _Tail:
    """A source's late tail at the two microphones: ``delay`` samples after the emission it
    starts (the direct path plus the mixing time), ``length`` taps long (the room's T60),
    its spectra (2, nfft/2 + 1) at the tail chunks' transform size."""

    delay: int
    length: int
    nfft: int
    spectra: np.ndarray
    key: tuple
    fir: np.ndarray          # (2, length), for the tests and the benchmark

    @classmethod
    def make(cls, r: "BinauralRenderer", room: Room, distance: float, seed) -> "_Tail":
        dif = r._room_diffuse()
        fs = r.fs
        t_start = distance / SPEED_OF_SOUND + room.mixing_time
        delay = int(round(t_start * fs))
        length = int(math.ceil(room.rt60 * fs))
        t = t_start + np.arange(length) / fs
        env = np.sqrt(room.tail_variance(t, fs))
        ramp = int(0.002 * fs)                # fade in over 2 ms: no click at the mixing time
        env[:ramp] *= 0.5 * (1 - np.cos(np.pi * (np.arange(ramp) + 0.5) / ramp))
        w = np.random.default_rng(seed).standard_normal((2, length + len(dif.tail_p) - 1))
        # white through the diffuse pair, then the decay: the filters are short (6 ms)
        pw = [sps.oaconvolve(w[e], dif.tail_p, mode="valid") for e in range(2)]
        qw = [sps.oaconvolve(w[e], dif.tail_q, mode="valid") for e in range(2)]
        fir = np.stack([pw[0] + qw[1], qw[0] + pw[1]]) * env[None, :]
        nfft = sfft.next_fast_len(r.TAIL_CHUNK + length - 1, real=True)
        spectra = sfft.rfft(fir, nfft, axis=-1)
        return cls(delay, length, nfft, spectra, (delay, length, seed[1]), fir)

