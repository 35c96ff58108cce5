"""The binaural unit: interaural time and level differences and coherence, per 50 ms buffer.

The binaural unit of Pinho, Ferreira, Bessière & Dias ("A Bayesian binaural system for 3D
sound-source localisation", CogSys 2008) compares the cochlear channels of the two ears and
yields the measurement vector Z = [τ, ΔL(f_1) … ΔL(f_M)], with the cue selection of Faller &
Merimaa ("Source localization in complex listening situations: selection of binaural cues
based on interaural coherence", JASA 116(5), 2004).

Definitions (per buffer; the buffer is cut into J = 5 *cue instants* of 10 ms):

- ``tau`` τ (s) = t_left − t_right, the arrival time at the left microphone minus the arrival
  time at the right one. τ > 0 when the sound reaches the left microphone *later*, i.e. for a
  source on the right (θ < 0); τ < 0 for a source on the left. One value for all frequencies,
  made to hold in a reverberant room, where the reflections carry more energy than the direct
  sound beyond about a metre and are coherent too (so Faller & Merimaa's coherence selection
  alone keeps reflections as readily as the direct sound):

  1. the buffer is cut into frames of ``frame`` (10 ms) and each time–frequency unit's
     cross-spectrum X_L X_R* is weighted by how much its energy (smoothed over ~a third of an
     octave) *rose* since the frame before, w = ε + (1 − ε) max(0, 1 − E_{j−1}/E_j)^p (ε =
     ``onset_floor``, so a steady noise without onsets is timed from all its frames; speech
     is timed from its onsets): the onsets, where
     the direct sound arrives before its reflections (the precedence effect; J. Braasch,
     "Modelling of binaural hearing", in Communication Acoustics, Springer 2005, and his
     contralateral-inhibition precedence models);
  2. the weighted cross- and auto-spectra are summed over the buffer and, for a stream whose
     head is still, over the buffers before it (decaying with ``integration``; reset when
     the head moves, see :class:`CueStream`): an estimate of the direct path's
     cross-spectrum that sharpens with time;
  3. each bin's 2 × 2 spatial correlation is split into one wave front and a diffuse field
     of the head's diffuse-field coherence Γ(f) (:func:`diffuse_coherence`; near 1 below
     ~300 Hz, where a diffuse field's cross-spectrum is real and would pull τ towards 0):
     the direct-path dominance test of Nadiri & Rafaely ("Localization of multiple speakers
     under high reverberation using a spherical microphone array and the direct-path
     dominance test", IEEE/ACM TASLP 22(10), 2014) — a rank-one test of the correlation
     matrix — made on the matrix whitened by the diffuse field's, as their
     spherical-harmonic domain whitens it. The wave front's cross-spectrum (the diffuse
     part subtracted) is phase-normalised and weighted by its dominance, 1 for a pure wave
     front, 0 for diffuse reverberation or independent noise;
  4. τ is the peak of that generalised cross-correlation within ±``max_itd``, refined below
     one sample by Newton steps on R(τ) = Σ_f |P(f)| cos(∠P(f) + 2π f τ), over the band from
     the cochlea's band, or, for a τ within ``itd_wide_below`` (200 µs) of 0, up to
     ``itd_f_high`` (16 kHz): a narrower peak, so that the floor's and the ceiling's
     reflections, a sample or two from the direct sound's ITD near the median plane, do not
     merge with it;
  5. where two peaks of that correlation are about as high (a stationary source and a
     reflection as strong as its direct sound, say from the wall behind the source), the
     one that *leads* is taken: each unit's normalised cross-spectrum is signed by whether
     its energy rose or fell since the frame before, and the direct sound, which carries
     the source's newer signal, holds more of the rising units than its reflections do
     (the onset dominance of the precedence effect, after Braasch 2005 above); a lower
     peak replaces the highest only when its lead is significant against its deficit in
     height (see ``lead_ratio``).

  A unit in an instant whose channels fail Faller & Merimaa's coherence test counts a tenth.
- ``ild`` ΔL(f_k) (dB) = 10 log10(E_left,k / E_right,k), the energy ratio of channel k over
  its selected instants: positive when the left ear is louder (source on the left). Where
  none is selected (in a room, most channels) it is the ratio over the whole buffer,
  corrected for the diffuse field that compresses it towards 0 dB: the same wave-front /
  diffuse split as the ITD's, on unweighted ``ild_frame`` (20 ms) frames integrated like
  the ITD's, gives the wave front's powers at the ears P − λ₂ through the channel's
  response, and the ratio is scaled by theirs over the raw powers'. 20 ms: frames as short
  as the ITD's take the early reflections for diffuse too and overcorrect; 50 ms frames hold
  so much of the room's response that it passes for one wave front.
- ``coherence`` IC_k: the maximum over |lag| ≤ max_itd of the normalised cross-correlation of
  channel k's left and right outputs over the buffer (Faller & Merimaa 2004, eq. 3), in
  [0, 1]: the instants' cross-correlations summed, each corrected for the overlap it loses
  at that lag.
- ``selected`` (M, J): IC of channel k around instant j ≥ ``c0``: Faller & Merimaa's cue
  selection (the instants where one source dominates), over a window that grows for the
  narrow low channels so that ERB·T ≥ ``dof``. ``reliable`` (M,): IC_k ≥ c0 over the
  buffer.
- ``active``: the buffer's level is above the activity threshold *and* either at least
  ``min_reliable`` channels (3) have a selected instant or the ITD's correlation peak (its
  coherence-weighted height, in [0, 1]) reaches ``min_peak`` (in a room few instants pass
  c0). Inactive buffers carry τ = NaN: silence, independent noise and sounds too
  narrow-band to time yield no cues. A diffuse field that is loud enough is coherent at low
  frequencies and can pass as a source straight ahead: the level threshold keeps a quiet
  room's background (a computer's fans, 35 dB SPL) out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from functools import lru_cache

import numpy as np
from scipy import fft as _fft   # pocketfft with batched real transforms; light to import

from .cochlea import Cochlea, erb, gammatone_sos, sos_response

SPEED_OF_SOUND = 343.0  # m/s, dry air at 20 °C
#: the default largest ITD searched (s): 1.5 × the IMPEP microphone spacing (0.15 m, see
#: impep.geometry.HeadGeometry) over c; the sphere's creeping path adds ~30 % to the chord.
DEFAULT_MAX_ITD = 1.5 * 0.15 / SPEED_OF_SOUND


@dataclass(frozen=True)
class BinauralCues:
    """The cues of one buffer (see the module docstring for the exact definitions).

    t : capture time of the buffer's first frame (s), 0 when not known.
    tau : ITD (s), left minus right; NaN when not ``active``.
    ild : (M,) dB per channel, left minus right.
    centre_freqs : (M,) Hz.
    coherence : (M,) interaural coherence per channel, [0, 1].
    reliable : (M,) bool, coherence ≥ c0.
    active : a source was heard (level and coherence).
    level_db : buffer level (dB re full scale, mean of both ears' energies).
    tau_peak : height of the GCC-PHAT peak at τ, in [0, 1] (1: a pure delay).
    selected : (M, J) bool, the cue instants kept per channel (coherence ≥ c0).
    """

    t: float
    tau: float
    ild: np.ndarray
    centre_freqs: np.ndarray
    coherence: np.ndarray
    reliable: np.ndarray
    active: bool
    level_db: float
    tau_peak: float = 0.0
    selected: np.ndarray | None = None

    @property
    def z(self) -> np.ndarray:
        """The measurement vector [τ, ΔL(f_1) … ΔL(f_M)], (M + 1,)."""
        return np.concatenate([[self.tau], self.ild])


@dataclass
class CueSettings:
    """Tunables of the binaural unit.

    max_itd : largest |τ| searched (s).
    c0 : coherence threshold of the cue selection (Faller & Merimaa 2004 use 0.9–0.99 on
        running estimates; over 50 ms buffers independent noise in the 100 Hz channel reaches
        ~0.75, about 1/√(ERB·T), so 0.85 rejects it while direct sound scores > 0.9).
    threshold_db : activity threshold, buffer level in dB re full scale.
    newton_steps : sub-sample refinement steps of τ.
    instants : cue instants per buffer (10 ms each in a 50 ms buffer; fewer when the buffer
        is short), where coherence is tested per channel and instant.
    dof : bandwidth × time (ERB·T) a channel's coherence window must hold: channel k's
        coherence at an instant is measured over the ⌈dof / (ERB_k·T_instant)⌉ instants
        around it (1 above ~2.5 kHz, the whole buffer at 100 Hz).
    min_reliable : channels that must have a selected instant for the buffer to be active:
        one or two narrow low channels pass c0 by chance on noise (few degrees of freedom in
        50 ms) and give the GCC-PHAT only a narrow band, whose peak is broad and ambiguous.
    frame : length of the ITD's analysis frames (s): short enough that a sound's onset (its
        direct sound) stands out from the reverberation that follows it.
    onset_power : exponent of the onset weight of a time-frequency unit (see the module
        docstring); 0 weights every unit alike.
    integration : time constant (s) over which a stream integrates the weighted
        cross-spectra while the head is still; 0 integrates each buffer alone.
    min_peak : a buffer too few of whose channels pass c0 (reverberation lowers every
        instant's coherence) is still active when its weighted correlation peak reaches this.
    onset_floor : the weight of a unit whose energy did not rise, in [0, 1]: the onsets
        count up to 1 / onset_floor times more, but a steady sound (a fan, running water)
        without onsets is still timed from all its units.
    ild_frame : length of the frames (s) on which the ILD's diffuse-field correction is
        measured (see the module docstring).
    mic_spacing, head_radius : the microphones' distance (m) and the radius (m) of the rigid
        sphere they sit on, whose diffuse-field coherence the ITD takes out (see
        :func:`diffuse_coherence`); head_radius 0: two microphones in the free field. The
        defaults are the IMPEP head's: HeadGeometry's 0.15 m, on the sphere through both
        microphones centred 2 cm below and 3 cm behind their midpoint.
    itd_f_high, itd_wide_below : a τ within ±``itd_wide_below`` (s) of 0 on the cochlea's
        band is measured again on the band up to ``itd_f_high`` (Hz; at most 0.95 × Nyquist;
        0: the cochlea's band only). The wider the band, the narrower the correlation peak:
        near the median plane the floor's and the ceiling's reflections arrive from the
        source's azimuth with the smaller ITD of their elevation (the cone of confusion), a
        sample or two from the direct sound's, too close for the peak of the cochlea's 9 kHz
        band to tell them apart. A lateral source keeps the cochlea's band: its far ear, in
        the head's shadow, hears mostly the room at high frequencies (without a head,
        ``head_radius`` 0, there is no shadow: every τ is measured on the wide band, up to
        0.95 × Nyquist).
    lead_ratio, lead_z, lead_slope : the precedence test between the correlation's peaks
        (see :meth:`BinauralUnit._lead`): its local maxima of at least ``lead_ratio`` of the
        highest (on the integer lags) are compared at their interpolated lags, and one of
        relative height h there replaces the highest when it leads it by ``lead_z`` +
        ``lead_slope`` · (1 − h) standard errors: a peak 5 % lower needs 1.5, one 20 % lower
        4.5 (the lead of a direct sound over a reflection as strong as it, from the wall
        behind a source 2 m away in the lab at RT60 1 s, was 1–3 over 0.1–0.6 s of noise).
        ``lead_ratio`` 1: always the highest peak.
    """

    max_itd: float = DEFAULT_MAX_ITD
    c0: float = 0.85
    threshold_db: float = -70.0
    newton_steps: int = 3
    min_reliable: int = 3
    instants: int = 5
    dof: float = 3.0
    frame: float = 0.01
    onset_power: float = 4.0
    integration: float = 1.0
    min_peak: float = 0.2
    onset_floor: float = 0.01
    ild_frame: float = 0.02
    mic_spacing: float = 0.15
    head_radius: float = 0.0832
    itd_f_high: float = 16000.0
    itd_wide_below: float = 200e-6
    lead_ratio: float = 0.6
    lead_z: float = 0.5
    lead_slope: float = 20.0


def diffuse_coherence(f: np.ndarray, mic_spacing: float, head_radius: float,
                      c: float = SPEED_OF_SOUND) -> np.ndarray:
    """The coherence of a diffuse sound field at two microphones, (F,) real, at frequencies
    ``f`` (F,) Hz.

    On a rigid sphere of radius a with the microphones at angle ψ = 2 asin(d / 2a) apart
    seen from its centre: Γ = Σ_n (2n+1) P_n(cos ψ) / |h_n'(ka)|² / Σ_n (2n+1) / |h_n'(ka)|²,
    the plane-wave pressure on the sphere (mode strength ∝ 1 / ((ka)² h_n'(ka))) averaged
    over all directions of incidence by the addition theorem (B. Rafaely, "Fundamentals of
    Spherical Array Processing", Springer 2015, ch. 4). ``head_radius`` 0: the free-field
    pair's sin(kd) / (kd) (R. K. Cook et al., "Measurement of correlation coefficients in
    reverberant sound fields", JASA 27(6), 1955). Near 1 at low frequencies (the sphere is
    small against the wavelength), about 0 above ~1 kHz on the IMPEP head.
    """
    from scipy import special

    f = np.maximum(np.asarray(f, float), 1.0)
    if head_radius <= 0:
        return np.sinc(2.0 * f * mic_spacing / c)
    if not (0 < mic_spacing <= 2 * head_radius):
        raise ValueError(f"microphones {mic_spacing} m apart cannot both sit on a sphere of "
                         f"radius {head_radius} m")
    ka = 2.0 * np.pi * f * head_radius / c
    n = np.arange(int(math.ceil(ka.max())) + 12)[:, None]    # the series converges past n ≈ ka
    hp = (special.spherical_jn(n, ka, derivative=True)
          + 1j * special.spherical_yn(n, ka, derivative=True))
    with np.errstate(over="ignore"):       # |h_n'| overflows for n ≫ ka: no weight there
        w = (2 * n + 1) / (hp.real ** 2 + hp.imag ** 2)
    cos_psi = 1.0 - 2.0 * (mic_spacing / (2.0 * head_radius)) ** 2
    legendre = special.eval_legendre(n[:, 0], cos_psi)[:, None]
    return (w * legendre).sum(axis=0) / w.sum(axis=0)


def _next_fast_len(n: int) -> int:
    return _fft.next_fast_len(n, real=True)


class BinauralUnit:
    """Cochlea + binaural cue extraction on consecutive buffers of one stream.

    Parameters
    ----------
    samplerate : float
        Hz.
    n_channels, f_low, f_high :
        The cochlea's channels (16, 100 Hz, 8 kHz by default).
    settings : CueSettings, optional
    threads : int
        1 (default): everything in the calling thread. 2: on a long buffer (≥ 2 instants of
        ≥ 0.1 s, e.g. a 1 s calibration recording) the cochlea filters instant j + 1 in a
        second thread (its numba kernel releases the GIL) while this one transforms instant
        j, so the two cores share the work. The cues are the same either way.

    The cochlea's filter state carries from one buffer to the next, so feeding a stream in
    buffers gives each channel its steady-state response; :meth:`process` is one buffer,
    :class:`CueStream` cuts a stream into buffers.
    """

    #: a channel's ILD is corrected for the diffuse field when the wave front holds at least
    #: this share of its power (below, the estimate of the wave front's is mostly noise)
    DIRECT_SHARE = 0.05

    def __init__(self, samplerate: float, n_channels: int = 16, f_low: float = 100.0,
                 f_high: float = 8000.0, settings: CueSettings | None = None,
                 threads: int = 1) -> None:
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, got {threads!r}")
        self.threads = threads
        self.cochlea = Cochlea(samplerate, n_channels, f_low, f_high, n_ears=2)
        self.samplerate = self.cochlea.samplerate
        self.settings = settings or CueSettings()
        s = self.settings
        if not (s.max_itd > 0 and math.isfinite(s.max_itd)):
            raise ValueError(f"max_itd must be a positive number of seconds, got {s.max_itd!r}")
        if not (0.0 <= s.c0 <= 1.0):
            raise ValueError(f"coherence threshold c0 must be in [0, 1], got {s.c0!r}")
        self.max_lag = int(math.ceil(s.max_itd * self.samplerate))
        cf = self.cochlea.centre_freqs
        bw = erb(cf)
        self._band_lo = cf - bw
        self._band_hi = cf + bw
        self._plans: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        if not (s.frame > 0 and s.integration >= 0 and s.onset_power >= 0):
            raise ValueError(f"frame must be > 0 s, integration >= 0 s and onset_power >= 0, "
                             f"got {s.frame!r}, {s.integration!r}, {s.onset_power!r}")
        if not (0.0 <= s.onset_floor <= 1.0 and s.ild_frame > 0):
            raise ValueError(f"onset_floor must be in [0, 1] and ild_frame > 0 s, got "
                             f"{s.onset_floor!r}, {s.ild_frame!r}")
        if not (s.itd_f_high >= 0 and math.isfinite(s.itd_f_high) and
                s.itd_wide_below >= 0 and math.isfinite(s.itd_wide_below)):
            raise ValueError(f"itd_f_high (Hz) and itd_wide_below (s) must be >= 0 (0: the "
                             f"cochlea's band only), got {s.itd_f_high!r}, "
                             f"{s.itd_wide_below!r}")
        if not (0.0 < s.lead_ratio <= 1.0 and s.lead_z >= 0 and s.lead_slope >= 0):
            raise ValueError(f"lead_ratio must be in (0, 1] (1: no precedence test), lead_z and "
                             f"lead_slope >= 0, got {s.lead_ratio!r}, {s.lead_z!r}, "
                             f"{s.lead_slope!r}")
        if not (s.mic_spacing > 0 and s.head_radius >= 0 and
                (s.head_radius == 0 or s.mic_spacing <= 2 * s.head_radius)):
            raise ValueError(f"mic_spacing {s.mic_spacing!r} m must be > 0 and at most the "
                             f"head's diameter (head_radius {s.head_radius!r} m, 0: none)")
        self._itd = _itd_plan(self.samplerate, tuple(cf.tolist()), self.max_lag,
                              float(s.frame), float(s.mic_spacing), float(s.head_radius),
                              float(s.itd_f_high))
        self._ild = _itd_plan(self.samplerate, tuple(cf.tolist()), self.max_lag,
                              float(s.ild_frame), float(s.mic_spacing), float(s.head_radius))
        # the stream's state: the last frame's smoothed energy (the onset reference) and the
        # onset-weighted cross- and auto-spectra integrated while the head is still
        self._last_e: np.ndarray | None = None
        self._last_p: np.ndarray | None = None    # the last frame's power per bin, both ears
        # (5, F): Σ w X_L X_R*, Σ w |X_L|², Σ w |X_R|², and the precedence test's two sums
        self._acc: np.ndarray | None = None
        self._acc_ild: np.ndarray | None = None   # (3, F'): Σ X_L X_R*, Σ |X_L|², Σ |X_R|²

    @property
    def centre_freqs(self) -> np.ndarray:
        return self.cochlea.centre_freqs

    def _wide(self, tau: float) -> bool:
        """Whether an ITD ``tau`` (s) on the cochlea's band is measured again on the wide
        band: near the median plane, or always for two microphones without a head (no
        shadow)."""
        s = self.settings
        return bool(abs(tau) < s.itd_wide_below or s.head_radius == 0)

    def itd_band(self, tau: float) -> tuple[float, float]:
        """(lowest, highest) frequency (Hz) of the bins an ITD near ``tau`` (s, as measured
        on the cochlea's band) is measured on."""
        it = self._itd
        f = it.f[it.wide if self._wide(tau) else it.band]
        return float(f.min()), float(f.max())

    def reset(self) -> None:
        """Forget the stream: the cochlea's state, the onset reference and the integrated
        cross-spectra."""
        self.cochlea.reset()
        self._last_e = None
        self._last_p = None
        self._acc = None
        self._acc_ild = None

    # -- per buffer length: FFT sizes, bin frequencies, bin → channel
    def _plan(self, n: int) -> "_Plan":
        plan = self._plans.get(n)
        if plan is None:
            plan = _make_plan(self.samplerate, tuple(self.centre_freqs.tolist()),
                              self.max_lag, int(self.settings.instants),
                              float(self.settings.dof), n)
            self._plans[n] = plan
        return plan

    def process(self, block: np.ndarray, t: float = 0.0, integrate: bool = True
                ) -> BinauralCues:
        """Cues of one buffer.

        Parameters
        ----------
        block : (n, 2) float
            Left then right, full scale ±1.
        t : float
            Capture time of the first frame (s), copied into the result.
        integrate : bool
            Add this buffer's weighted cross-spectra to those of the buffers before it
            (decaying with ``settings.integration``); False (the head is moving) uses this
            buffer's alone and restarts the integration from it.
        """
        x = np.asarray(block, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 2:
            raise ValueError(f"block must be (n, 2), left then right; got shape {x.shape}")
        n = x.shape[0]
        if n < 2 * self.max_lag + 2:
            raise ValueError(f"block of {n} frames is too short: need at least "
                             f"{2 * self.max_lag + 2} for ITDs up to {self.settings.max_itd} s")
        if not np.all(np.isfinite(x)):
            raise ValueError("block holds NaN or inf")
        s = self.settings
        plan = self._plan(n)
        L = self.max_lag
        tiny = 1e-30
        energy = np.einsum("ij,ij->j", x, x) / n
        level_db = float(10.0 * np.log10(max(energy.mean(), 1e-30)))

        # cochlea (M, 2, J, nsub): the J cue instants, each zero-padded to its FFT size by
        # the filterbank itself; energies and cross-correlations
        J, sub = plan.instants, plan.sub
        # the channels' instants are stored and transformed in float32 (the filters run in
        # float64): half the FFT time, and energies and correlations of ~9,000 samples keep
        # ~6 significant digits, 1e-4 dB on an ILD; the ITD's frames stay in float64
        if self.threads > 1 and J > 1 and sub >= self.samplerate / 10:
            ys, ccs = self._instants_overlapped(x, plan)
        else:
            ys = self.cochlea.process_instants(
                x, J, sub, plan.nsub,
                out=np.empty((self.cochlea.n_channels, 2, J, plan.nsub), np.float32))
            Ys = _fft.rfft(ys, axis=-1)
            ccs = _fft.irfft(Ys[:, 0] * np.conj(Ys[:, 1]), plan.nsub, axis=-1)
        M = ys.shape[0]
        es = np.einsum("kcjn,kcjn->kcj", ys, ys).astype(np.float64)   # (M, 2, J), padding 0
        # lags −L … L, scaled by sub / (sub − |lag|) for the overlap an instant loses at a lag
        ccs = np.concatenate([ccs[..., :L + 1], ccs[..., plan.nsub - L:]], axis=-1) * plan.unbias_sub
        # coherence of channel k at instant j over plan.win[k] instants around j: a narrow
        # channel needs a longer window for its coherence to mean anything (its noise floor
        # is ≈ 1/√(ERB·T), Faller & Merimaa's time constant grows likewise at low frequency)
        c_cc = np.concatenate([np.zeros((M, 1, ccs.shape[-1])), np.cumsum(ccs, axis=1)], axis=1)
        c_e = np.concatenate([np.zeros((M, 2, 1)), np.cumsum(es, axis=2)], axis=2)
        a, b = plan.win_lo, plan.win_hi                           # (M, J) instant ranges
        cc_w = (np.take_along_axis(c_cc, b[:, :, None], axis=1) -
                np.take_along_axis(c_cc, a[:, :, None], axis=1))
        e_w = (np.take_along_axis(c_e, np.repeat(b[:, None], 2, axis=1), axis=2) -
               np.take_along_axis(c_e, np.repeat(a[:, None], 2, axis=1), axis=2))
        ic = np.max(cc_w, axis=-1) / np.sqrt(e_w[:, 0] * e_w[:, 1] + tiny)   # (M, J)
        selected = ic >= s.c0
        heard = int(selected.any(axis=1).sum())
        active = bool(level_db > s.threshold_db and heard >= max(1, min(s.min_reliable, M)))
        # over the buffer: the instants' correlations summed, for the reliability test
        e = es.sum(axis=2)                                      # (M, 2)
        coherence = np.clip(np.max(ccs.sum(axis=1), axis=1) / np.sqrt(e[:, 0] * e[:, 1] + tiny),
                            0.0, 1.0)
        reliable = coherence >= s.c0

        # ILD per channel over its selected instants (all of them where none is selected)
        use = np.where(selected.any(axis=1, keepdims=True), selected, True)
        eL = np.sum(es[:, 0] * use, axis=1)
        eR = np.sum(es[:, 1] * use, axis=1)
        ild = 10.0 * np.log10((eL + tiny) / (eR + tiny))

        # the ITD: onset-weighted cross-spectra of short frames, integrated over the buffer
        # (and over the stream's earlier buffers while the head is still)
        # Faller & Merimaa's selection, softened: a frame in an instant whose channel around
        # a bin failed the coherence test counts a tenth (in a reverberant room most fail)
        sel_bins = (selected[:, :, None] & self._itd.member[:, None, :]).any(axis=0)  # (J, F)
        acc = self._frames(x, sel_bins, sub)
        ip = self._ild
        K = max(1, n // ip.sub)
        Xi = _fft.rfft(x[:K * ip.sub].reshape(K, -1, 2), ip.nfft, axis=1)   # (K, F', 2)
        XiL, XiR = Xi[..., 0], Xi[..., 1]
        acc_ild = np.stack([np.einsum("kf,kf->f", XiL, np.conj(XiR)),
                            np.einsum("kf,kf->f", XiL, np.conj(XiL)),
                            np.einsum("kf,kf->f", XiR, np.conj(XiR))])
        if integrate and self._acc is not None and s.integration > 0:
            keep = math.exp(-n / self.samplerate / s.integration)
            acc = self._acc * keep + acc
            acc_ild = self._acc_ild * keep + acc_ild
        self._acc, self._acc_ild = acc, acc_ild
        it = self._itd
        # the wave front on the wide band (each bin on its own), then τ on the cochlea's
        Gw, w_w, _, _ = self._direct(acc, it.g, it.wide)
        lead = acc[3:5]
        tau, peak = self._tau_of(np.where(it.band, Gw, 0.0), np.where(it.band, w_w, 0.0),
                                 lead)
        if self._wide(tau) and it.wide.sum() > it.band.sum():
            # near the median plane: again on the wide band, whose narrower peak parts the
            # direct sound from the floor's and ceiling's reflections (the settings say why)
            tau_w, _ = self._tau_of(Gw, w_w, lead)
            if math.isfinite(tau_w):
                tau = tau_w
        # the ILD of the wave front: a channel none of whose instants passed the coherence
        # test (in a room, most) has its energy ratio over the buffer corrected by how much
        # the diffuse field compresses it, from the same model on the frames' unweighted
        # spectra through the channel's response (the frames' leakage and their edges, which
        # differ between the ears by τ, cancel between its two terms), where the wave front
        # holds enough of the channel's power to tell
        _, _, dl, dr = self._direct(acc_ild, ip.g, ip.band)
        ch = ip.power                                             # (M, F')
        d_l, d_r = ch @ dl, ch @ dr
        p_l, p_r = ch @ acc_ild[1].real, ch @ acc_ild[2].real
        fix = ~selected.any(axis=1) & ((d_l + d_r) > self.DIRECT_SHARE * (p_l + p_r))
        ild = np.where(fix, ild + 10.0 * np.log10((d_l + tiny) / (d_r + tiny)
                                                  * (p_r + tiny) / (p_l + tiny)), ild)
        active = bool(level_db > s.threshold_db and math.isfinite(tau) and
                      (heard >= max(1, min(s.min_reliable, M)) or peak >= s.min_peak))
        if not active:
            tau = math.nan
        return BinauralCues(t=float(t), tau=tau, ild=ild, centre_freqs=self.centre_freqs,
                            coherence=coherence, reliable=reliable, active=active,
                            level_db=level_db, tau_peak=peak, selected=selected)

    def _instants_overlapped(self, x: np.ndarray, plan: "_Plan"
                             ) -> tuple[np.ndarray, np.ndarray]:
        """The cochlea's instants (M, 2, J, nsub) and their cross-correlations
        (M, J, nsub): the filters run instant by instant in a helper thread, which also
        transforms each finished instant's left ears, while this one transforms the right
        ears and correlates (the same transforms as the batched path)."""
        import threading

        J = plan.instants
        M = self.cochlea.n_channels
        ys = np.empty((M, 2, J, plan.nsub), np.float32)        # see process()
        ready = [threading.Event() for _ in range(J)]
        failed: list[BaseException] = []
        left: list[np.ndarray] = [np.empty(0)] * J     # the left ears' spectra, per instant

        def instant_done(j: int) -> None:
            # the helper transforms the left ears too, so the two threads share the FFTs
            left[j] = _fft.rfft(ys[:, 0, j], axis=-1)           # (M, F)
            ready[j].set()

        def fill() -> None:
            try:
                self.cochlea.process_instants(x, J, plan.sub, plan.nsub, out=ys,
                                              done=instant_done)
            except BaseException as exc:   # handed to the caller below
                failed.append(exc)
                for ev in ready:
                    ev.set()

        worker = threading.Thread(target=fill, name="impep-cochlea", daemon=True)
        worker.start()
        ccs = np.empty((M, J, plan.nsub), np.float32)
        try:
            for j in range(J):
                # the filters take ~1 ms per 0.2 s instant; a minute means a dead thread
                if not ready[j].wait(timeout=60.0):
                    raise RuntimeError("the cochlea thread stopped answering")
                if failed:
                    raise failed[0]
                right = _fft.rfft(ys[:, 1, j], axis=-1)               # (M, F)
                ccs[:, j] = _fft.irfft(left[j] * np.conj(right), plan.nsub, axis=-1)
        finally:
            worker.join(timeout=60.0)
        return ys, ccs

    def _frames(self, x: np.ndarray, sel_bins: np.ndarray | None = None,
                sub_instant: int = 0) -> np.ndarray:
        """The buffer's onset-weighted spectra (5, F): Σ_j w_jf X_L X_R*, Σ_j w_jf |X_L|²,
        Σ_j w_jf |X_R|² over its frames j (the last partial frame left out), then the
        precedence test's Σ_j v_jf X_L X_R* / P_jf and Σ_j |v_jf X_L X_R* / P_jf|² (see
        :meth:`_lead`), with
        w_jf = ε + (1 − ε) max(0, 1 − E_{j−1,f} / E_{j,f})^p on the energy
        E smoothed across frequency, ε = ``onset_floor``; the frame before the first is the
        previous buffer's last (none: the floor); times 0.1 where ``sel_bins`` (J, F), the
        cue instants of ``sub_instant`` frames, did not select the bin."""
        it = self._itd
        K = max(1, len(x) // it.sub)
        fr = x[:K * it.sub] if len(x) >= it.sub else x
        X = _fft.rfft(fr.reshape(K, -1, 2), it.nfft, axis=1)          # (K, F, 2)
        XL, XR = X[..., 0], X[..., 1]
        PL = XL.real ** 2 + XL.imag ** 2
        PR = XR.real ** 2 + XR.imag ** 2
        c = np.cumsum(PL + PR, axis=1)
        c = np.concatenate([np.zeros((K, 1)), c], axis=1)
        E = (c[:, it.hi] - c[:, it.lo]) * it.inv_w + 1e-300          # (K, F)
        p = self.settings.onset_power
        if p > 0:
            fl = self.settings.onset_floor
            rise = np.clip(1.0 - _previous_frames(E, self._last_e) / E, 0.0, 1.0)
            w = fl + (1.0 - fl) * rise ** p
        else:
            w = np.ones_like(E)
        self._last_e = E[-1].copy()
        if sel_bins is not None and sub_instant > 0:
            j = np.minimum(np.arange(K) * it.sub // sub_instant, len(sel_bins) - 1)
            w = w * (0.1 + 0.9 * sel_bins[j])
        G = XL * np.conj(XR)
        # the precedence test's votes (see _lead): each unit's normalised cross-spectrum,
        # signed by whether its energy rose or fell since the frame before
        Pu = PL + PR + 1e-300
        pu = _previous_frames(Pu, self._last_p)
        self._last_p = Pu[-1].copy()
        vG = (2.0 * (Pu - pu) / (Pu + pu)) * (G / Pu)      # in two steps: 1e-300² is 0
        return np.stack([np.einsum("kf,kf->f", w, G), np.einsum("kf,kf->f", w, PL),
                         np.einsum("kf,kf->f", w, PR), vG.sum(axis=0),
                         (vG.real ** 2 + vG.imag ** 2).sum(axis=0)])

    def _direct(self, acc: np.ndarray, g: np.ndarray, band: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The wave front in the integrated spectra ``acc`` (3, F), bin by bin, given the
        diffuse field's coherence ``g`` (F,) and the bins of the cochlea's band ``band``.

        Per bin, the 2 × 2 spatial correlation R = [[P_L, G], [G*, P_R]] is modelled as one
        wave front s h hᴴ plus a diffuse field of coherence Γ (:func:`diffuse_coherence`),
        n [[1, Γ], [Γ, 1]]. The generalised eigenvalues λ₁ ≥ λ₂ of (R, [[1, Γ], [Γ, 1]])
        are s ‖h‖²_Γ + n and n: the direct-path dominance test of Nadiri & Rafaely (2014)
        with the diffuse field whitened first, as their spherical-harmonic domain whitens
        it. The wave front's cross-spectrum is G − λ₂ Γ (the diffuse field's, real, would
        pull τ towards 0 where Γ ≈ 1: below ~500 Hz on a head) and its powers at the ears
        P_L − λ₂, P_R − λ₂; its dominance ((λ₁ − λ₂) / (λ₁ + λ₂))² is 1 for a pure wave
        front and 0 for a diffuse field or independent noise (with Γ = 0 and P_L = P_R, the
        squared coherence |G|² / (P_L P_R)).

        Returns
        -------
        Gd : (F,) complex, the wave front's cross-spectrum (0 outside the band)
        w : (F,) its dominance in [0, 1] (0 outside the band)
        dl, dr : (F,) its powers at the left and right microphones, ≥ 0
        """
        G = acc[0]
        PL, PR = acc[1].real, acc[2].real
        # det(R − λ D) = a λ² − b λ + c, on the bin's powers scaled to ~1
        tot = PL + PR
        scale = 1.0 / np.maximum(tot, 1e-300)
        pl, pr, gs = PL * scale, PR * scale, G * scale
        a = 1.0 - g * g
        b = pl + pr - 2.0 * g * gs.real
        c = np.maximum(pl * pr - (gs.real ** 2 + gs.imag ** 2), 0.0)
        disc = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
        lam2 = 2.0 * c / np.maximum(b + disc, 1e-300)          # the stable root as a → 0
        ok = band & (PL > 0) & (PR > 0) & (b > 0)
        w = np.where(ok, np.clip(1.0 - 4.0 * a * c / np.where(ok, b * b, 1.0), 0.0, 1.0), 0.0)
        Gd = np.where(ok, (gs - lam2 * g) * tot, 0.0)
        dl = np.where(ok, np.maximum(pl - lam2, 0.0) * tot, 0.0)
        dr = np.where(ok, np.maximum(pr - lam2, 0.0) * tot, 0.0)
        return Gd, w, dl, dr

    def _tau_of(self, Gd: np.ndarray, w: np.ndarray, lead: np.ndarray | None = None
                ) -> tuple[float, float]:
        """τ (s, left minus right) and the normalised peak height of the generalised
        cross-correlation of the wave front's cross-spectrum ``Gd`` (F,), each bin
        phase-normalised and weighted by the wave front's dominance ``w`` (F,) (see
        :meth:`_direct`)."""
        it = self._itd
        mag = np.abs(Gd)
        w = np.where(mag > 1e-12 * (mag.max() + 1e-300), w, 0.0)
        wsum = w.sum()
        if wsum <= 0:
            return math.nan, 0.0
        P = Gd / np.maximum(mag, 1e-300) * w
        if lead is not None:
            lead = np.stack([lead[0] * w, lead[1].real * w * w])
        return self._peak(P, it.f, it.nfft, wsum, lead)

    def _peak(self, P: np.ndarray, f: np.ndarray, nsub: int, wsum: float,
              lead: np.ndarray | None = None) -> tuple[float, float]:
        """The peak of R(τ) = Σ_f |P(f)| cos(∠P(f) + 2π f τ) within ±max_itd: τ (s) and
        its height over ``wsum``; with ``lead`` (2, F), the precedence test's sums, the
        peak that leads among the comparable ones (see :meth:`_lead`)."""
        r = _fft.irfft(P, nsub)
        L = self.max_lag
        window = np.concatenate([r[nsub - L:], r[:L + 1]])      # lags −L … L
        i = int(np.argmax(window))
        if lead is not None and self.settings.lead_ratio < 1.0:
            i = self._lead(window, i, P, lead, f)
        lag0 = float(i - L)
        # parabolic start, then Newton on the continuous R(τ) = Σ |P| cos(∠P + 2π f τ)
        if 0 < i < 2 * L:
            a, b, c = window[i - 1], window[i], window[i + 1]
            den = a - 2 * b + c
            if den < 0:
                lag0 += 0.5 * (a - c) / den
        amp = np.abs(P)
        sel = amp > 0
        phi, om, ws = np.angle(P[sel]), 2.0 * np.pi * f[sel], amp[sel]
        tau = lag0 / self.samplerate
        for _ in range(self.settings.newton_steps):
            arg = phi + om * tau
            d1 = -np.sum(ws * om * np.sin(arg))
            d2 = -np.sum(ws * om * om * np.cos(arg))
            if d2 >= 0:
                break
            step = -d1 / d2
            if abs(step) > 1.0 / self.samplerate:
                break
            tau += step
        if abs(tau - lag0 / self.samplerate) > 1.5 / self.samplerate:
            tau = lag0 / self.samplerate
        peak = float(np.sum(ws * np.cos(phi + om * tau)) / wsum)
        if abs(tau) > self.settings.max_itd + 1.0 / self.samplerate:
            return math.nan, peak
        return float(tau), peak

    def _lead(self, window: np.ndarray, i: int, P: np.ndarray, lead: np.ndarray,
              f: np.ndarray) -> int:
        """The index, in the correlation ``window`` (lags −L … L, highest at ``i``) of the
        spectrum ``P`` (F,) at frequencies ``f`` (F,), of the peak that leads: the
        precedence test of its comparable peaks.

        A reflection repeats the direct sound some milliseconds later. Where a unit's energy
        rose since the frame before, the direct sound (the source's newer signal) holds more
        of it than the reflections (its older signal); where it fell, the reflections hold
        more (the onset dominance behind the precedence effect: J. Braasch, "Modelling of
        binaural hearing", Communication Acoustics, Springer 2005; Faller & Merimaa, JASA
        116(5), 2004). ``lead`` (2, F) holds A = Σ v X_L X_R* / P over the units, v = 2 (P −
        P_prev) / (P + P_prev) the unit's signed rise and P its power at both ears, and the
        sum of its terms' squared magnitudes: a peak at lag τ scores S(τ) = Re Σ_f A(f)
        e^{2πifτ}, with a standard error from the squared terms (the units independent, no
        lead). A stationary source and a reflection as strong as its direct sound give two
        peaks of about the same height, which the lead tells apart.

        The local maxima of at least ``lead_ratio`` of the highest are compared at their
        interpolated lags (on the integer lags a peak between two samples looks lower than
        it is): of heights R(τ) relative to the highest's, h, one replaces the highest when
        its score exceeds the highest's by ``lead_z`` + ``lead_slope`` · (1 − h) standard
        errors; only near-ties are decided by the lead, a clearly higher peak keeps its
        place.
        """
        s = self.settings
        k = np.arange(1, len(window) - 1)
        cand = k[(window[k] > window[k - 1]) & (window[k] >= window[k + 1]) &
                 (window[k] >= s.lead_ratio * window[i])]
        sigma = math.sqrt(0.5 * float(lead[1].real.sum()))
        if len(cand) < 2 or sigma <= 0 or i not in cand:   # a highest at ±L: the range test
            return i
        a, b, c = window[cand - 1], window[cand], window[cand + 1]
        den = a - 2.0 * b + c
        off = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
        lags = (cand - self.max_lag + off) / self.samplerate
        ph = np.exp(2j * np.pi * lags[:, None] * f[None, :])              # (C, F)
        height = (ph @ P).real
        score = (ph @ lead[0]).real
        top = int(np.argmax(height))
        margin = ((score - score[top]) / sigma
                  - (s.lead_z + s.lead_slope * (1.0 - height / height[top])))
        margin[top] = 0.0
        return int(cand[int(np.argmax(margin))])


def _previous_frames(x: np.ndarray, last: np.ndarray | None) -> np.ndarray:
    """Each frame's predecessor (K, F) for the frames ``x`` (K, F): the previous buffer's
    ``last`` frame first (the first frame itself when there is none of its shape)."""
    first = x[:1] if last is None or last.shape != x[0].shape else last[None, :]
    return np.concatenate([first, x[:-1]])


@dataclass(frozen=True)
class _ItdPlan:
    """The ITD's frames: ``sub`` samples each, transformed at ``nfft`` (≥ 2 sub: linear
    correlation), bin frequencies ``f`` (F,), the cochlea's band ``band`` (F,) bool, the wide
    band ``wide`` (F,) bool (up to the settings' ``itd_f_high``), and the energy smoothing
    across frequency (bins lo … hi − 1 around each bin, 1 / their count)."""

    sub: int
    nfft: int
    f: np.ndarray
    band: np.ndarray
    wide: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    inv_w: np.ndarray
    member: np.ndarray      # (M, F) bins inside each channel's band (cf ± ERB; the top
    #                         channel's up to the ITD's top: its coherence test stands for them)
    g: np.ndarray           # (F,) the diffuse field's coherence at the microphones
    power: np.ndarray       # (M, F) the channels' power responses |H_k(f)|²


@lru_cache(maxsize=8)
def _itd_plan(samplerate: float, centre_freqs: tuple[float, ...], L: int,
              frame: float, mic_spacing: float, head_radius: float,
              f_top: float = 0.0) -> _ItdPlan:
    """The frames' plan; the wide band reaches up to ``f_top`` (Hz, at most 0.95 × Nyquist)
    where that is above the cochlea's top."""
    sub = max(int(round(frame * samplerate)), 2 * L + 2)
    nfft = _next_fast_len(2 * sub)
    f = np.fft.rfftfreq(nfft, 1.0 / samplerate)
    cf = np.asarray(centre_freqs)
    bw = erb(cf)
    f_lo, f_hi = float((cf - bw).min()), float((cf + bw).max())
    # without a head nothing shadows the high frequencies: the wide band reaches the top
    f_top = 0.95 * samplerate / 2 if head_radius <= 0 < f_top else f_top
    f_wide = max(f_hi, min(f_top, 0.95 * samplerate / 2))
    hi_edge = cf + bw
    hi_edge[-1] = f_wide
    member = (f[None, :] >= (cf - bw)[:, None]) & (f[None, :] <= hi_edge[:, None])
    # onsets are judged on the energy of a band about a third of an octave wide, at least
    # 400 Hz (a single bin's energy fluctuates too much to say whether it rose)
    half = np.maximum(np.round(np.maximum(0.12 * f, 200.0) / (f[1] - f[0])), 1).astype(np.int64)
    idx = np.arange(len(f))
    lo = np.clip(idx - half, 0, len(f))
    hi = np.clip(idx + half + 1, 0, len(f))
    # |Γ| < 1: where the diffuse field is fully coherent nothing tells it from a wave front
    g = np.clip(diffuse_coherence(f, mic_spacing, head_radius), -0.995, 0.995)
    power = np.abs(np.stack([sos_response(gammatone_sos(c, samplerate), f, samplerate)
                             for c in cf])) ** 2
    plan = _ItdPlan(sub, nfft, f, (f >= f_lo) & (f <= f_hi), (f >= f_lo) & (f <= f_wide), lo,
                    hi, 1.0 / (hi - lo), member, g, power)
    for a in (plan.f, plan.band, plan.wide, plan.lo, plan.hi, plan.inv_w, plan.member, plan.g,
              plan.power):
        a.flags.writeable = False
    return plan


@lru_cache(maxsize=64)
def _make_plan(samplerate: float, centre_freqs: tuple[float, ...], L: int, instants: int,
               dof: float, n: int) -> "_Plan":
    """The tables of one buffer length (a pure function of its arguments, memoised and
    read-only, so that ``binaural_cues``' fresh unit per call does not rebuild them)."""
    cf = np.asarray(centre_freqs)
    bw = erb(cf)
    J = max(1, min(instants, n // (4 * L + 4)))
    sub = -(-n // J)                                   # frames per instant
    nsub = _next_fast_len(sub + L + 1)
    f = np.fft.rfftfreq(nsub, 1.0 / samplerate)
    # each bin belongs to the channels whose band (cf ± ERB) holds it: (M, F) bool
    member = (f[None, :] >= (cf - bw)[:, None]) & (f[None, :] <= (cf + bw)[:, None])
    lags = np.concatenate([np.arange(L + 1), np.arange(-L, 0)])
    # instants per coherence window: ERB·T ≥ dof, at most the whole buffer
    t_inst = sub / samplerate
    w = np.clip(np.ceil(dof / (bw * t_inst)), 1, J)
    w = w.astype(np.int64)[:, None]
    lo = np.clip(np.arange(J)[None, :] - (w - 1) // 2, 0, J - w)
    plan = _Plan(J, sub, nsub, f, member, sub / np.maximum(sub - np.abs(lags), 1),
                 lo, lo + w)
    for a in (plan.f, plan.member, plan.unbias_sub, plan.win_lo, plan.win_hi):
        a.flags.writeable = False
    return plan


@dataclass(frozen=True)
class _Plan:
    """FFT sizes and tables for one buffer length."""

    instants: int              # J cue instants per buffer
    sub: int                   # frames per instant
    nsub: int                  # FFT size of an instant
    f: np.ndarray              # (F,) bin frequencies of an instant's FFT, Hz
    member: np.ndarray         # (M, F) bins inside each channel's band
    unbias_sub: np.ndarray     # (2L+1,) sub / (sub − |lag|): the overlap lost at each lag
    win_lo: np.ndarray         # (M, J) first instant of channel k's window around instant j
    win_hi: np.ndarray         # (M, J) one past its last


class CueStream:
    """Cuts a stream of frames into buffers (50 ms by default) and yields their cues.

    Parameters
    ----------
    samplerate : float
        Hz.
    buffer_s : float
        Buffer length (s); 50 ms, the rate of the BVM's auditory updates (Ferreira, Lobo &
        Dias, "Bayesian real-time perception algorithms on GPU", J. Real-Time Image
        Processing, 2011).
    motion : callable (t0, t1) -> bool, optional
        Whether the head moved between capture times t0 and t1 (s), e.g. from the PTU's
        reported motion. A buffer during which it moved is not integrated with the ones
        before it (their direction was another), and the integration restarts after it.
        Without it the stream integrates every buffer (see ``CueSettings.integration``);
        :meth:`head_moved` or ``push(..., moving=True)`` say it too.
    **unit_opts :
        Passed to :class:`BinauralUnit`.

    :meth:`push` takes any number of frames with the capture time of the first and returns
    the cues of every buffer completed; partial buffers wait for the next push. A gap in time
    stamps larger than one frame (an overrun upstream) drops the partial buffer and resets the
    cochlea, so no buffer straddles a gap.
    """

    def __init__(self, samplerate: float, buffer_s: float = 0.05, motion=None,
                 **unit_opts) -> None:
        self.motion = motion
        self._moved = False
        self.unit = BinauralUnit(samplerate, **unit_opts)
        self.samplerate = self.unit.samplerate
        self.buffer_frames = int(round(buffer_s * self.samplerate))
        if self.buffer_frames < 2 * self.unit.max_lag + 2:
            raise ValueError(f"buffer_s = {buffer_s} s is too short for the ITD range")
        self._pending = np.zeros((0, 2))
        self._t_pending: float | None = None
        self.gaps = 0

    def head_moved(self) -> None:
        """The head moved (or is moving): the next buffer starts a new integration."""
        self._moved = True

    def push(self, frames: np.ndarray, t: float, moving: bool | None = None
             ) -> list[BinauralCues]:
        """The cues of every buffer these ``frames`` (n, 2) captured from time ``t`` (s)
        complete. ``moving`` True: the head moved while they were captured (none of their
        buffers is integrated with earlier ones); None: ask ``motion``, if given."""
        frames = np.asarray(frames, dtype=np.float64)
        if frames.ndim != 2 or frames.shape[1] != 2:
            raise ValueError(f"frames must be (n, 2), got shape {frames.shape}")
        if self._t_pending is not None:
            expected = self._t_pending + len(self._pending) / self.samplerate
            if abs(t - expected) > 1.5 / self.samplerate:
                self.gaps += 1
                self._pending = np.zeros((0, 2))
                self._t_pending = None
                self.unit.reset()
        if self._t_pending is None:
            self._t_pending = float(t)
        self._pending = np.concatenate([self._pending, frames]) if len(self._pending) else frames
        out = []
        n = self.buffer_frames
        while len(self._pending) >= n:
            t0 = self._t_pending
            moved = bool(moving) or self._moved
            if moving is None and self.motion is not None:
                moved = moved or bool(self.motion(t0, t0 + n / self.samplerate))
            self._moved = False
            out.append(self.unit.process(self._pending[:n], t0, integrate=not moved))
            self._pending = self._pending[n:]
            self._t_pending += n / self.samplerate
        return out


def binaural_cues(block: np.ndarray, samplerate: float, **opts) -> BinauralCues:
    """Binaural cues of one stereo buffer (the one-call entry of :mod:`impep.audition`).

    Parameters
    ----------
    block : (n, 2) float
        Left then right, full scale ±1; n ≥ 2·max_itd·samplerate + 2 (50 ms is typical).
    samplerate : float
        Hz.
    **opts :
        ``n_channels``, ``f_low``, ``f_high``, ``threads`` (see :class:`BinauralUnit`)
        for the cochlea; ``max_itd``, ``c0``,
        ``threshold_db`` for the cue selection (see :class:`CueSettings`).

    Returns
    -------
    BinauralCues
        ``.tau`` s (left minus right: > 0 when the left microphone hears the sound later),
        ``.ild`` (M,) dB (left minus right), ``.centre_freqs`` (M,) Hz, ``.coherence`` (M,),
        ``.active``.

    A fresh cochlea filters this block from silence, so each channel rings in over its first
    few periods (≈ 10 ms at 500 Hz, ≈ 40 ms at 100 Hz); with an ITD that ring-in differs
    between the ears and biases the low channels' ILDs by up to ~1 dB on a 50 ms block. On a
    stream use :class:`CueStream`, which carries the filter state between buffers (ILDs then
    within 0.25 dB, see tests/audition).
    """
    unit_keys = {"n_channels", "f_low", "f_high", "threads"}
    unit_opts = {k: opts.pop(k) for k in list(opts) if k in unit_keys}
    known = {f.name for f in fields(CueSettings)}
    unknown = sorted(set(opts) - known)
    if unknown:
        raise TypeError(f"binaural_cues got unknown option(s) {', '.join(unknown)}; "
                        f"options: {', '.join(sorted(known | unit_keys))}")
    settings = CueSettings(**opts)
    return BinauralUnit(samplerate, settings=settings, **unit_opts).process(block)
