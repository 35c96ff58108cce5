"""The gammatone filterbank: centre frequencies, gains, bandwidths, state across buffers."""

import numpy as np
import pytest
from scipy import signal as sps

from impep.audition import Cochlea, erb, erb_number, erb_space, gammatone_sos

FS = 44100.0


def test_default_channels_are_16_erb_spaced_from_100_hz_to_8_khz():
    c = Cochlea(FS)
    cf = c.centre_freqs
    assert cf.shape == (16,)
    assert cf[0] == pytest.approx(100.0) and cf[-1] == pytest.approx(8000.0)
    steps = np.diff(erb_number(cf))
    np.testing.assert_allclose(steps, steps[0], rtol=1e-9)
    assert np.all(np.diff(cf) > 0)
    # Glasberg & Moore's ERB: 24.7 Hz at 0 Hz, 132.6 Hz at 1 kHz
    assert erb(1000.0) == pytest.approx(132.639, rel=1e-4)


def test_unit_gain_at_centre_and_equivalent_bandwidth_equal_to_erb():
    c = Cochlea(FS)
    f = np.linspace(1.0, FS / 2 - 1, 100_000)
    H = np.abs(c.frequency_response(f)) ** 2
    at_cf = np.abs(np.diag(c.frequency_response(c.centre_freqs)))
    np.testing.assert_allclose(at_cf, 1.0, atol=1e-9)
    peaks = f[np.argmax(H, axis=1)]
    np.testing.assert_allclose(peaks, c.centre_freqs, rtol=0.005)
    ebw = np.trapezoid(H, f, axis=1)
    np.testing.assert_allclose(ebw, erb(c.centre_freqs), rtol=0.01)


@pytest.mark.parametrize("cf", [100.0, 1000.0, 5000.0])
def test_matches_scipys_fir_gammatone_in_the_passband(cf):
    b, _ = sps.gammatone(cf, "fir", numtaps=int(0.1 * FS), fs=FS)   # long enough for 100 Hz
    f = cf + erb(cf) * np.linspace(-2, 2, 41)
    _, h_fir = sps.freqz(b, worN=f, fs=FS)
    _, h_fir0 = sps.freqz(b, worN=[cf], fs=FS)
    _, h = sps.sosfreqz(gammatone_sos(cf, FS), worN=f, fs=FS)
    db = 20 * np.log10(np.abs(h))
    db_fir = 20 * np.log10(np.abs(h_fir) / np.abs(h_fir0))
    np.testing.assert_allclose(db, db_fir, atol=0.5)


def test_stable_at_low_frequency_where_scipys_iir_is_not():
    sos = gammatone_sos(50.0, FS)
    poles = np.concatenate([np.roots(s[3:]) for s in sos])
    assert np.all(np.abs(poles) < 1.0)
    x = np.zeros(int(FS))
    x[0] = 1.0
    y = sps.sosfilt(sos, x)
    assert np.all(np.isfinite(y)) and np.max(np.abs(y[-1000:])) < 1e-6 * np.max(np.abs(y))


def test_state_carries_across_buffers_and_backends_agree():
    x = np.random.default_rng(0).standard_normal((5000, 2))
    whole = Cochlea(FS).process(x)
    for backend in ("numba", "scipy"):
        c = Cochlea(FS, backend=backend)
        parts = np.concatenate([c.process(x[:1234]), c.process(x[1234:3000]),
                                c.process(x[3000:])], axis=-1)
        np.testing.assert_allclose(parts, whole, rtol=1e-10, atol=1e-12)
    c = Cochlea(FS)
    c.process(x)
    c.reset()
    np.testing.assert_allclose(c.process(x), whole, atol=1e-12)


def test_channels_select_their_band():
    c = Cochlea(FS)
    t = np.arange(int(0.2 * FS)) / FS
    tone = np.sin(2 * np.pi * 1000.0 * t)
    y = c.process(np.stack([tone, tone], axis=1))[:, 0, 4000:]
    rms = np.sqrt(np.mean(y ** 2, axis=1))
    k = int(np.argmin(np.abs(c.centre_freqs - 1000.0)))
    assert int(np.argmax(rms)) == k
    assert rms[0] < 0.01 * rms[k] and rms[-1] < 0.01 * rms[k]


def test_bad_settings_say_what_to_fix():
    with pytest.raises(ValueError, match="half the sample rate"):
        Cochlea(16000.0, f_high=8000.0)
    with pytest.raises(ValueError, match="f_low < f_high"):
        erb_space(500.0, 100.0)
    with pytest.raises(ValueError, match=r"\(n, 2\)"):
        Cochlea(FS).process(np.zeros((100, 3)))
    with pytest.raises(ValueError, match="backend"):
        Cochlea(FS, backend="cuda")


@pytest.mark.parametrize("backend", ["numba", "scipy"])
@pytest.mark.parametrize("n,instants,sub", [(44100, 5, 8820), (2205, 5, 441), (1000, 3, 334)])
def test_instants_are_the_buffer_cut_and_zero_padded_with_the_state_carried(backend, n,
                                                                           instants, sub):
    x = np.random.default_rng(2).standard_normal((2 * n, 2))
    whole = Cochlea(FS, backend=backend).process(x)
    c = Cochlea(FS, backend=backend)
    width = sub + 40
    for part in range(2):                         # two buffers: the state carries across
        got = c.process_instants(x[part * n:(part + 1) * n], instants, sub, width)
        assert got.shape == (16, 2, instants, width)
        want = np.zeros((16, 2, instants * sub))
        want[..., :n] = whole[..., part * n:(part + 1) * n]
        np.testing.assert_array_equal(got[..., :sub], want.reshape(16, 2, instants, sub))
        assert not np.any(got[..., sub:])
    with pytest.raises(ValueError, match="cannot hold"):
        c.process_instants(x[:n], instants, sub - 10, width)


def test_a_fresh_bank_reuses_the_memoised_sections_without_sharing_state():
    a, b = Cochlea(FS), Cochlea(FS)
    np.testing.assert_array_equal(a.sos, b.sos)
    a.sos[0, 0, 0] += 1.0                          # each bank owns its copy
    assert a.sos[0, 0, 0] != b.sos[0, 0, 0]
    x = np.random.default_rng(3).standard_normal((500, 2))
    a.process(x)
    np.testing.assert_array_equal(b.process(x), Cochlea(FS).process(x))
