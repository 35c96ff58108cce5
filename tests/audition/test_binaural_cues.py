"""Binaural cues on signals with known interaural time and level differences."""

import math

import numpy as np
import pytest
from scipy import signal as sps

from impep.audition import DEFAULT_MAX_ITD, CueStream, binaural_cues

FS = 44100.0
N = 2205  # 50 ms


def delay(x: np.ndarray, d: float) -> np.ndarray:
    """``x`` delayed by ``d`` seconds (fractional, by the FFT's phase)."""
    n = len(x)
    X = np.fft.rfft(x, 2 * n)
    f = np.fft.rfftfreq(2 * n, 1 / FS)
    return np.fft.irfft(X * np.exp(-2j * np.pi * f * d), 2 * n)[:n]


def pair(itd: float, gain_l: float = 1.0, gain_r: float = 1.0, snr_db: float | None = None,
         seed: int = 0, n: int = N) -> np.ndarray:
    """Broadband noise reaching the left ear ``itd`` s after the right one (itd < 0: before),
    with independent noise at ``snr_db``."""
    rng = np.random.default_rng(seed)
    s = rng.standard_normal(n + 2000)
    base = 1e-3
    left = gain_l * delay(s, base + max(itd, 0.0))[1000:1000 + n]
    right = gain_r * delay(s, base + max(-itd, 0.0))[1000:1000 + n]
    x = 0.05 * np.stack([left, right], axis=1)
    if snr_db is not None:
        sig = np.sqrt(np.mean(x ** 2, axis=0))
        x = x + rng.standard_normal(x.shape) * sig * 10 ** (-snr_db / 20)
    return x


@pytest.mark.parametrize("itd", [-5e-4, -2.3e-4, -3.1e-5, 0.0, 1.7e-5, 1.2e-4, 4.4e-4])
def test_tau_is_left_minus_right_within_two_microseconds(itd):
    c = binaural_cues(pair(itd), FS)
    assert c.active
    assert c.tau == pytest.approx(itd, abs=2e-6)
    if itd > 0:            # the left ear hears it later: τ > 0
        assert c.tau > 0


def test_tau_within_20_us_at_20_db_snr():
    errs = [binaural_cues(pair(itd, snr_db=20.0, seed=k), FS).tau - itd
            for k, itd in enumerate(np.linspace(-5e-4, 5e-4, 15))]
    assert np.max(np.abs(errs)) < 20e-6


def test_ild_is_left_minus_right_in_db_per_channel():
    c = binaural_cues(pair(0.0, gain_l=2.0, gain_r=1.0), FS)
    assert c.ild.shape == c.centre_freqs.shape == (16,)
    np.testing.assert_allclose(c.ild, 20 * math.log10(2.0), atol=1e-6)
    # with a time difference, a cochlea started from silence rings in differently in the
    # two ears for the first few ms of each channel; on a stream (state carried) it is gone
    x = pair(2e-4, gain_l=1.0, gain_r=10 ** (9 / 20), n=8 * N)
    cues = CueStream(FS).push(x, 0.0)[1:]
    for c in cues:
        np.testing.assert_allclose(c.ild, -9.0, atol=0.25)
        assert c.tau == pytest.approx(2e-4, abs=2e-6)


def test_frequency_dependent_ild_follows_the_filter():
    x = pair(0.0)
    b, a = sps.butter(2, 2000.0 / (FS / 2), btype="low")
    x[:, 1] = sps.lfilter(b, a, x[:, 1])         # the right ear loses the highs
    c = binaural_cues(x, FS)
    _, h = sps.freqz(b, a, worN=c.centre_freqs, fs=FS)
    expected = -20 * np.log10(np.abs(h))
    hi = c.centre_freqs > 3000
    assert np.all(np.diff(c.ild[hi]) > 0)
    np.testing.assert_allclose(c.ild[hi], expected[hi], atol=2.0)
    assert np.all(np.abs(c.ild[c.centre_freqs < 700]) < 0.5)


def test_silence_and_incoherent_noise_give_no_cues():
    rng = np.random.default_rng(1)
    quiet = binaural_cues(1e-5 * rng.standard_normal((N, 2)), FS)
    assert not quiet.active and math.isnan(quiet.tau)
    diffuse = binaural_cues(0.05 * rng.standard_normal((N, 2)), FS)
    assert not diffuse.active and not diffuse.reliable.any()
    assert np.all(diffuse.coherence < 0.85)
    direct = binaural_cues(pair(2e-4), FS)
    assert direct.active and np.all(direct.coherence > 0.9)


def test_coherence_gating_keeps_tau_from_the_reliable_band():
    # a coherent source above 1 kHz, independent noise (twice as strong) below 500 Hz
    rng = np.random.default_rng(4)
    x = pair(-3e-4, seed=4)
    b, a = sps.butter(4, 1000.0 / (FS / 2), btype="high")
    x = sps.lfilter(b, a, x, axis=0)
    bl, al = sps.butter(4, 500.0 / (FS / 2), btype="low")
    x = x + 2.0 * sps.lfilter(bl, al, 0.05 * rng.standard_normal(x.shape), axis=0)
    c = binaural_cues(x, FS)
    assert c.active
    assert not c.reliable[c.centre_freqs < 300].any()
    assert c.reliable[c.centre_freqs > 2000].all()
    assert c.tau == pytest.approx(-3e-4, abs=5e-6)


def test_search_stays_within_the_heads_largest_itd():
    c = binaural_cues(pair(2e-3), FS)     # no head gives 2 ms
    assert not c.active or abs(c.tau) <= DEFAULT_MAX_ITD + 1 / FS


def test_stream_in_odd_pieces_equals_50_ms_buffers():
    x = np.concatenate([pair(1e-4, seed=k) for k in range(4)])
    ref = CueStream(FS)
    want = ref.push(x, t=10.0)
    assert len(want) == 4
    s = CueStream(FS)
    got, t, i = [], 10.0, 0
    for n in (100, 3000, 1, 2999, 2720):
        got += s.push(x[i:i + n], t + i / FS)
        i += n
    assert len(got) == 4
    for g, w in zip(got, want):
        assert g.t == pytest.approx(w.t)
        assert g.tau == pytest.approx(w.tau, abs=1e-12)
        np.testing.assert_allclose(g.ild, w.ild, atol=1e-9)
    assert [round(c.t - 10.0, 6) for c in got] == [0.0, 0.05, 0.1, 0.15]


def test_stream_drops_the_partial_buffer_at_a_time_gap():
    s = CueStream(FS)
    x = pair(0.0, n=3000)
    assert len(s.push(x, 0.0)) == 1
    out = s.push(x, 1.0)                   # 0.93 s of frames lost upstream
    assert s.gaps == 1
    assert len(out) == 1 and out[0].t == pytest.approx(1.0)


def test_bad_input_says_what_to_fix():
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        binaural_cues(np.zeros((N, 1)), FS)
    with pytest.raises(ValueError, match="too short"):
        binaural_cues(np.zeros((20, 2)), FS)
    with pytest.raises(ValueError, match="NaN"):
        binaural_cues(np.full((N, 2), np.nan), FS)
    with pytest.raises(TypeError, match="unknown option"):
        binaural_cues(pair(0.0), FS, windw=3)
    with pytest.raises(ValueError, match="c0"):
        binaural_cues(pair(0.0), FS, c0=1.5)


def test_cue_instants_keep_the_coherent_part_of_a_buffer():
    # first 20 ms: independent noise in each ear (+10 dB left); last 30 ms: a source with a
    # known ITD and −6 dB ILD. Only the source's instants are selected and give the cues.
    rng = np.random.default_rng(8)
    x = pair(-2.5e-4, gain_l=0.5, gain_r=1.0, seed=8)
    k = 882
    x[:k] = 0.05 * rng.standard_normal((k, 2)) * np.array([10 ** 0.5, 1.0])
    c = binaural_cues(x, FS)
    assert c.selected.shape == (16, 5)
    hi = c.centre_freqs > 2500                 # channels timed per 10 ms instant
    assert not c.selected[hi, :2].any() and c.selected[hi, 3:].all()
    assert c.tau == pytest.approx(-2.5e-4, abs=3e-6)
    np.testing.assert_allclose(c.ild[hi], -6.02, atol=0.5)


def test_an_echo_from_elsewhere_does_not_pull_tau_far():
    # the direct sound at −300 µs, an echo 15 ms later from the other side, −6 dB
    rng = np.random.default_rng(9)
    s = rng.standard_normal(N + 4000)
    left = delay(s, 1e-3 + 3e-4) + 0.5 * delay(s, 1e-3 + 15e-3)
    right = delay(s, 1e-3) + 0.5 * delay(s, 1e-3 + 15e-3 + 2e-4)
    x = 0.05 * np.stack([left, right], axis=1)[2000:2000 + N]
    c = binaural_cues(x, FS)
    assert c.active
    assert c.tau == pytest.approx(3e-4, abs=10e-6)


def _with_reflection(itd_direct, itd_refl, gain, lag, seed, n):
    """Stationary noise from the right, and a copy of it ``lag`` s later with its own ITD
    and ``gain`` (in amplitude): a direct sound and one reflection, at 20 dB SNR."""
    rng = np.random.default_rng(seed)
    s = rng.standard_normal(n + 4000)

    def ear(d_direct, d_refl):
        return delay(s, 1e-3 + d_direct) + gain * delay(s, 1e-3 + lag + d_refl)

    x = 0.05 * np.stack([ear(max(itd_direct, 0), max(itd_refl, 0)),
                         ear(max(-itd_direct, 0), max(-itd_refl, 0))], axis=1)[3000:3000 + n]
    return x + 0.005 * rng.standard_normal(x.shape)


@pytest.mark.parametrize("seed", range(4))
def test_a_reflection_as_strong_as_the_direct_sound_is_told_apart_by_its_lag(seed):
    # two microphones 15 cm apart, the direct sound at 76 µs and, 12 ms later, a reflection
    # 5 % stronger at 25 µs (about the lab's wall behind a source 2 m away at -10°): two
    # correlation peaks whose heights tie, the reflection's a little higher. The precedence
    # test takes the one that leads; without it (lead_ratio 1) the stream settles on the
    # reflection. 10 µs: the peaks are 51 µs apart
    from impep.audition import CueSettings

    x = _with_reflection(76e-6, 25e-6, 1.05, 12e-3, seed, 12 * N)
    pair_mics = {"mic_spacing": 0.15, "head_radius": 0.0}

    def settled(**opts):
        cues = CueStream(FS, settings=CueSettings(**pair_mics, **opts)).push(x, 0.0)
        return np.median([c.tau for c in cues[4:]])

    assert settled() == pytest.approx(76e-6, abs=10e-6)
    assert settled(lead_ratio=1.0) == pytest.approx(25e-6, abs=10e-6)


def test_a_clearly_stronger_later_peak_keeps_its_place():
    # the same pair, the reflection 6 dB stronger than the direct sound: the lead does not
    # outvote a peak that much higher (the test decides near-ties only)
    from impep.audition import CueSettings

    x = _with_reflection(76e-6, 25e-6, 2.0, 12e-3, 0, 12 * N)
    cues = CueStream(FS, settings=CueSettings(mic_spacing=0.15, head_radius=0.0)).push(x, 0.0)
    assert np.median([c.tau for c in cues[4:]]) == pytest.approx(25e-6, abs=10e-6)
    with pytest.raises(ValueError, match="lead_ratio"):
        CueStream(FS, settings=CueSettings(lead_ratio=0.0))


def test_silence_before_a_sound_leaves_the_precedence_test_finite():
    # digital silence, then noise at 200 µs: the units' powers are 0 then rise; the signed
    # rise of a silent unit over a silent one is 0, not 0/0 (which once chose a peak at
    # random)
    import warnings

    x = pair(2e-4, n=int(FS))
    x[:20000] = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        c = binaural_cues(x, FS)
        cues = CueStream(FS).push(x, 0.0)
    assert c.tau == pytest.approx(2e-4, abs=3e-6)
    assert cues[-1].tau == pytest.approx(2e-4, abs=3e-6)


def test_a_one_second_calibration_recording_gives_its_cues_the_same_every_call():
    """The binaural sweep's case: a 1 s block in one call, five 200 ms instants,
    through the in-place instant layout; a reused unit after reset gives the same bits."""
    from impep.audition import BinauralUnit

    x = pair(-2.7e-4, gain_l=10 ** (4 / 20), gain_r=1.0, snr_db=30.0, n=int(FS))
    c = binaural_cues(x, FS)
    assert c.active and c.selected.shape == (16, 5)
    assert c.tau == pytest.approx(-2.7e-4, abs=3e-6)
    np.testing.assert_allclose(c.ild[c.centre_freqs > 300], 4.0, atol=0.3)
    assert np.all(c.coherence > 0.95)
    again = binaural_cues(x, FS)
    unit = BinauralUnit(FS)
    unit.process(pair(1e-4, n=int(FS), seed=9))          # some other history first
    unit.reset()
    reused = unit.process(x)
    for other in (again, reused):
        assert other.tau == c.tau
        for name in ("ild", "coherence", "selected"):
            np.testing.assert_array_equal(getattr(other, name), getattr(c, name))


def test_two_threads_give_the_same_cues_and_a_bad_count_is_refused():
    from impep.audition import BinauralUnit

    x = pair(1.3e-4, gain_l=1.0, gain_r=2.0, snr_db=20.0, n=int(FS), seed=4)
    one, two = binaural_cues(x, FS), binaural_cues(x, FS, threads=2)
    assert two.active and two.tau == one.tau
    for name in ("ild", "coherence", "selected"):
        np.testing.assert_array_equal(getattr(two, name), getattr(one, name))
    with pytest.raises(ValueError, match="threads must be 1 or 2"):
        BinauralUnit(FS, threads=0)


# --------------------------------------------------------------------------------------------
# in a reverberant room (the simulated lab), and with a moving head


def _room_stream(az, rt60, signal, seed, snr_db=20.0, dist=2.0, n_buf=20):
    """(τ of every buffer of a CueStream in the room, τ of the same source in the free field
    without noise: the estimator's own answer where nothing disturbs it)."""
    from dataclasses import replace

    from impep.fakes.audio import BinauralRenderer
    from impep.fakes.sim.room import Room
    from impep.fakes.sim.world import Scenario, SoundSource, World
    from impep.geometry import spherical_to_cartesian

    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    p = probe.head.pose("E", 0.0).t + spherical_to_cartesian(dist, math.radians(az), 0.0)
    src = SoundSource("s", p, signal=signal, level_db=80.0, seed=seed)
    free = World(Scenario("t", "", 10.0, 1, 0.0, 0.0, (), (src,)))
    room = Room.build([7.0, 3.0, 8.0], [3.5, 1.2, 4.0], rt60=rt60)
    spl = 80.0 - 20 * math.log10(dist)              # the direct sound at the head
    x = BinauralRenderer(World(replace(free.scenario, room=room)), FS,
                         noise_spl=spl - snr_db).render(int(FS), n_buf * N)
    ref = BinauralRenderer(free, FS, noise_spl=None).render(int(FS), n_buf * N)
    taus = np.array([c.tau for c in CueStream(FS).push(x, 1.0)])
    truth = np.nanmedian([c.tau for c in CueStream(FS).push(ref, 1.0)])
    return taus, truth


@pytest.mark.parametrize("az, rt60, signal, seed, snr, tol", [
    (40.0, 0.6, "noise", 3, 20.0, 20e-6),
    (80.0, 0.6, "noise", 3, 20.0, 20e-6),
    (30.0, 1.0, "noise", 3, 20.0, 20e-6),
    (80.0, 1.0, "noise", 3, 20.0, 20e-6),
    (-60.0, 1.0, "noise", 5, 5.0, 40e-6),
    (50.0, 0.6, "speech", 3, 20.0, 40e-6),
    (20.0, 1.0, "speech", 3, 20.0, 40e-6),
    (-70.0, 1.0, "speech", 3, 5.0, 40e-6),
])
def test_the_itd_holds_in_a_reverberant_room(az, rt60, signal, seed, snr, tol):
    # 2 m: beyond the lab's critical distance (0.7-1 m) the reverberation carries more
    # energy than the direct sound. The bounds are the goals for the worst
    # azimuth's median (20 µs broadband, 40 µs speech-like and at 5 dB SNR); on these
    # seeded cases the median is within them with room to spare (a few µs, see
    # benchmarks/bench_audition.py), so the bound is the goal itself. RT60 1 s, 80°: the
    # case the diffuse field's coherence pulled hundreds of µs towards 0 before it was
    # whitened out
    taus, truth = _room_stream(az, rt60, signal, seed, snr_db=snr)
    assert np.isfinite(taus).mean() > 0.5
    assert abs(np.nanmedian(taus) - truth) < tol


@pytest.mark.parametrize("az, rt60", [(10.0, 0.6), (-10.0, 1.0)])
def test_the_itd_near_the_median_plane_holds_in_a_room(az, rt60):
    # near the median plane the floor's and ceiling's reflections arrive with the source's
    # azimuth and a smaller ITD, a sample or two from the direct sound's: on the cochlea's
    # band their peaks merge and τ is pulled 15-20 µs towards 0; on the wide band (to
    # 16 kHz) it is not. 8 µs: the goal's 20 µs would not tell the two apart
    taus, truth = _room_stream(az, rt60, "noise", 3)
    assert np.isfinite(taus).mean() > 0.5
    assert abs(np.nanmedian(taus) - truth) < 8e-6


def test_the_wide_itd_band_is_for_the_median_plane_or_a_headless_pair():
    from impep.audition import BinauralUnit, CueSettings

    head = BinauralUnit(FS)
    assert head.itd_band(50e-6)[1] == pytest.approx(16000.0, abs=50.0)
    assert head.itd_band(300e-6)[1] < 10000.0          # lateral: the head shadows the far ear
    pair = BinauralUnit(FS, settings=CueSettings(head_radius=0.0))
    assert pair.itd_band(300e-6)[1] > 0.9 * FS / 2
    off = BinauralUnit(FS, settings=CueSettings(itd_f_high=0.0))
    assert off.itd_band(0.0) == off.itd_band(300e-6)
    with pytest.raises(ValueError, match="itd_f_high"):
        BinauralUnit(FS, settings=CueSettings(itd_wide_below=-1.0))


def test_a_moving_head_does_not_bias_the_itd():
    # the head pans 0 → 30° at 20°/s in the free field, the source 2 m ahead: told the head
    # moves, the stream integrates no buffer with those before it and follows τ as a fresh
    # unit per buffer does (within 3 µs on average); integrating across the motion instead
    # lags behind the turning head
    from impep.fakes.audio import BinauralRenderer
    from impep.fakes.sim.world import Scenario, SoundSource, World
    from impep.geometry import spherical_to_cartesian

    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    p = probe.head.pose("E", 0.0).t + spherical_to_cartesian(2.0, 0.0, 0.0)
    w = World(Scenario("t", "", 10.0, 1, 0.0, 0.0, (), (SoundSource("s", p, signal="noise",
                                                                    level_db=80.0, seed=4),)))
    axis = w.head.pan_axis
    axis.speed = math.radians(20.0)
    axis.move(0.5, math.radians(30.0))
    x = BinauralRenderer(w, FS, noise_spl=40.0).render(0, int(2.0 * FS))

    def moving(t0, t1):
        return any(s.t0 <= t1 and s.t1 >= t0 for s in axis.segments)

    told = CueStream(FS, motion=moving).push(x, 0.0)
    blind = CueStream(FS).push(x, 0.0)
    fresh = [binaural_cues(x[k * N:(k + 1) * N], FS) for k in range(len(told))]
    during = [k for k, c in enumerate(told) if moving(c.t, c.t + N / FS) and c.t > 0.6]
    assert len(during) > 10
    d_told = np.mean([told[k].tau - fresh[k].tau for k in during])
    d_blind = np.mean([blind[k].tau - fresh[k].tau for k in during])
    assert abs(d_told) < 3e-6
    assert abs(d_blind) > 10e-6


def test_the_diffuse_coherence_is_the_renderers_average_over_directions():
    # two computations of one quantity: Rafaely's series for a plane wave on the rigid
    # sphere, and the fake's mean of the sphere's response over 2,000 directions of a source
    # 3 m away on its 1° grid of incidence. 0.1: the finite distance and the grids (the two
    # agree within 0.03 above 500 Hz, where the coherence has fallen)
    from impep.audition import diffuse_coherence
    from impep.fakes.audio import BinauralRenderer
    from impep.fakes.sim.room import Room
    from impep.fakes.sim.world import Scenario, World

    room = Room.build([7.0, 3.0, 8.0], [3.5, 1.2, 4.0], rt60=0.5)
    r = BinauralRenderer(World(Scenario("t", "", 10.0, 1, 0.0, 0.0, (), (), room=room)), FS,
                         noise_spl=None)
    dif = r._room_diffuse()
    spacing = float(np.linalg.norm(r.head.mics[0] - r.head.mics[1]))
    f = dif.freqs[(dif.freqs >= 150.0) & (dif.freqs <= 8000.0)]
    ours = diffuse_coherence(f, spacing, r.head.radius)
    theirs = np.interp(f, dif.freqs, dif.coherence)
    assert np.max(np.abs(ours - theirs)) < 0.1
    assert np.max(np.abs(ours - theirs)[f > 500.0]) < 0.03
    assert ours[0] > 0.85 and np.all(np.abs(ours[f > 1000.0]) < 0.15)
    # two free-field microphones: sin(kd)/(kd)
    np.testing.assert_allclose(diffuse_coherence(np.array([500.0]), 0.15, 0.0),
                               np.sinc(2 * 500.0 * 0.15 / 343.0))
    with pytest.raises(ValueError, match="cannot both sit on a sphere"):
        diffuse_coherence(f, 0.2, 0.05)


def test_the_ild_in_a_room_is_the_direct_sounds():
    # a source 1 m away at 60° in the lab's room (RT60 0.5 s, about at its critical
    # distance): the channels' energy ratios over a buffer hold the diffuse tail, whose ILD
    # is 0 dB, and come out about 4 dB short of the free field's above 1 kHz; corrected for
    # the diffuse field they are within 1.5 dB on average (the early reflections, which the
    # correction cannot take out, comb the channels by ±1-2 dB each)
    from impep.fakes.audio import BinauralRenderer
    from impep.fakes.sim.room import Room
    from impep.fakes.sim.world import Scenario, SoundSource, World
    from impep.geometry import spherical_to_cartesian

    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    p = probe.head.pose("E", 0.0).t + spherical_to_cartesian(1.0, math.radians(60.0), 0.0)
    src = SoundSource("s", p, signal="noise", level_db=80.0, seed=2)
    room = Room.build([7.0, 3.0, 8.0], [3.5, 1.2, 4.0], rt60=0.5)
    free = BinauralRenderer(World(Scenario("f", "", 10.0, 1, 0.0, 0.0, (), (src,))), FS,
                            noise_spl=None).render(int(FS), int(FS))
    x = BinauralRenderer(World(Scenario("r", "", 10.0, 1, 0.0, 0.0, (), (src,), room=room)),
                         FS, noise_spl=None).render(int(FS), int(FS))
    ref = binaural_cues(free, FS)
    hi = ref.centre_freqs > 1000.0
    got = binaural_cues(x, FS)
    stream = CueStream(FS).push(x, 0.0)[-1]
    raw = CueStream(FS)
    raw.unit.DIRECT_SHARE = math.inf         # no correction: the plain energy ratios
    raw = raw.push(x, 0.0)[-1]
    assert np.mean(ref.ild[hi] - raw.ild[hi]) > 2.5
    assert abs(np.mean(ref.ild[hi] - got.ild[hi])) < 1.5
    assert abs(np.mean(ref.ild[hi] - stream.ild[hi])) < 1.5
