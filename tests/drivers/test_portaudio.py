"""The PortAudio driver against a real PortAudio device: JACK's dummy backend, its stream's
outputs wired back to its inputs (jack_connect). Each test module run starts its own jackd
under a unique server name and kills it at teardown."""

import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
import uuid

import numpy as np
import pytest

from impep.drivers.errors import DeviceNotFound, DeviceRefused
from impep.drivers.registry import open_audio

FS = 44100
PERIOD = 1024

needs_jack = pytest.mark.skipif(
    shutil.which("jackd") is None or shutil.which("jack_connect") is None,
    reason="jackd not installed: apt-get install jackd2 libportaudio2 "
           "(DEBIAN_FRONTEND=noninteractive)")


def _lsp(*args: str) -> str:
    return subprocess.run(["jack_lsp", *args], capture_output=True, text=True,
                          timeout=10).stdout


@pytest.fixture(scope="module")
def jack():
    """A private jackd (dummy backend, 44.1 kHz, 1024-frame periods), killed at teardown."""
    name = f"impep-test-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    saved = {k: os.environ.get(k) for k in ("JACK_DEFAULT_SERVER", "JACK_NO_START_SERVER")}
    os.environ["JACK_DEFAULT_SERVER"] = name
    os.environ["JACK_NO_START_SERVER"] = "1"
    log = tempfile.TemporaryFile()      # a file, not a pipe: jackd's xrun chatter never blocks
    proc = subprocess.Popen(["jackd", "--no-realtime", "-d", "dummy", "-r", str(FS),
                             "-p", str(PERIOD)], stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 15
        while "system:capture_1" not in _lsp():
            if proc.poll() is not None:
                log.seek(0)
                pytest.fail(f"jackd exited: {log.read().decode(errors='replace')}")
            if time.monotonic() > deadline:
                pytest.fail("jackd did not come up within 15 s")
            time.sleep(0.1)
        yield name
    finally:
        sd = sys.modules.get("sounddevice")
        if sd is not None:     # release PortAudio's JACK client while its server is alive
            sd._terminate()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if sd is not None:
            sd._initialize()


def _loopback() -> None:
    """Wire this process' PortAudio outputs to its inputs, instead of the dummy capture."""
    ports = _lsp().split()
    client = sorted({p.split(":")[0] for p in ports if p.startswith("PortAudio")})[-1]
    for k in (0, 1):
        subprocess.run(["jack_disconnect", f"system:capture_{k + 1}", f"{client}:in_{k}"],
                       capture_output=True, timeout=10)
        subprocess.run(["jack_connect", f"{client}:out_{k}", f"{client}:in_{k}"], check=True,
                       capture_output=True, timeout=10)


@pytest.fixture()
def loop(jack):
    dev = open_audio("sounddevice://system", block=PERIOD, channels_out=(0, 1), rescan=True,
                     buffer_s=4.0)
    try:
        _loopback()
        yield dev
    finally:
        dev.close()


def _lag(rec: np.ndarray, sig: np.ndarray) -> int:
    from scipy.signal import correlate
    cc = correlate(rec.astype(float), sig.astype(float), mode="full", method="fft")
    return int(np.argmax(cc)) - (len(sig) - 1)


def _clean_playrec(dev, sig, attempts: int = 4):
    """playrec, repeated if a JACK xrun (non-realtime jackd on a busy machine) hit it: the
    driver reports those (``last_playrec_clean``), the test checks the clean case."""
    for _ in range(attempts):
        rec = dev.playrec(sig)
        if dev.last_playrec_clean:
            return rec
    pytest.skip(f"{attempts} playrecs in a row hit JACK xruns: machine too busy")


def _latency(dev, seed: int = 0, attempts: int = 8) -> int:
    """measure_latency, skipped like :func:`_clean_playrec` when JACK xruns spoil every
    probe (the driver refuses a spoiled probe: what the test checks is a clean one)."""
    from impep.drivers.errors import DeviceError
    try:
        return dev.measure_latency(seed=seed, attempts=attempts)
    except DeviceError as exc:
        if "overflow or underflow" not in str(exc):
            raise
        pytest.skip(f"{attempts} latency probes in a row hit JACK xruns: machine too busy")


@needs_jack
def test_capture_blocks_are_contiguous_and_time_stamped(loop):
    assert loop.samplerate == FS
    info = loop.info()
    assert info["hostapi"].startswith("JACK") and info["device"] == "system"
    loop.read_block(FS // 2)                       # past the stream's start-up
    before = loop.input_overflows
    a = loop.read_block(4410)
    b = loop.read_block(4410)
    assert a.data.shape == (4410, 2) and a.data.dtype == np.float32
    if loop.input_overflows == before:
        # consecutive reads: the second starts where the first ended, on the driver's clock
        # (stamps are the lower envelope of late callbacks: a few ms on a loaded machine)
        assert b.t - a.t == pytest.approx(4410 / FS, abs=5e-3)
    time.sleep(0.1)
    assert loop.available() >= PERIOD              # frames keep arriving without a read
    # captured in the past, not more than the ring plus a period ago
    now = loop.clock.now()
    assert now - 1.0 < b.t < now


@needs_jack
def test_playrec_round_trip_is_measured_and_aligned(loop):
    rt = _latency(loop)
    # JACK's feedback path delays by whole periods; PortAudio reports more than that
    assert rt > 0 and rt % PERIOD == 0
    assert _latency(loop, seed=3) == rt                # the same on a second probe
    rng = np.random.default_rng(5)
    n = 22050
    s = 0.3 * rng.standard_normal(n - 200).astype(np.float32)
    sig = np.zeros((n, 2), np.float32)
    sig[:n - 200, 0] = s
    sig[7:n - 193, 1] = 0.5 * s                         # right: 7 frames later, −6 dB
    rec = _clean_playrec(loop, sig)
    assert rec.shape == (n, 2)
    assert _lag(rec[:, 0], sig[:, 0]) == 0
    assert _lag(rec[:, 1], sig[:, 0]) == 7
    np.testing.assert_allclose(rec[:, 0], sig[:, 0], atol=1e-6)
    np.testing.assert_allclose(rec[:, 1], sig[:, 1], atol=1e-6)


@needs_jack
def test_stimulus_is_heard_on_the_capture_stream_too(loop):
    _latency(loop)
    loop.read_block(PERIOD)                        # catch up with the stream
    while loop.read_block(PERIOD).t < loop.clock.now() - 0.1:
        pass
    tone = (0.2 * np.sin(2 * np.pi * 1000 * np.arange(FS // 4) / FS)).astype(np.float32)
    _clean_playrec(loop, tone)
    got = np.concatenate([loop.read_block(PERIOD).data for _ in range(40)])
    assert np.max(np.abs(got[:, 0])) == pytest.approx(0.2, rel=0.01)


@needs_jack
def test_a_slow_reader_gets_overruns_counted_and_logged(jack, caplog):
    with open_audio("sounddevice://system", block=PERIOD, buffer_s=0.1, rescan=True) as dev:
        dev.read_block(256)
        time.sleep(0.6)                            # > the 4-period ring
        with caplog.at_level(logging.WARNING, logger="impep.drivers.audio"):
            dev.read_block(256)
        assert dev.stats.overruns >= 1
        assert dev.stats.dropped > FS // 10
        assert any("fell behind" in r.getMessage() for r in caplog.records)


@needs_jack
def test_bad_name_lists_the_devices_there_are(jack):
    with pytest.raises(DeviceNotFound) as err:
        open_audio("sounddevice://NoSuchInterface", rescan=True)
    text = str(err.value)
    assert "NoSuchInterface" in text and "system" in text


@needs_jack
def test_rate_the_server_does_not_run_is_refused(jack):
    with pytest.raises(DeviceRefused) as err:
        open_audio("sounddevice://system", samplerate=48000, rescan=True)
    assert "48000" in str(err.value)


def test_missing_portaudio_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "sounddevice", None)
    with pytest.raises(DeviceNotFound) as err:
        open_audio("FA-66")
    assert "libportaudio2" in str(err.value) and "sounddevice" in str(err.value)


def test_bad_arguments_are_refused_before_touching_portaudio():
    with pytest.raises(ValueError, match="samplerate"):
        open_audio("FA-66", samplerate=-1)
    with pytest.raises(ValueError, match="channels_in"):
        open_audio("FA-66", channels_in=(0,))


def test_device_names_match_case_insensitively_preferring_full_duplex():
    from impep.drivers.portaudio import _match, device_name_of

    devices = [{"name": "HDA Intel: ALC (hw:0,0)", "max_input_channels": 2,
                "max_output_channels": 2},
               {"name": "EDIROL FA-66 (capture only)", "max_input_channels": 2,
                "max_output_channels": 0},
               {"name": "Edirol FA-66 Firewire", "max_input_channels": 6,
                "max_output_channels": 6},
               {"name": "FA-66 mono", "max_input_channels": 1, "max_output_channels": 2}]
    assert _match(devices, "fa-66", 2) == [2, 1]        # duplex first, 1-input one excluded
    assert _match(devices, "3", 2) == []                 # index 3 has one input only
    assert _match(devices, "0", 2) == [0]
    assert device_name_of("sounddevice://") == "FA-66"
    assert device_name_of("FA-66") == "FA-66"
    assert device_name_of("sounddevice://Edirol FA-66") == "Edirol FA-66"
    with pytest.raises(ValueError, match="sounddevice://NAME"):
        device_name_of("http://FA-66")
