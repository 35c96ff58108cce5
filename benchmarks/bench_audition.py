"""Audition: accuracy of the binaural cues on the fake head, and their speed.

Accuracy, on :mod:`impep.fakes.audio` (rigid sphere, Duda & Martens 1998,
microphones where HeadGeometry puts them), broadband noise 2 m away, 50 ms buffers:

1. τ against the head model's true ITD at 20 dB SNR (microphone noise over the whole band).
   The true ITD of a diffracting head depends on frequency; the reference here is the delay
   that maximises the model's own band-limited phase-transform correlation,
   argmax_τ Σ_f cos(∠(H_L/H_R)(f) + 2π f τ) over the cochlea's band, computed from the sphere
   formula alone (no rendering, no noise). Woodworth's path ITD (high frequency) and Kuhn's
   3a/2c ITD (low frequency) are printed beside it. Peer: plain cross-correlation (no PHAT)
   with parabolic interpolation, on the same buffers.
2. Azimuth from τ over the frontal quadrant: τ(θ) of the model on a 0.5° grid (what the
   binaural calibration measures on the real head), inverted by interpolation.
3. ILD growth with proximity at 60° left: measured on the fake (CueStream, state carried) and
   predicted from the sphere formula per gammatone channel.

Speed (item 5): one 50 ms stereo buffer at 44.1 kHz through the cochlea and the cues, median
of many runs on one core, against the 40 Hz binaural rate of Ferreira, Lobo & Dias (J.
Real-Time Image Processing 2011); the cochlea
alone side by side with scipy's ``sosfilt`` per channel and with scipy's FIR gammatone
(``scipy.signal.gammatone(ftype="fir")``, applied with ``oaconvolve``).

Latency: capture → cues through the real driver on a private JACK dummy server (if jackd is
installed), for JACK periods of 1024 and 256 frames.

Run: ``python benchmarks/bench_audition.py`` (``--quick`` for fewer buffers). Prints Markdown.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np
from scipy import signal as sps

from impep.audition import BinauralUnit, Cochlea, CueSettings, CueStream
from impep.fakes.audio import SPEED_OF_SOUND, BinauralRenderer, sphere_response, woodworth_delay
from impep.fakes.sim.world import Scenario, SoundSource, World
from impep.geometry import spherical_to_cartesian

FS = 44100
N = 2205


def world_at(az_deg: float, dist: float, el_deg: float = 0.0, level: float = 80.0,
             signal: str = "noise", objects: tuple = ()) -> World:
    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    eye = probe.head.pose("E", 0.0).t
    p = eye + spherical_to_cartesian(dist, math.radians(az_deg), math.radians(el_deg))
    src = SoundSource("src", p, signal=signal, level_db=level, seed=11)
    return World(Scenario("bench", "", 10.0, 2, 0.0, 0.0, tuple(objects), (src,)))


def geometry(r: BinauralRenderer) -> tuple[float, np.ndarray]:
    em = r._scene_emitters[0]
    p_e = r.world.head.pose("E", 0.0).inverse().apply(em.position(0.0))
    return r.head.incidence(p_e)


def model_itd(r: BinauralRenderer, unit: BinauralUnit) -> float:
    """argmax of the model's band-limited PHAT correlation (s, left minus right)."""
    d, th = geometry(r)
    f_all = np.fft.rfftfreq(4096, 1 / FS)

    def peak(lo: float, hi: float) -> float:
        f = f_all[(f_all >= lo) & (f_all <= hi)]
        phi = np.angle(sphere_response(f, d, th[0], r.head.radius) /
                       sphere_response(f, d, th[1], r.head.radius))

        def R(taus: np.ndarray) -> np.ndarray:   # the binaural unit's R(τ), unit weights
            return np.cos(phi[None, :] + 2 * np.pi * f[None, :] * taus[:, None]).sum(axis=1)

        taus = np.arange(-unit.settings.max_itd, unit.settings.max_itd, 1e-6)
        t0 = taus[int(np.argmax(R(taus)))]
        fine = np.linspace(t0 - 1e-6, t0 + 1e-6, 201)
        return float(fine[int(np.argmax(R(fine)))])

    # on the cochlea's band, and again on the unit's wide band where the unit measures so
    tau = peak(*unit.itd_band(np.inf))
    return peak(*unit.itd_band(tau))


def plain_cc_tau(x: np.ndarray, max_lag: int) -> float:
    """Peer: the peak of the plain cross-correlation, parabolic sub-sample refinement."""
    cc = sps.correlate(x[:, 0], x[:, 1], mode="full", method="fft")
    mid = len(x) - 1
    w = cc[mid - max_lag: mid + max_lag + 1]
    i = int(np.argmax(w))
    lag = float(i - max_lag)
    if 0 < i < len(w) - 1:
        a, b, c = w[i - 1], w[i], w[i + 1]
        lag += 0.5 * (a - c) / (a - 2 * b + c)
    return lag / FS


def noisy_buffers(az: float, dist: float, n_buf: int, snr_db: float = 20.0, **world_opts):
    """Rendered buffers of a source with microphone noise at ``snr_db`` (over the whole band,
    against the source's mean level)."""
    render_opts = world_opts.pop("render", {})
    clean = BinauralRenderer(world_at(az, dist, **world_opts), FS, noise_spl=None,
                             **render_opts)
    x = clean.render(FS, n_buf * N)
    sig_db = 10 * math.log10(np.mean(x ** 2)) + clean.full_scale_spl
    noisy = BinauralRenderer(world_at(az, dist, **world_opts), FS, noise_spl=sig_db - snr_db,
                             **render_opts)
    return noisy, noisy.render(FS, n_buf * N)


def table(headers, rows) -> str:
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(out)


def accuracy(n_buf: int) -> None:
    unit = BinauralUnit(FS)
    azs = list(range(0, 91, 10))
    rows, errs_all = [], []
    itd_map_az = np.arange(0.0, 90.001, 0.5)
    itd_map = np.array([model_itd(BinauralRenderer(world_at(a, 2.0), FS, noise_spl=None), unit)
                        for a in itd_map_az])
    for az in azs:
        r, x = noisy_buffers(az, 2.0, n_buf)
        true = model_itd(r, unit)
        d, th = geometry(r)
        hf = woodworth_delay(d, th[0], r.head.radius) - woodworth_delay(d, th[1], r.head.radius)
        lf = -1.5 * r.head.radius * (math.cos(th[0]) - math.cos(th[1])) / SPEED_OF_SOUND
        cues = [c for c in CueStream(FS).push(x, 1.0)[1:] if c.active]
        tau = np.array([c.tau for c in cues])
        cc = np.array([plain_cc_tau(x[i * N:(i + 1) * N], unit.max_lag)
                       for i in range(1, n_buf)])
        err = (tau - true) * 1e6
        errs_all.append(err)
        # azimuth from τ: the model's τ(θ) is decreasing (τ < 0 on the left)
        az_hat = np.interp(-tau, -itd_map, itd_map_az)
        rows.append((az, f"{true * 1e6:.1f}", f"{hf * 1e6:.1f}", f"{lf * 1e6:.1f}",
                     f"{np.mean(tau) * 1e6:.1f}", f"{np.mean(err):+.2f}", f"{np.std(err):.2f}",
                     f"{np.max(np.abs(err)):.2f}", f"{np.max(np.abs(cc - true)) * 1e6:.1f}",
                     f"{np.mean(np.abs(az_hat - az)):.2f}", f"{np.max(np.abs(az_hat - az)):.2f}",
                     f"{len(cues)}/{n_buf - 1}"))
    print(f"### τ and azimuth from τ at 20 dB SNR, broadband noise at 2 m, "
          f"{n_buf - 1} buffers of 50 ms each\n")
    print(table(["az °", "true ITD µs", "Woodworth µs", "Kuhn µs", "mean τ̂ µs", "bias µs",
                 "std µs", "max |err| µs", "peer: plain CC max |err| µs", "mean |Δaz| °",
                 "max |Δaz| °", "active"], rows))
    e = np.concatenate(errs_all)
    print(f"\nall buffers: max |τ̂ − ITD| = {np.max(np.abs(e)):.2f} µs (target ≤ 20 µs); "
          f"azimuth: see the last columns (target ≤ 3°)\n")

    rows = []
    for az in (5.0, 22.5, 37.3, 51.1, 68.8, 84.0):
        r, x = noisy_buffers(az, 2.0, n_buf)
        tau = np.array([c.tau for c in CueStream(FS).push(x, 1.0)[1:] if c.active])
        az_hat = np.interp(-tau, -itd_map, itd_map_az)
        rows.append((az, f"{np.mean(az_hat):.2f}", f"{np.max(np.abs(az_hat - az)):.2f}"))
    print("### azimuth from τ, off the map's grid\n")
    print(table(["az °", "mean θ̂ °", "max |Δaz| °"], rows))

    print("\n### τ under harder conditions, source at 30° left, 2 m\n")
    from impep.fakes.sim.world import SceneObject
    wall = SceneObject("wall", "plane", np.array([0.0, 0.0, 3.0]), np.array([6.0, 3.0, 0.01]),
                       normal=np.array([0.0, 0.0, -1.0]))
    side = SceneObject("side", "plane", np.array([-1.5, 0.0, 0.0]), np.array([0.01, 3.0, 6.0]),
                       normal=np.array([1.0, 0.0, 0.0]))
    true = model_itd(BinauralRenderer(world_at(30.0, 2.0), FS, noise_spl=None), unit)
    rows = []
    for name, snr, opts in (
            ("noise, 20 dB SNR", 20.0, {}),
            ("noise, 10 dB SNR", 10.0, {}),
            ("noise, 0 dB SNR", 0.0, {}),
            ("speech-like, 20 dB SNR", 20.0, {"signal": "speech"}),
            ("noise, 20 dB, back wall + right wall + floor (r = 0.5)", 20.0,
             {"objects": (wall, side), "render": {"reflections": True, "floor_y": -1.2}})):
        r, x = noisy_buffers(30.0, 2.0, 2 * n_buf, snr, **opts)
        cues = [c for c in CueStream(FS).push(x, 1.0)[1:]]
        tau = np.array([c.tau for c in cues if c.active])
        if len(tau) == 0:
            rows.append((name, f"0/{len(cues)}", "–", "–", "–", "–"))
            continue
        err = (tau - true) * 1e6
        az_hat = np.interp(-tau, -itd_map, itd_map_az)
        rows.append((name, f"{len(tau)}/{len(cues)}", f"{np.mean(err):+.2f}",
                     f"{np.std(err):.2f}", f"{np.max(np.abs(err)):.2f}",
                     f"{np.max(np.abs(az_hat - 30.0)):.2f}"))
    print(table(["condition", "active buffers", "bias µs", "std µs", "max |err| µs",
                 "max |Δaz| °"], rows))

    print("\n### ILD against distance, source at 60° left (fake vs sphere formula)\n")
    rows = []
    cochlea = Cochlea(FS)
    f = np.linspace(20, FS / 2 - 20, 4000)
    gk = np.abs(cochlea.frequency_response(f)) ** 2
    cf = cochlea.centre_freqs
    bands = {"< 500 Hz": cf < 500, "0.5–2 kHz": (cf >= 500) & (cf < 2000),
             "≥ 2 kHz": cf >= 2000}
    for dist in (0.25, 0.5, 1.0, 2.0, 3.0):
        r = BinauralRenderer(world_at(60.0, dist), FS, noise_spl=None)
        cues = CueStream(FS).push(r.render(FS, 6 * N), 1.0)[1:]
        ild = np.mean([c.ild for c in cues], axis=0)
        d, th = geometry(r)
        HL = np.abs(sphere_response(f, d, th[0], r.head.radius)) ** 2
        HR = np.abs(sphere_response(f, d, th[1], r.head.radius)) ** 2
        model = 10 * np.log10((gk * HL).sum(axis=1) / (gk * HR).sum(axis=1))
        row = [dist]
        for m in bands.values():
            row.append(f"{ild[m].mean():.2f} / {model[m].mean():.2f}")
        row.append(f"{np.max(np.abs(ild - model)):.2f}")
        rows.append(row)
    print(table(["distance m", *(f"ILD {k} fake / model dB" for k in bands),
                 "max |fake − model| dB"], rows))


# --------------------------------------------------------------------------------------------
# ITD in reverberant rooms


ROOM_SIZE = (7.0, 3.0, 8.0)        # m: the lab scenario's room
ROOM_HEAD = (3.5, 1.2, 4.0)        # m: where the pan-tilt axes stand in it


def room_world(az_deg: float, dist: float, rt60: float, signal: str, level: float = 80.0,
               seed: int = 11) -> World:
    """The head in the lab's room (RT60 0: the free field), one source at ear height."""
    from impep.fakes.sim.room import Room

    room = None if rt60 == 0 else Room.build(ROOM_SIZE, ROOM_HEAD, rt60=rt60)
    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    eye = probe.head.pose("E", 0.0).t
    p = eye + spherical_to_cartesian(dist, math.radians(az_deg), 0.0)
    src = SoundSource("src", p, signal=signal, level_db=level, seed=seed)
    return World(Scenario("bench", "", 10.0, 2, 0.0, 0.0, (), (src,), room=room))


def gcc_phat_tau(x: np.ndarray, max_lag: int) -> float:
    """Peer: plain GCC-PHAT of one buffer (Knapp & Carter 1976), whole band, parabolic
    sub-sample refinement."""
    n = sfft_next(2 * len(x))
    X = np.fft.rfft(x, n, axis=0)
    G = X[:, 0] * np.conj(X[:, 1])
    r = np.fft.irfft(G / np.maximum(np.abs(G), 1e-30), n)
    w = np.concatenate([r[-max_lag:], r[:max_lag + 1]])
    i = int(np.argmax(w))
    lag = float(i - max_lag)
    if 0 < i < len(w) - 1:
        a, b, c = w[i - 1], w[i], w[i + 1]
        den = a - 2 * b + c
        if den < 0:
            lag += 0.5 * (a - c) / den
    return lag / FS


def sfft_next(n: int) -> int:
    from scipy import fft
    return fft.next_fast_len(n, real=True)


class DoaPeer:
    """pyroomacoustics' SRP-PHAT or MUSIC on the two microphones as a free-field pair (their
    positions in the head's frame, X left, Z forward), azimuths on a 0.5° grid of the frontal
    half-plane; the azimuth turned into τ by ``tau_of_azimuth``."""

    def __init__(self, name: str, mics_xz: np.ndarray, tau_of_azimuth) -> None:
        import pyroomacoustics as pra

        self.nfft = 512
        # pyroomacoustics' azimuth is counter-clockwise from its x axis, seen from above: our
        # Z forward is its x, our X left its y
        L = np.stack([mics_xz[:, 1], mics_xz[:, 0]])          # (2, M): (forward, left)
        grid = np.radians(np.arange(-90.0, 90.01, 0.5))
        self.doa = pra.doa.algorithms[name](L, FS, self.nfft, c=SPEED_OF_SOUND, num_src=1,
                                            azimuth=grid)
        self.tau_of_azimuth = tau_of_azimuth

    def tau(self, x: np.ndarray) -> float:
        import pyroomacoustics as pra

        X = pra.transform.stft.analysis(x, self.nfft, self.nfft // 2).transpose(2, 1, 0)
        self.doa.locate_sources(X, freq_range=[100.0, 8000.0])
        return float(self.tau_of_azimuth(float(self.doa.azimuth_recon[0])))


def sphere_itd_curve(dist: float, unit: BinauralUnit) -> tuple[np.ndarray, np.ndarray]:
    """The head model's ITD (:func:`model_itd`) against azimuth, −90 … 90° every 1°."""
    az = np.arange(-90.0, 90.01, 1.0)
    tau = np.array([model_itd(BinauralRenderer(world_at(a, dist), FS, noise_spl=None), unit)
                    for a in az])
    return np.radians(az), tau


_RIRS: dict = {}


def free_field_pair(rt60: float, az_deg: float, dist: float, signal: np.ndarray,
                    mics_w: np.ndarray, src_w: np.ndarray) -> np.ndarray:
    """Two omnidirectional microphones in the same room, by pyroomacoustics (image sources to
    order 3, then its ray tracer for the tail: the image method alone would need order ~120
    for 1 s), or in the free field (RT60 0): (n, 2). The responses are computed once per
    geometry and reused for every sound and SNR."""
    import pyroomacoustics as pra

    key = (rt60, az_deg, dist)
    if key in _RIRS:
        rir = _RIRS[key]
        return np.stack([sps.fftconvolve(signal, h)[:len(signal)] for h in rir], axis=1)
    origin = np.asarray(ROOM_HEAD)
    # its ray tracer draws rays and the tail's arrivals at random: seeded per geometry, so
    # every run (and every estimator) hears the same room
    pra.random.seed(int(rt60 * 1000) * 100_003 + (int(round(az_deg)) + 180) * 1009 + int(dist * 100))
    # pyroomacoustics' room coordinates: ours from the room's corner
    if rt60 == 0:
        room = pra.AnechoicRoom(fs=FS)
        room.add_source(src_w + origin, signal=signal)
        room.add_microphone_array((mics_w + origin).T)
    else:
        e_abs, _ = pra.inverse_sabine(rt60, ROOM_SIZE)

        def shoebox(ray_tracing: bool):
            room = pra.ShoeBox(ROOM_SIZE, fs=FS, materials=pra.Material(e_abs), max_order=3,
                               ray_tracing=ray_tracing, air_absorption=False)
            if ray_tracing:
                room.set_ray_tracing(n_rays=4000, receiver_radius=0.5, energy_thres=1e-7)
            room.add_source(src_w + origin, signal=signal)
            room.add_microphone_array((mics_w + origin).T)
            return room
        room = shoebox(True)
    room.compute_rir()
    rir = [np.asarray(room.rir[m][0], float) for m in range(2)]
    n = max(len(h) for h in rir)
    rir = [np.pad(h, (0, n - len(h))) for h in rir]
    if rt60 > 0:
        rir = diffuse_tail(rir, shoebox(False), np.linalg.norm(mics_w[0] - mics_w[1]))
    _RIRS[key] = rir
    return free_field_pair(rt60, az_deg, dist, signal, mics_w, src_w)


def diffuse_tail(rir: list[np.ndarray], ism_room, spacing: float) -> list[np.ndarray]:
    """The pair's responses with the ray-traced tail given a diffuse field's coherence
    between the microphones, sin(kd)/(kd) (Cook et al., JASA 27(6), 1955): pyroomacoustics
    draws each microphone's tail on its own, incoherent at every frequency, where a diffuse
    field 15 cm apart is coherent below ~500 Hz. The image sources (``ism_room``, the same
    room without the ray tracer) are kept; the second tail becomes Γ · the first's +
    √(1 − Γ²) · its own, a zero-phase mix per frequency."""
    ism_room.compute_rir()
    n = len(rir[0])
    ism = [np.pad(np.asarray(ism_room.rir[m][0], float), (0, n))[:n] for m in range(2)]
    t1, t2 = rir[0] - ism[0], rir[1] - ism[1]
    nf = sfft_next(2 * n)
    f = np.fft.rfftfreq(nf, 1.0 / FS)
    g = np.sinc(2.0 * f * spacing / SPEED_OF_SOUND)
    T1, T2 = np.fft.rfft(t1, nf), np.fft.rfft(t2, nf)
    mix = np.fft.irfft(g * T1 + np.sqrt(1.0 - g * g) * T2, nf)[:n]
    return [rir[0], ism[1] + mix]


def room_table(quick: bool, az_step: float = 10.0, n_buf: int = 12,
               itd_f_high: float | None = None, rts: list[float] | None = None,
               dists: list[float] | None = None) -> None:
    """The issue's table: worst azimuth's median ITD error per condition, every estimator on
    the same buffers. ``itd_f_high``: impep's ITD band top (Hz; None: the default, 0: the
    cochlea's); ``rts``, ``dists``: the conditions (None: the quick or full set)."""
    ff = {} if itd_f_high is None else {"itd_f_high": itd_f_high}
    unit = BinauralUnit(FS, settings=CueSettings(**ff))
    azs = ([0.0, 40.0, -80.0, 80.0] if quick else
           [float(a) for a in np.arange(-80.0, 80.01, az_step)])
    rts = rts or ([0.0, 0.6, 1.0] if quick else [0.0, 0.3, 0.6, 1.0])
    dists = dists or ([2.0] if quick else [1.0, 2.0])
    snrs = [20.0, 5.0]
    signals = ["noise", "speech"]
    probe = BinauralRenderer(world_at(0.0, 1.0), FS, noise_spl=None)
    head = probe.world.head
    mics_e = probe.head.mics                                 # (2, 3) in {E}
    mics_w = head.pose("E", 0.0).apply(mics_e)               # at rest: {W} ← {E}
    xz = mics_e[:, [0, 2]]
    spacing = float(np.linalg.norm(mics_e[0] - mics_e[1]))

    def ff_tau(az):     # free field, far: left minus right
        return -spacing * math.sin(az) / SPEED_OF_SOUND

    names = ["impep stream", "impep buffer", "GCC-PHAT", "SRP-PHAT", "MUSIC"]
    times = {k: [] for k in names}
    rows = []
    curves = {d: sphere_itd_curve(d, unit) for d in dists}
    for setup in ("sphere head", "free-field pair"):
        # impep is told the array, as SRP-PHAT and MUSIC are: the diffuse field it takes out
        # is the sphere's or the free-field pair's
        cue = (CueSettings(**ff) if setup == "sphere head" else
               CueSettings(mic_spacing=spacing, head_radius=0.0, **ff))
        for sig in signals:
            for rt in rts:
                for d in dists:
                    az_c, tau_c = curves[d]
                    if setup == "sphere head":
                        conv = (lambda a, az_c=az_c, tau_c=tau_c: float(np.interp(a, az_c, tau_c)))
                    else:
                        conv = ff_tau
                    peers = {"SRP-PHAT": DoaPeer("SRP", xz, conv),
                             "MUSIC": DoaPeer("MUSIC", xz, conv)}
                    for snr in snrs:
                        worst = {k: 0.0 for k in names}
                        for az in azs:
                            x, true, heard = room_buffers(setup, sig, rt, d, snr, az, n_buf,
                                                          unit, mics_w, ff_tau)
                            errs = {k: [] for k in names}
                            t0 = time.perf_counter()
                            cs = CueStream(FS, settings=cue).push(x, 1.0)
                            times["impep stream"].append((time.perf_counter() - t0) / len(cs))
                            errs["impep stream"] = [c.tau - true for c in cs]
                            for k in range(n_buf):
                                b = x[k * N:(k + 1) * N]
                                t0 = time.perf_counter()
                                c = BinauralUnit(FS, settings=cue).process(b)
                                t1 = time.perf_counter()
                                g = gcc_phat_tau(b, unit.max_lag)
                                t2 = time.perf_counter()
                                errs["impep buffer"].append(c.tau - true)
                                errs["GCC-PHAT"].append(g - true)
                                times["impep buffer"].append(t1 - t0)
                                times["GCC-PHAT"].append(t2 - t1)
                                for name, peer in peers.items():
                                    t0 = time.perf_counter()
                                    errs[name].append(peer.tau(b) - true)
                                    times[name].append(time.perf_counter() - t0)
                            for k in names:
                                e = np.abs(np.asarray(errs[k], float))[heard]
                                # an inactive buffer (τ NaN) counts as a miss of 1 ms
                                med = float(np.median(np.where(np.isfinite(e), e, 1e-3)))
                                worst[k] = max(worst[k], med * 1e6)
                        best = min(worst, key=worst.get)
                        rows.append((setup, sig, f"{rt:g}", f"{d:g}", f"{snr:g}") + tuple(
                            (f"**{worst[k]:.0f}**" if k == best else f"{worst[k]:.0f}")
                            for k in names))
    print("\n### ITD in a reverberant room: worst azimuth's median error (µs)\n")
    print(f"Room {ROOM_SIZE[0]:g} × {ROOM_SIZE[1]:g} × {ROOM_SIZE[2]:g} m, head at "
          f"{list(ROOM_HEAD)} m, RT60 by Sabine (0: free field); azimuths "
          f"{azs[0]:g} … {azs[-1]:g}° ({len(azs)}), {n_buf} buffers of 50 ms each, source at "
          f"ear height. SNR: the direct sound at the head centre over each microphone's white "
          f"self-noise. Truth: sphere head — the head model's band-limited ITD "
          f"(`model_itd`); free-field pair — spacing·sin θ / c. SRP-PHAT and MUSIC "
          f"(pyroomacoustics, 100–8000 Hz, 0.5° grid, free-field steering) turned into τ "
          f"through the sphere's ITD curve (sphere head) or spacing·sin θ / c (free-field "
          f"pair). impep stream: CueStream over the buffers (head still); impep buffer: one "
          f"fresh BinauralUnit per buffer; both told the array (the sphere, or the free-field "
          f"pair's spacing), whose diffuse-field coherence they take out. An inactive buffer counts as 1000 µs. Best per row "
          f"in bold.\n")
    print(table(["setup", "sound", "RT60 s", "distance m", "SNR dB"] + names, rows))
    print("\ntime per 50 ms buffer (median ms): " + ", ".join(
        f"{k} {1e3 * statistics.median(v):.2f}" for k, v in times.items() if v))


def room_buffers(setup: str, sig: str, rt: float, d: float, snr: float, az: float,
                 n_buf: int, unit: BinauralUnit, mics_w: np.ndarray, ff_tau
                 ) -> tuple[np.ndarray, float, np.ndarray]:
    """(n_buf · N, 2) microphone signals of one condition, its true τ (s), and which
    buffers the source sounds in (n_buf,) bool: within 20 dB of its loudest buffer (speech
    pauses are not scored, for any estimator)."""
    from impep.fakes.sim.sound_signals import SourceSignal

    level = 80.0
    s = SourceSignal(sig, FS, 1.0, 11).segment(0, FS + n_buf * N)
    e = np.mean(s[FS:].reshape(n_buf, N) ** 2, axis=1)
    heard = e > 0.01 * e.max()
    direct_spl = level - 20.0 * math.log10(d)
    if setup == "sphere head":
        w = room_world(az, d, rt, sig, level)
        r = BinauralRenderer(w, FS, noise_spl=direct_spl - snr)
        true = model_itd(BinauralRenderer(world_at(az, d, signal=sig), FS, noise_spl=None),
                         unit)
        return r.render(FS, n_buf * N), true, heard
    w = room_world(az, d, rt, sig, level)
    src_w = w.scene.sources[0].position
    y = free_field_pair(rt, az, d, s, mics_w, src_w)[FS:FS + n_buf * N]
    # pyroomacoustics' direct path is 1/(4π r): the noise is set against it
    a = float(np.sqrt(np.mean(s ** 2))) / (4 * math.pi * d)
    rng = np.random.default_rng([int(rt * 10), int(d), int(snr), int(az + 90)])
    y = y + a * 10 ** (-snr / 20) * rng.standard_normal(y.shape)
    return y / (4 * np.max(np.abs(y)) + 1e-12), ff_tau(math.radians(az)), heard


def best(fn, reps: int) -> tuple[float, float]:
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), min(ts)


def speed(reps: int) -> None:
    rng = np.random.default_rng(0)
    x = 0.1 * rng.standard_normal((N, 2))
    unit = BinauralUnit(FS)
    unit.process(x)
    unit_s = BinauralUnit(FS)
    unit_s.cochlea.backend = "scipy"
    c_numba = Cochlea(FS)
    c_numba.process(x)
    c_scipy = Cochlea(FS, backend="scipy")
    firs = [sps.gammatone(cf, "fir", fs=FS)[0] for cf in c_numba.centre_freqs]
    firs_long = [sps.gammatone(cf, "fir", numtaps=int(0.05 * FS), fs=FS)[0]
                 for cf in c_numba.centre_freqs]
    xt = x.T

    def fir(bank):
        return [sps.oaconvolve(xt, b[None, :], mode="full", axes=1) for b in bank]

    rows = []
    for name, fn in (("cochlea: impep SOS cascade, numba across channels",
                      lambda: c_numba.process(x)),
                     ("cochlea: same cascade, scipy sosfilt per channel",
                      lambda: c_scipy.process(x)),
                     (f"cochlea: scipy FIR gammatone, {len(firs[0])} taps (15 ms), oaconvolve",
                      lambda: fir(firs)),
                     (f"cochlea: scipy FIR gammatone, {len(firs_long[0])} taps (50 ms, long "
                      f"enough for 100 Hz), oaconvolve", lambda: fir(firs_long)),
                     ("cochlea + cues (impep, numba)", lambda: unit.process(x)),
                     ("cochlea + cues (impep, scipy sosfilt)", lambda: unit_s.process(x))):
        med, mn = best(fn, reps)
        rows.append((name, f"{med * 1e3:.3f}", f"{mn * 1e3:.3f}", f"{1 / med:.0f}",
                     f"{1 / med / 40:.1f}×"))
    print("\n### speed per 50 ms stereo buffer (44.1 kHz, 16 channels, one core)\n")
    print(table(["stage", "median ms", "best ms", "buffers/s", "vs 40 Hz"], rows))
    med, _ = best(lambda: unit.process(x), reps)
    print(f"\nlatency from capture to cues: the buffer's last frame → cues {med * 1e3:.2f} ms "
          f"(processing); its first frame → cues {50 + med * 1e3:.1f} ms (Ferreira et al. "
          f"2011: 20–70 ms). Budget: ≤ 2.5 ms per buffer.")
    # the renderer, for the calibration sweep's budget
    r = BinauralRenderer(world_at(30.0, 2.0), FS)
    r.render(0, FS)
    med, _ = best(lambda: r.render(FS, FS), max(3, reps // 50))
    print(f"\nfake renderer: 1 s of binaural audio from one static source in {med * 1e3:.1f} ms "
          f"({1 / med:.0f}× real time)")


def jack_latency(seconds: float, period: int) -> tuple | None:
    """Capture → cues latency through the real driver on a private JACK dummy server: for each
    50 ms buffer, the driver's clock when its cues are ready minus the capture time of its
    last frame. None when jackd is not installed."""
    import os
    import shutil
    import subprocess
    import sys
    import uuid

    if shutil.which("jackd") is None:
        return None
    env = dict(os.environ, JACK_DEFAULT_SERVER=f"impep-bench-{uuid.uuid4().hex[:6]}",
               JACK_NO_START_SERVER="1")
    saved = {k: os.environ.get(k) for k in ("JACK_DEFAULT_SERVER", "JACK_NO_START_SERVER")}
    os.environ.update({k: env[k] for k in saved})
    proc = subprocess.Popen(["jackd", "--no-realtime", "-d", "dummy", "-r", str(FS), "-p",
                             str(period)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 15
        while b"system:capture_1" not in subprocess.run(["jack_lsp"], capture_output=True,
                                                         env=env).stdout:
            if time.monotonic() > deadline or proc.poll() is not None:
                return None
            time.sleep(0.1)
        from impep.drivers.registry import open_audio
        lat = []
        with open_audio("sounddevice://system", block=period, rescan=True) as dev:
            stream = CueStream(dev.samplerate)
            dev.read_block(period)
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                blk = dev.read_block(N)
                stream.push(blk.data, blk.t)
                lat.append(dev.clock.now() - (blk.t + N / FS))
            overruns = dev.stats.overruns
        lat = np.array(lat[5:]) * 1e3
        return (period, len(lat), float(np.median(lat)), float(np.percentile(lat, 95)),
                float(lat.max()), overruns)
    finally:
        sd = sys.modules.get("sounddevice")
        if sd is not None:
            sd._terminate()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if sd is not None:
            sd._initialize()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer buffers and repetitions")
    ap.add_argument("--room-only", action="store_true", help="only the reverberant-room table")
    ap.add_argument("--az-step", type=float, default=10.0,
                    help="the room table's azimuth step (deg; default 10)")
    ap.add_argument("--buffers", type=int, default=12,
                    help="50 ms buffers per condition of the room table (default 12)")
    ap.add_argument("--itd-f-high", type=float, default=None,
                    help="impep's ITD band top (Hz; default the cue settings', 0: the "
                         "cochlea's top, as before the band was widened)")
    ap.add_argument("--rt60", type=float, nargs="+", default=None,
                    help="the room table's RT60s (s; default 0 0.3 0.6 1, quick 0 0.6 1)")
    ap.add_argument("--distances", type=float, nargs="+", default=None,
                    help="the room table's distances (m; default 1 2, quick 2)")
    args = ap.parse_args()
    room_table(args.quick, args.az_step, args.buffers, args.itd_f_high, args.rt60,
               args.distances)
    if args.room_only:
        return
    accuracy(n_buf=6 if args.quick else 21)
    speed(reps=50 if args.quick else 300)
    rows = [r for r in (jack_latency(2.0 if args.quick else 5.0, p) for p in (1024, 256)) if r]
    if rows:
        print("\n### capture → cues latency, real driver on a JACK dummy device (jackd "
              "--no-realtime)\n")
        print(table(["JACK period", "buffers", "median ms", "95th pct ms", "max ms",
                     "overruns"], [(p, n, f"{a:.1f}", f"{b:.1f}", f"{c:.1f}", o)
                                   for p, n, a, b, c, o in rows]))
        print("\n(latency = cues ready − capture of the buffer's last frame: the driver's "
              "period wait plus processing; add the 50 ms buffer for its first frame)")
    else:
        print("\n(jackd not installed: no driver latency measured)")


if __name__ == "__main__":
    main()
