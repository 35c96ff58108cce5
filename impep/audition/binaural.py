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
     octave) *rose* since the frame before, w = max(0, 1 − E_{j−1}/E_j)^p: the onsets, where
     the direct sound arrives before its reflections (the precedence effect; J. Braasch,
     "Modelling of binaural hearing", in Communication Acoustics, Springer 2005, and his
     contralateral-inhibition precedence models);
  2. the weighted cross- and auto-spectra are summed over the buffer and, for a stream whose
     head is still, over the buffers before it (decaying with ``integration``; reset when
     the head moves, see :class:`CueStream`): an estimate of the direct path's
     cross-spectrum that sharpens with time;
  3. each bin of the sum is phase-normalised and weighted by its squared coherence
     |Σ w X_L X_R*|² / (Σ w |X_L|² · Σ w |X_R|²): a bin where one wave front dominates the
     onsets has coherence near 1, one of diffuse reverberation or of noise near 0 — the
     two-microphone form of the direct-path dominance test of Nadiri & Rafaely
     ("Localization of multiple speakers under high reverberation using a spherical
     microphone array and the direct-path dominance test", IEEE/ACM TASLP 22(10), 2014),
     whose rank-one test of the spatial correlation matrix reduces, for two sensors, to its
     coherence;
  4. τ is the peak of that generalised cross-correlation within ±``max_itd``, refined below
     one sample by Newton steps on R(τ) = Σ_f |P(f)| cos(∠P(f) + 2π f τ).

  A unit in an instant whose channels fail Faller & Merimaa's coherence test counts a tenth.
- ``ild`` ΔL(f_k) (dB) = 10 log10(E_left,k / E_right,k), the energy ratio of channel k over
  its selected instants (over the whole buffer where none is selected): positive when the
  left ear is louder (source on the left).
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

from .cochlea import Cochlea, erb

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
    min_peak: float = 0.3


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
        self._itd = _itd_plan(self.samplerate, tuple(cf.tolist()), self.max_lag,
                              float(s.frame))
        # the stream's state: the last frame's smoothed energy (the onset reference) and the
        # onset-weighted cross- and auto-spectra integrated while the head is still
        self._last_e: np.ndarray | None = None
        self._acc: np.ndarray | None = None       # (3, F): Σ w X_L X_R*, Σ w |X_L|², Σ w |X_R|²

    @property
    def centre_freqs(self) -> np.ndarray:
        return self.cochlea.centre_freqs

    def reset(self) -> None:
        """Forget the stream: the cochlea's state, the onset reference and the integrated
        cross-spectra."""
        self.cochlea.reset()
        self._last_e = None
        self._acc = None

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
        if integrate and self._acc is not None and s.integration > 0:
            keep = math.exp(-n / self.samplerate / s.integration)
            acc = self._acc * keep + acc
        self._acc = acc
        tau, peak = self._tau_of(acc)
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
        """The buffer's onset-weighted spectra (3, F): Σ_j w_jf X_L X_R*, Σ_j w_jf |X_L|²,
        Σ_j w_jf |X_R|² over its frames j (the last partial frame left out), with
        w_jf = max(0, 1 − E_{j−1,f} / E_{j,f})^p on the energy E smoothed across frequency;
        the frame before the first is the previous buffer's last (none: weight 0); times
        0.1 where ``sel_bins`` (J, F), the cue instants of ``sub_instant`` frames, did not
        select the bin."""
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
            prev = np.concatenate([E[:1] if self._last_e is None or self._last_e.shape !=
                                   E[0].shape else self._last_e[None, :], E[:-1]])
            w = np.clip(1.0 - prev / E, 0.0, 1.0) ** p
        else:
            w = np.ones_like(E)
        self._last_e = E[-1].copy()
        if sel_bins is not None and sub_instant > 0:
            j = np.minimum(np.arange(K) * it.sub // sub_instant, len(sel_bins) - 1)
            w = w * (0.1 + 0.9 * sel_bins[j])
        G = XL * np.conj(XR)
        return np.stack([np.einsum("kf,kf->f", w, G), np.einsum("kf,kf->f", w, PL),
                         np.einsum("kf,kf->f", w, PR)])

    def _tau_of(self, acc: np.ndarray) -> tuple[float, float]:
        """τ (s, left minus right) and the normalised peak height of the generalised
        cross-correlation of the integrated spectra ``acc`` (3, F), each bin phase-normalised
        and weighted by its squared coherence |Σ w G|² / (Σ w |X_L|² Σ w |X_R|²): the
        bins where one wave front dominates the onsets count, those of diffuse
        reverberation and of noise hardly."""
        it = self._itd
        G = acc[0]
        mag = np.abs(G)
        den = acc[1].real * acc[2].real
        ok = it.band & (den > 0) & (mag > 1e-12 * (mag.max() + 1e-300))
        w = np.where(ok, mag * mag / np.where(den > 0, den, 1.0), 0.0)
        wsum = w.sum()
        if wsum <= 0:
            return math.nan, 0.0
        P = np.where(ok, G / np.maximum(mag, 1e-300), 0.0) * w
        return self._peak(P, it.f, it.nfft, wsum)

    def _peak(self, P: np.ndarray, f: np.ndarray, nsub: int,
              wsum: float) -> tuple[float, float]:
        """The peak of R(τ) = Σ_f |P(f)| cos(∠P(f) + 2π f τ) within ±max_itd: τ (s) and
        its height over ``wsum``."""
        r = _fft.irfft(P, nsub)
        L = self.max_lag
        window = np.concatenate([r[nsub - L:], r[:L + 1]])      # lags −L … L
        i = int(np.argmax(window))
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


@dataclass(frozen=True)
class _ItdPlan:
    """The ITD's frames: ``sub`` samples each, transformed at ``nfft`` (≥ 2 sub: linear
    correlation), bin frequencies ``f`` (F,), the cochlea's band ``band`` (F,) bool, and the
    energy smoothing across frequency (bins lo … hi − 1 around each bin, 1 / their count)."""

    sub: int
    nfft: int
    f: np.ndarray
    band: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    inv_w: np.ndarray
    member: np.ndarray      # (M, F) bins inside each channel's band (cf ± ERB)


@lru_cache(maxsize=8)
def _itd_plan(samplerate: float, centre_freqs: tuple[float, ...], L: int,
              frame: float) -> _ItdPlan:
    sub = max(int(round(frame * samplerate)), 2 * L + 2)
    nfft = _next_fast_len(2 * sub)
    f = np.fft.rfftfreq(nfft, 1.0 / samplerate)
    cf = np.asarray(centre_freqs)
    bw = erb(cf)
    member = (f[None, :] >= (cf - bw)[:, None]) & (f[None, :] <= (cf + bw)[:, None])
    f_lo, f_hi = float((cf - bw).min()), float((cf + bw).max())
    # onsets are judged on the energy of a band about a third of an octave wide, at least
    # 400 Hz (a single bin's energy fluctuates too much to say whether it rose)
    half = np.maximum(np.round(np.maximum(0.12 * f, 200.0) / (f[1] - f[0])), 1).astype(np.int64)
    idx = np.arange(len(f))
    lo = np.clip(idx - half, 0, len(f))
    hi = np.clip(idx + half + 1, 0, len(f))
    plan = _ItdPlan(sub, nfft, f, (f >= f_lo) & (f <= f_hi), lo, hi, 1.0 / (hi - lo), member)
    for a in (plan.f, plan.band, plan.lo, plan.hi, plan.inv_w, plan.member):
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
