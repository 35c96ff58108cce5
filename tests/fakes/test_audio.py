"""The fake binaural audio: the sphere model, the renderer against it, the device."""

import logging
import math

import numpy as np
import pytest
from scipy import signal as sps

from impep.audition import CueStream, binaural_cues
from impep.drivers.errors import DeviceTimeout
from impep.drivers.registry import open_audio
from impep.fakes.audio import (SPEED_OF_SOUND, BinauralRenderer, FakeAudio, SourceSignal,
                               sphere_response, woodworth_delay)
from impep.fakes.sim.world import Scenario, SceneObject, SimClock, SoundSource, World
from impep.geometry import spherical_to_cartesian

FS = 44100


def world_with(az=30.0, el=0.0, dist=2.0, signal="noise", level=80.0, active=(), pan=0.0,
               objects=(), seed=3, clock=None):
    """A world with one source at (az, el, dist) from the head's cyclopean point."""
    probe = World(Scenario("probe", "", 10.0, 1, 0.0, 0.0, (), ()))
    eye = probe.head.pose("E", 0.0).t
    p = eye + spherical_to_cartesian(dist, math.radians(az), math.radians(el))
    src = SoundSource("s", p, signal=signal, level_db=level, active=tuple(active), seed=seed)
    sc = Scenario("t", "", 10.0, 1, math.radians(pan), 0.0, tuple(objects), (src,))
    return World(sc, clock=clock)


# --------------------------------------------------------------------------------------------
# the rigid sphere (Duda & Martens 1998) against its known limits

A = 0.0875


def test_sphere_is_transparent_at_low_frequency_and_doubles_pressure_facing_the_source():
    H = sphere_response(np.array([0.0, 20.0]), 50.0, 0.3, A)
    np.testing.assert_allclose(np.abs(H), 1.0, atol=5e-3)     # 0.02 dB at 20 Hz
    hf = sphere_response(np.array([20000.0]), 50.0, 0.0, A)
    assert 20 * np.log10(abs(hf[0])) == pytest.approx(6.0, abs=0.1)
    # the bright spot: right behind the sphere the level comes back up above the flanks
    f = np.array([3000.0])
    back, flank = (abs(sphere_response(f, 50.0, math.radians(d), A)[0]) for d in (180, 135))
    assert back > flank


def test_sphere_series_is_continuous_across_the_equator_and_finite_near_the_head():
    # on the equator (θ = 90°) every odd Legendre term vanishes: a series stopped on one
    # small term would end early there
    f = np.fft.rfftfreq(256, 1 / FS)
    on = sphere_response(f, 3.2, math.pi / 2, A)
    off = sphere_response(f, 3.2, math.pi / 2 + 1e-5, A)     # 0.0006°: < 4e-4 change
    np.testing.assert_allclose(on, off, rtol=1e-3)
    # a source almost touching the sphere at low frequency: the Hankel recurrences would
    # overflow without rescaling
    near = sphere_response(f, 1.05 * A, 0.3, A)
    assert np.all(np.isfinite(near)) and abs(near[0]) > 1.0


@pytest.mark.parametrize("deg", [0, 45, 90, 135, 180])
def test_sphere_low_frequency_delay_is_kuhns_three_halves(deg):
    # Kuhn (1977): below ~500 Hz the arrival relative to the centre is −(3a/2c) cos θ
    f = np.array([100.0])
    ph = np.angle(sphere_response(f, 50.0, math.radians(deg), A))[0]
    assert -ph / (2 * np.pi * f[0]) == pytest.approx(-1.5 * A * math.cos(math.radians(deg))
                                                     / SPEED_OF_SOUND, abs=8e-6)


@pytest.mark.parametrize("deg", [20, 60, 150])
def test_sphere_high_frequency_group_delay_is_woodworths_path(deg):
    f = np.linspace(12000.0, 20000.0, 400)
    ph = np.unwrap(np.angle(sphere_response(f, 50.0, math.radians(deg), A)))
    gd = -np.gradient(ph, 2 * np.pi * f).mean()
    assert gd == pytest.approx(woodworth_delay(50.0, math.radians(deg), A), abs=12e-6)


def test_ild_of_the_sphere_grows_as_the_source_comes_closer():
    f = np.array([500.0, 3000.0])
    ild = []
    for r in (0.15, 0.25, 0.5, 1.0, 2.0):
        near = np.abs(sphere_response(f, r, math.radians(20), A))
        far = np.abs(sphere_response(f, r, math.radians(160), A))
        ild.append(20 * np.log10(near / far))
    ild = np.array(ild)
    assert np.all(np.diff(ild, axis=0) < 0)         # closer → larger, at both frequencies
    assert ild[0, 0] - ild[-1, 0] > 5.0              # even at 500 Hz (the proximity effect)


# --------------------------------------------------------------------------------------------
# the renderer against the sphere formulas


def _transfer(world, n=2 * FS):
    r = BinauralRenderer(world, FS, noise_spl=None)
    em = r._scene_emitters[0]
    n0 = FS
    y = r.render(n0, n)
    s = em.signal.segment(n0, n)
    f, Pss = sps.welch(s, FS, nperseg=8192)
    G = np.stack([sps.csd(s, y[:, e], FS, nperseg=8192)[1] / Pss for e in range(2)])
    p_e = world.head.pose("E", 1.0).inverse().apply(em.position(1.0))
    dist, theta = r.head.incidence(p_e)
    return r, f, G, dist, theta


@pytest.mark.parametrize("az,el,dist", [(30.0, 0.0, 2.0), (75.0, 20.0, 0.4),
                                        (140.0, -10.0, 1.0)])
def test_rendered_ears_follow_the_sphere_delay_and_distance(az, el, dist):
    r, f, G, d, theta = _transfer(world_with(az, el, dist))
    band = (f > 200) & (f < 8000)
    for e in range(2):
        model = sphere_response(f, d, theta[e], r.head.radius) / d * \
            np.exp(-2j * np.pi * f * d / SPEED_OF_SOUND)
        db = 20 * np.log10(np.abs(G[e, band]) / np.abs(model[band]))
        assert np.max(np.abs(db)) < 0.5
    # interaural phase → interaural delay, against the model's, per frequency
    got = np.angle(G[0, band] / G[1, band])
    want = np.angle(sphere_response(f[band], d, theta[0], r.head.radius) /
                    sphere_response(f[band], d, theta[1], r.head.radius))
    err_us = np.angle(np.exp(1j * (got - want))) / (2 * np.pi * f[band]) * 1e6
    assert np.max(np.abs(err_us)) < 5.0


def test_rendered_itd_has_the_sign_and_size_of_the_heads_geometry():
    r = BinauralRenderer(world_with(60.0, 0.0, 3.0), FS, noise_spl=None)
    c = binaural_cues(r.render(FS, 2205), FS)
    # source on the left: the left microphone hears it first (τ = t_left − t_right < 0)
    assert c.tau < 0 and np.all(c.ild[c.centre_freqs > 1000] > 0)
    p_e = r.world.head.pose("E", 1.0).inverse().apply(r._scene_emitters[0].position(1.0))
    d, th = r.head.incidence(p_e)
    hf = woodworth_delay(d, th[0], r.head.radius) - woodworth_delay(d, th[1], r.head.radius)
    lf = -1.5 * r.head.radius * (math.cos(th[0]) - math.cos(th[1])) / SPEED_OF_SOUND
    # broadband τ lies between the high-frequency (path) and low-frequency (Kuhn) ITDs
    assert min(hf, lf) - 10e-6 < c.tau < max(hf, lf) + 10e-6


def test_microphones_not_opposite_so_front_back_and_elevation_change_tau():
    tau = {}
    for az, el in ((30, 0), (150, 0), (60, 0), (60, 25)):
        r = BinauralRenderer(world_with(az, el, 2.0), FS, noise_spl=None)
        tau[az, el] = binaural_cues(r.render(FS, 2205), FS).tau
    assert abs(tau[30, 0] - tau[150, 0]) > 20e-6
    assert abs(tau[60, 0] - tau[60, 25]) > 10e-6


def test_level_falls_6_db_per_doubling_of_distance():
    lv = [binaural_cues(BinauralRenderer(world_with(0.0, 0.0, d), FS, noise_spl=None)
                        .render(FS, 4410), FS).level_db for d in (2.0, 4.0)]
    assert lv[0] - lv[1] == pytest.approx(6.02, abs=0.3)


def test_rendered_ild_grows_as_the_source_comes_closer():
    ild = []
    for d in (0.25, 0.5, 1.0, 2.0, 3.0):
        r = BinauralRenderer(world_with(60.0, 0.0, d), FS, noise_spl=None)
        cues = CueStream(FS).push(r.render(FS, 4 * 2205), 1.0)
        ild.append(np.mean([c.ild for c in cues[1:]], axis=0))
    ild = np.array(ild)
    lo = ild[:, 1:4].mean(axis=1)            # 180–400 Hz: only the proximity effect
    assert np.all(np.diff(lo) < 0)
    assert lo[0] - lo[-1] > 3.0
    assert np.mean(ild[0]) - np.mean(ild[-1]) > 3.0


def test_turning_the_head_turns_the_cues():
    ahead = world_with(0.0, 0.0, 2.0)
    c0 = binaural_cues(BinauralRenderer(ahead, FS, noise_spl=None).render(FS, 2205), FS)
    turned = world_with(0.0, 0.0, 2.0, pan=30.0)      # the head looks 30° left
    c1 = binaural_cues(BinauralRenderer(turned, FS, noise_spl=None).render(FS, 2205), FS)
    assert abs(c0.tau) < 3e-6
    assert c1.tau > 100e-6                            # now on the right: left hears it later


# --------------------------------------------------------------------------------------------
# source signals


def test_speech_is_seeded_has_pauses_and_lives_below_4_khz():
    a = SourceSignal("speech", FS, 0.1, seed=5)
    b = SourceSignal("speech", FS, 0.1, seed=5)
    c = SourceSignal("speech", FS, 0.1, seed=6)
    x = a.segment(1000, 3 * FS)
    np.testing.assert_array_equal(x, b.segment(1000, 3 * FS))
    assert not np.allclose(x, c.segment(1000, 3 * FS))
    np.testing.assert_array_equal(a.segment(5000, 300), x[4000:4300])   # random access
    frames = x[: len(x) // 2205 * 2205].reshape(-1, 2205)
    rms = np.sqrt(np.mean(frames ** 2, axis=1))
    assert np.mean(rms < 1e-3) > 0.15 and np.mean(rms > 0.03) > 0.3   # pauses and syllables
    f, p = sps.welch(x, FS, nperseg=2048)
    assert p[f < 4000].sum() > 0.8 * p.sum()


def test_silent_and_inactive_sources_give_no_cues():
    w = world_with(signal="silence")
    r = BinauralRenderer(w, FS)
    assert not binaural_cues(r.render(FS, 2205), FS).active
    w = world_with(active=[(1.0, 1.2)])                  # a noise burst from 1.0 to 1.2 s
    r = BinauralRenderer(w, FS)
    cues = CueStream(FS).push(r.render(int(0.8 * FS), int(0.6 * FS)), 0.8)
    on = [c.active for c in cues]
    assert on[:3] == [False] * 3 and all(on[5:8]) and on[-2:] == [False] * 2


# --------------------------------------------------------------------------------------------
# the device


def test_open_audio_fake_reads_the_stream_paced_by_the_clock():
    w = world_with(clock=SimClock())
    dev = open_audio("fake://", world=w)
    assert isinstance(dev, FakeAudio) and dev.samplerate == FS
    with pytest.raises(DeviceTimeout):
        dev.read_block(2205, timeout=0.05)             # nobody advanced time
    w.clock.advance_to(0.2)
    assert dev.available() == int(0.2 * FS)
    a = dev.read_block(2205)
    b = dev.read_block(2205)
    assert a.t == 0.0 and b.t == pytest.approx(0.05)
    # the stream is a function of time: reading it in other pieces gives the same samples
    w2 = world_with(clock=SimClock())
    dev2 = open_audio("fake://", world=w2, advance_clock=True)
    whole = dev2.read(4410)
    np.testing.assert_array_equal(whole, np.concatenate([a.data, b.data]))
    assert w2.clock.now() == pytest.approx(0.1)
    dev.close()
    dev2.close()


def test_fake_overrun_is_counted_and_logged(caplog):
    w = world_with(clock=SimClock())
    dev = FakeAudio(w, buffer_s=1.0)
    w.clock.advance_to(3.0)
    with caplog.at_level(logging.WARNING, logger="impep.fakes.audio"):
        blk = dev.read_block(441)
    assert dev.stats.overruns == 1 and dev.stats.dropped == pytest.approx(2 * FS, abs=2)
    assert blk.t == pytest.approx(2.0, abs=1 / FS)
    assert any("overrun" in r.getMessage() for r in caplog.records)


def test_fake_refuses_rates_the_fa66_setup_does_not_use_and_bad_speakers():
    with pytest.raises(ValueError, match="44100 or 48000"):
        FakeAudio(World(), samplerate=22050)
    dev = FakeAudio(World(), samplerate=48000)
    assert dev.samplerate == 48000
    with pytest.raises(ValueError, match="3 finite numbers"):
        dev.speaker_position = [0.0, 1.0]
    with pytest.raises(ValueError, match="inside the head"):
        dev.speaker_position = dev.world.head.pose("E").t
    dev.speaker_position = [0.0, 0.0, 0.32]        # Pinho et al.'s near calibration distance
    np.testing.assert_array_equal(dev.speaker_position, [0.0, 0.0, 0.32])


def test_playrec_hears_the_loudspeaker_after_the_acoustic_delay_and_advances_time():
    w = world_with(signal="silence", clock=SimClock())
    dev = FakeAudio(w, noise_spl=None, speaker_position=np.array([0.0, 0.0, 1.5]), buffer_s=5.0)
    w.clock.advance_to(2.0)
    n = FS // 2
    stim = 0.1 * np.random.default_rng(0).standard_normal(n)
    rec = dev.playrec(stim)
    assert rec.shape == (n, 2) and w.clock.now() == pytest.approx(2.5)
    mics = [w.head.pose(m, 2.0).t for m in ("M1", "M2")]
    for e in range(2):
        cc = sps.correlate(rec[:, e], stim, mode="full")
        lag = int(np.argmax(cc)) - (n - 1)
        expected = np.linalg.norm(mics[e] - dev.speaker_position) / SPEED_OF_SOUND * FS
        assert abs(lag - expected) <= 3        # the sphere adds ≤ ~2 samples of its own
    # straight ahead: both ears alike
    c = binaural_cues(rec[4410:8820], FS)
    assert abs(c.tau) < 5e-6
    # the stimulus is on the stream too, at the same place
    dev.read(2 * FS)                                   # the stream up to t = 2 s
    np.testing.assert_allclose(dev.read(n), rec, atol=1e-7)


def test_a_wall_returns_an_echo_at_the_image_sources_delay():
    wall = SceneObject("wall", "plane", np.array([0.0, 0.0, 3.0]), np.array([6.0, 3.0, 0.01]),
                       normal=np.array([0.0, 0.0, -1.0]))
    w = world_with(signal="silence", clock=SimClock(), objects=(wall,))
    dev = FakeAudio(w, noise_spl=None, reflections=True, reflection_gain=0.5,
                    speaker_position=np.array([0.0, 0.0, 1.0]))
    n = FS // 2
    stim = 0.1 * np.random.default_rng(1).standard_normal(n)
    rec = dev.playrec(stim)
    cc = sps.correlate(rec[:, 0], stim, mode="full")[n - 1:]
    mic = w.head.pose("M1", 0.0).t
    image = np.array([0.0, 0.0, 5.0])                  # the speaker mirrored in the wall
    d_direct = np.linalg.norm(mic - dev.speaker_position)
    d_echo = np.linalg.norm(mic - image)
    k_echo = int(round(d_echo / SPEED_OF_SOUND * FS))
    k_direct = int(round(d_direct / SPEED_OF_SOUND * FS))
    # the arrivals are spread over a few samples (fractional delay, the sphere): take the
    # energy of the correlation around each
    echo = np.sqrt(np.sum(cc[k_echo - 20:k_echo + 20] ** 2))
    direct = np.sqrt(np.sum(cc[k_direct - 20:k_direct + 20] ** 2))
    rest = cc.copy()
    rest[:k_direct + 20] = 0.0
    assert abs(int(np.argmax(rest)) - k_echo) <= 2         # the next arrival is the echo
    # 1/r and the reflection coefficient set the echo's height
    assert echo / direct == pytest.approx(0.5 * d_direct / d_echo, rel=0.15)


def test_a_turning_head_is_rendered_smoothly_and_the_same_however_it_is_read():
    def turning():
        w = world_with(0.0, 0.0, 2.0, clock=SimClock())
        w.head.pan_axis.move(0.1, math.radians(40))      # pans 40° left from t = 0.1 s
        return w
    w = turning()
    whole = BinauralRenderer(w, FS, noise_spl=None).render(0, FS)
    r2 = BinauralRenderer(turning(), FS, noise_spl=None)
    parts = np.concatenate([r2.render(i, min(1000, FS - i)) for i in range(0, FS, 1000)])
    np.testing.assert_allclose(parts, whole, atol=1e-12)
    cues = CueStream(FS).push(whole, 0.0)
    taus = np.array([c.tau for c in cues])
    assert np.all(np.diff(taus) >= -2e-6)                # the source drifts to the right
    assert abs(taus[0]) < 3e-6 and taus[-1] > 250e-6
    # cross-faded filter updates: no clicks (second difference stays at the signal's own)
    d2 = np.abs(np.diff(whole[:, 0], 2))
    assert d2.max() < 12 * np.median(d2)


def test_the_cue_search_range_covers_the_heads_largest_itd():
    from impep.audition import DEFAULT_MAX_ITD
    taus = []
    for d, az in ((0.2, 100.0), (0.2, 115.0), (0.5, 110.0), (3.0, 100.0)):
        r = BinauralRenderer(world_with(az, 0.0, d), FS, noise_spl=None)
        c = binaural_cues(r.render(FS, 2205), FS)
        assert c.active
        taus.append(abs(c.tau))
    assert 500e-6 < max(taus) < DEFAULT_MAX_ITD - 50e-6


def test_the_lab_scenario_voice_is_heard_on_the_left_through_open_audio():
    w = World.from_scenario("lab")          # a speaker 10° left, 1.8 m, speech-like
    dev = open_audio("fake://", world=w, advance_clock=True)
    stream = CueStream(dev.samplerate)
    cues = []
    for _ in range(40):                     # 2 s in 50 ms reads
        blk = dev.read_block(2205)
        cues += stream.push(blk.data, blk.t)
    dev.close()
    heard = [c for c in cues if c.active]
    assert len(heard) >= 10
    taus = np.array([c.tau for c in heard])
    # 10° left: τ < 0 by about 75 µs (the model's ITD at 10° is −75 µs at 2 m)
    assert np.median(taus) == pytest.approx(-75e-6, abs=25e-6)
    assert w.clock.now() == pytest.approx(2.0)


# --------------------------------------------------------------------------------------------
# static spans: one filter pair and one FFT convolution, the same sound as hop by hop


def _speaker_world(clock=None):
    return world_with(signal="silence", clock=clock or SimClock())


def test_a_static_span_sounds_as_the_hop_by_hop_path_and_repeats_bit_for_bit():
    stim = 0.1 * np.random.default_rng(4).standard_normal(FS)
    outs = {}
    for static in (True, False):
        w = world_with(70.0, 10.0, 1.5, clock=SimClock())       # a noise source too
        w.head.pan_axis.set_position(0.0, math.radians(-20))
        r = BinauralRenderer(w, FS)
        r.static_spans = static
        r.add_transient(1000, stim, np.array([0.3, 0.1, 0.5]), 94.0)
        outs[static] = r.render(500, FS + 2000)
        again = r.render(500, FS + 2000)
        np.testing.assert_array_equal(again, outs[static])      # the same call, the same bits
    assert np.max(np.abs(outs[True])) > 0.01
    np.testing.assert_allclose(outs[True], outs[False], rtol=0, atol=1e-12)


def test_static_spans_are_the_same_in_a_fresh_renderer_whatever_came_before():
    """What a resumed calibration sweep relies on: a playback at the same sample index and
    pose records the same bits in a new process, with no history of earlier playbacks."""
    def record(history: bool) -> np.ndarray:
        w = _speaker_world()
        dev = FakeAudio(w, speaker_position=np.array([0.0, 0.0, 0.32]), buffer_s=5.0)
        rng = np.random.default_rng(8)
        if history:
            for k in range(3):                         # earlier measurements, 2 s apart
                w.clock.advance_to(2.0 * k)
                dev.playrec(0.1 * rng.standard_normal(FS))
        w.clock.advance_to(6.0)
        return dev.playrec(0.1 * np.random.default_rng(9).standard_normal(FS))
    np.testing.assert_array_equal(record(True), record(False))


def test_a_head_moving_during_the_span_is_rendered_hop_by_hop():
    stim = 0.1 * np.random.default_rng(5).standard_normal(FS // 2)
    outs = []
    for static in (True, False):
        w = _speaker_world()
        w.head.pan_axis.move(0.2, math.radians(30))       # turns while the speaker plays
        r = BinauralRenderer(w, FS, noise_spl=None)
        r.static_spans = static
        r.add_transient(0, stim, np.array([0.0, 0.0, 1.0]), 94.0)
        outs.append(r.render(0, FS // 2))
    np.testing.assert_array_equal(outs[0], outs[1])     # motion seen: the general path
    # and the turn is heard: the interaural level moves while the head turns
    lv = [10 * np.log10(np.mean(outs[0][a:a + 2205] ** 2, axis=0)) for a in (0, FS // 2 - 2205)]
    assert abs((lv[1][0] - lv[1][1]) - (lv[0][0] - lv[0][1])) > 1.0


def test_a_turning_head_is_each_hop_through_its_filters_cross_faded():
    """The batched FFT convolution of a moving span against the model written out directly:
    per hop, the signal through the filter pair at the hop's centre (np.convolve), faded in
    over the hop from the previous hop's pair; spans cut anywhere give the same samples."""
    stim = 0.1 * np.random.default_rng(7).standard_normal(FS // 4)
    w = _speaker_world()
    w.head.pan_axis.move(0.0, math.radians(25))               # turning all through
    r = BinauralRenderer(w, FS, noise_spl=None)
    r.add_transient(0, stim, np.array([0.4, 0.0, 1.2]), 94.0)
    em = r._transient[0][2]
    n0, n = 3000, 2400                                        # hops cut at both ends
    got = r.render(n0, n)
    H, L = r.hop, r.n_fir
    want = np.zeros((n, 2))
    for s in range((n0 // H) * H, n0 + n, H):
        pair = r.ear_filters(em.position(0.0), (s + H / 2) / FS)
        before = r.ear_filters(em.position(0.0), (s - H / 2) / FS)
        a, b = max(s, n0), min(s + H, n0 + n)
        ramp = (np.arange(a, b) - s + 0.5) / H
        for e in range(2):
            def through(f):
                seg = em.signal.segment(a - f.delay - L + 1, b - a + L - 1)
                return np.convolve(seg, f.fir, mode="valid")
            y_new, y_old = through(pair[e]), through(before[e])
            y = y_new if pair is before else y_old + (y_new - y_old) * ramp
            want[a - n0:b - n0, e] = em.gain * y
    assert np.max(np.abs(want)) > 1e-3
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12 * np.max(np.abs(want)))
    parts = np.concatenate([r.render(n0, 700), r.render(n0 + 700, n - 700)])
    np.testing.assert_allclose(parts, got, rtol=0, atol=1e-12 * np.max(np.abs(want)))


@pytest.mark.parametrize("dist", [0.32, 3.2, 60.0])
def test_an_emission_is_heard_exactly_as_long_as_it_can_reach_the_microphones(dist):
    """Finished emissions are skipped, never one that is still in flight (a far speaker's
    sound arrives long after it stopped)."""
    n = FS // 4
    stim = 0.1 * np.random.default_rng(6).standard_normal(n)
    w = _speaker_world()
    r = BinauralRenderer(w, FS, noise_spl=None)
    r.add_transient(0, stim, np.array([0.0, 0.0, dist]), 94.0)
    em = r._transient[0][2]
    delay = int(dist / SPEED_OF_SOUND * FS)
    whole = r.render(0, n + delay + 2000)
    heard = np.flatnonzero(np.abs(whole).max(axis=1) > 1e-6 * np.abs(whole).max())
    assert abs(heard[0] - delay) < 80 and abs(heard[-1] - (n + delay)) < 300
    # chunk by chunk: a chunk the sound cannot reach is skipped, the rest sounds the same
    chunks, skipped = [], 0
    for a in range(0, len(whole), 3000):
        m = min(3000, len(whole) - a)
        skipped += not r._may_reach(em, a, m)
        chunks.append(r.render(a, m))
    np.testing.assert_allclose(np.concatenate(chunks), whole, rtol=0, atol=1e-12)
    late = r.render(n + delay + 2000, 3000)
    assert not r._may_reach(em, n + delay + 2000, 3000) and not np.any(late)
    if delay > 3500:                       # the first chunk ends before the sound arrives
        assert skipped >= 1 and not r._may_reach(em, 0, 3000)


def test_the_renderers_sphere_grid_is_within_a_thousandth_of_the_series():
    from impep.fakes.sim.binaural_render import BinauralRenderer
    r = BinauralRenderer(World.from_scenario("empty"))
    rng = np.random.default_rng(1)
    for _ in range(100):
        dist = math.exp(rng.uniform(math.log(0.3), math.log(4.0)))
        theta = rng.uniform(0.0, math.pi)
        exact = sphere_response(r._freqs, dist, theta, r.head.radius)
        got = r.sphere_at(dist, theta)
        assert np.max(np.abs(got - exact) / np.abs(exact)) < 1e-3
