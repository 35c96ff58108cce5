"""The PortAudio driver's recovery without a sound card: a stand-in for ``sounddevice`` whose
device can be unplugged (its stream stops, it leaves the device list) and plugged back."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from impep.drivers import DeviceLost
from impep.drivers import portaudio


class _Status:
    input_overflow = False
    output_underflow = False


class _Times:
    inputBufferAdcTime = 0.0
    currentTime = 0.0
    outputBufferDacTime = 0.0


class _Stream:
    def __init__(self, sd, channels, callback, blocksize, **kw):
        self.sd, self.callback, self.block = sd, callback, blocksize
        self.n_in = channels[0] if isinstance(channels, tuple) else channels
        self.duplex = isinstance(channels, tuple)
        self.active = False
        self.latency = (0.01, 0.01)

    def start(self):
        self.active = True

    def abort(self):
        self.active = False

    def close(self):
        self.active = False

    def push(self):
        data = np.full((self.block, self.n_in), 0.1, np.float32)
        if self.duplex:
            out = np.zeros((self.block, 1), np.float32)
            self.callback(data, out, self.block, _Times(), _Status())
        else:
            self.callback(data, self.block, _Times(), _Status())


class _Sd:
    """What the driver uses of sounddevice, with a device that can be unplugged."""

    def __init__(self):
        self.plugged = True
        self.streams: list[_Stream] = []
        self._lock = threading.Lock()

    def query_devices(self):
        return [{"name": "Edirol FA-66", "max_input_channels": 2, "max_output_channels": 2,
                 "hostapi": 0}] if self.plugged else []

    def query_hostapis(self, i):
        return {"name": "ALSA"}

    def check_input_settings(self, **kw):
        pass

    check_output_settings = check_input_settings

    def _terminate(self):
        pass

    def _initialize(self):
        pass

    def Stream(self, **kw):
        s = _Stream(self, **kw)
        self.streams.append(s)
        return s

    InputStream = Stream

    def unplug(self):
        self.plugged = False
        for s in self.streams:
            s.active = False


@pytest.fixture
def fa66(monkeypatch):
    sd = _Sd()
    monkeypatch.setattr(portaudio, "load_sounddevice", lambda: sd)
    stop = threading.Event()

    def callbacks():            # the audio thread: one block every 5 ms on the live stream
        while not stop.is_set():
            live = [s for s in sd.streams if s.active]
            if live and sd.plugged:
                live[-1].push()
            time.sleep(0.005)

    th = threading.Thread(target=callbacks, daemon=True)
    th.start()
    dev = portaudio.PortAudioBinaural("FA-66", block=256, timeout=0.3, max_retry=0.05)
    yield sd, dev
    stop.set()
    th.join(2)
    dev.close()


def test_stream_lost_then_back_with_the_same_settings(fa66):
    sd, dev = fa66
    a = dev.read_block(512)
    assert a.data.shape == (512, 2)
    sd.unplug()
    with pytest.raises(DeviceLost, match="away for"):
        dev.read_block(512)
    with pytest.raises(DeviceLost, match="no PortAudio device named like 'FA-66'"):
        dev.read_block(512)                  # still gone: the device list says so
    sd.plugged = True
    t0 = time.monotonic()
    b = dev.read_block(512)                  # back within the read: a new stream
    assert time.monotonic() - t0 < 1.0
    assert b.data.shape == (512, 2) and np.allclose(b.data, 0.1)
    assert len(sd.streams) == 2 and sd.streams[-1].block == 256
    assert not dev.lost and dev.outages[-1].back is not None
