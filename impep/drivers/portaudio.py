"""A PortAudio device as the binaural input and stimulus output.

Tested with the IMPEP head's Edirol FA-66 (FireWire, two AKG C417 microphones on inputs 1–2,
the calibration loudspeaker on output 1) and, in the test suite, with JACK's dummy backend.
Over ``sounddevice`` (PortAudio), imported here only. One full-duplex stream runs from
``open`` to ``close``:

- **Capture**: every callback copies its input block into a ring buffer of ``buffer_s``
  seconds and stamps it with its capture time on the driver's clock (PortAudio's
  ``inputBufferAdcTime``, mapped onto :class:`impep.clock.Clock` through ``currentTime``).
  :meth:`read_block` returns the next unread frames with the time of the first one.
- **Overruns are never silent**: an input overflow flagged by PortAudio and frames lost
  because the reader fell more than ``buffer_s`` behind both count in ``stats.overruns``
  (lost frames in ``stats.dropped``) and are logged as warnings on the next read.
- **playrec**: the stimulus is queued for the output and starts at the next callback; the
  recording returned starts ``loop_latency`` frames after that callback's first input frame,
  where the stimulus' first frame comes back. Until it is measured, the loop latency is what
  PortAudio reports, (outputBufferDacTime − inputBufferAdcTime)·fs, which leaves out the
  converters' delay and a JACK graph's feedback periods (and changes when the graph does);
  :meth:`measure_latency` measures the whole round trip on a loopback (output wired to input)
  and keeps it, in frames, independent of what PortAudio reports later.

URL: a fragment of the PortAudio device name (``FA-66``, case-insensitive), optionally as
``sounddevice://FA-66``, or a device index (``sounddevice://3``).

Errors: PortAudio or sounddevice missing → :class:`DeviceNotFound` (what to install); no device
of that name → :class:`DeviceNotFound` listing the devices there are; a sample rate or channel
count the device refuses → :class:`DeviceRefused` with PortAudio's words; no frames in time →
:class:`DeviceTimeout`; the stream stopping (the device unplugged, the JACK server gone) →
:class:`DeviceLost`, and the recovery policy of :mod:`impep.drivers.interfaces` finds the
device again and starts a new stream with the same settings (``_reopen``).
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from impep.clock import Clock

from .errors import DeviceError, DeviceLost, DeviceNotFound, DeviceRefused, DeviceTimeout
from .interfaces import AudioDevice, Recovery
from .samples import AudioBlock

DEFAULT_NAME = "FA-66"


def load_sounddevice():
    """Import sounddevice, turning a missing PortAudio or package into DeviceNotFound."""
    try:
        import sounddevice
    except OSError as exc:  # sounddevice raises OSError when libportaudio is absent
        raise DeviceNotFound(f"PortAudio library not found ({exc})", device="audio",
                             hint="install PortAudio: apt-get install libportaudio2") from exc
    except ImportError as exc:
        raise DeviceNotFound(f"the sounddevice package cannot be imported ({exc})",
                             device="audio", hint="pip install sounddevice, and "
                             "apt-get install libportaudio2") from exc
    return sounddevice


def device_name_of(url: str) -> str:
    """The device name fragment (or index) of an audio URL."""
    if "://" in url:
        scheme, rest = url.split("://", 1)
        if scheme.lower() != "sounddevice":
            raise ValueError(f"audio URL {url!r}: use a device name (FA-66), "
                             f"sounddevice://NAME or fake://")
        url = rest
    return url.strip() or DEFAULT_NAME


def find_device(sd, name: str, n_in: int, rescan: bool = False) -> tuple[int, dict]:
    """(index, info) of the first PortAudio device whose name holds ``name`` and that has at
    least ``n_in`` inputs; a digit string is an index. Raises DeviceNotFound listing them."""
    if rescan:
        _rescan(sd)
    devices = list(sd.query_devices())
    if not rescan and not _match(devices, name, n_in):
        _rescan(sd)  # a server started after import (JACK) only shows after re-initialising
        devices = list(sd.query_devices())
    hits = _match(devices, name, n_in)
    if not hits:
        listing = "; ".join(f"[{i}] {d['name']} ({d['max_input_channels']} in, "
                            f"{d['max_output_channels']} out)" for i, d in enumerate(devices))
        raise DeviceNotFound(f"no PortAudio device named like {name!r} with {n_in} inputs",
                             device="audio", port=name,
                             hint=f"devices there are: {listing or 'none'}")
    return hits[0], devices[hits[0]]


def _match(devices: Sequence[dict], name: str, n_in: int) -> list[int]:
    if name.isdigit():
        i = int(name)
        return [i] if i < len(devices) and devices[i]["max_input_channels"] >= n_in else []
    key = name.lower()
    hits = [i for i, d in enumerate(devices)
            if key in d["name"].lower() and d["max_input_channels"] >= n_in]
    # prefer a full-duplex match (the stimulus goes out of the same interface)
    return sorted(hits, key=lambda i: devices[i]["max_output_channels"] == 0)


def _rescan(sd) -> None:
    """Re-initialise PortAudio so that its device list is current."""
    try:
        sd._terminate()
        sd._initialize()
    except Exception:  # pragma: no cover - an older sounddevice without the private calls
        pass


@dataclass
class _Play:
    """A stimulus queued for the output."""

    signal: np.ndarray           # (n, n_out) float32
    pos: int = 0
    start_frame: int | None = None   # input frame index where its first frame comes back
    reported_lag: int = 0            # PortAudio's (dac − adc) in frames at its start
    loop: int | None = None          # the round trip to use (None: PortAudio's)
    shift: int = 0                   # frames to start the recording later (< 0: earlier)
    done: bool = False


class PortAudioBinaural(AudioDevice):
    """Binaural capture and stimulus playback on a PortAudio device (the Edirol FA-66).

    Parameters
    ----------
    url : str
        Device name fragment (``"FA-66"``), ``sounddevice://NAME`` or ``sounddevice://INDEX``.
    clock : Clock, optional
        Time base of the capture stamps (a :class:`~impep.clock.WallClock` by default).
    samplerate : float
        Hz; 44100 (48000 allowed). Refused with :class:`DeviceRefused` if the device will not.
    block : int
        Frames per PortAudio callback.
    channels_in : (2,) int
        Device input channels of the left and right microphones.
    channels_out : sequence of int
        Device output channels the stimulus goes to (a mono stimulus is copied to each).
    buffer_s : float
        Capture ring length (s).
    timeout : float
        Default read timeout (s).
    loop_latency : int, optional
        The round trip in frames, if known from an earlier :meth:`measure_latency`.
    rescan : bool
        Re-initialise PortAudio before looking the device up.
    """

    #: capture stamps later than the smoothed one by more than JUMP_S (s) in JUMP_BLOCKS
    #: callbacks in a row mean frames were lost unflagged: the time base is re-anchored
    JUMP_S = 0.005
    JUMP_BLOCKS = 4

    def __init__(self, url: str = DEFAULT_NAME, *, clock: Clock | None = None,
                 samplerate: float = 44100, block: int = 2048,
                 channels_in: Sequence[int] = (0, 1), channels_out: Sequence[int] = (0,),
                 buffer_s: float = 10.0, timeout: float = 2.0, loop_latency: int | None = None,
                 rescan: bool = False, max_outage: float | None = None,
                 max_retry: float | None = None) -> None:
        name = device_name_of(url)
        super().__init__(port=name, clock=clock, timeout=timeout,
                         recovery=Recovery.from_options(max_outage, max_retry))
        samplerate = float(samplerate)
        if not (samplerate > 0 and math.isfinite(samplerate)):
            raise ValueError(f"samplerate must be a positive number of Hz, got {samplerate!r}")
        ch_in = tuple(int(c) for c in channels_in)
        if len(ch_in) != 2 or min(ch_in) < 0:
            raise ValueError(f"channels_in must be two device channels (left, right), "
                             f"got {channels_in!r}")
        ch_out = tuple(int(c) for c in channels_out)
        if min(ch_out, default=0) < 0:
            raise ValueError(f"channels_out must be device channel numbers >= 0, got "
                             f"{channels_out!r}")
        if int(block) <= 0:
            raise ValueError(f"block must be a positive number of frames, got {block!r}")
        if not buffer_s > 0:
            raise ValueError(f"buffer_s must be a positive number of seconds, got {buffer_s!r}")
        self._sd = sd = load_sounddevice()
        n_in = max(ch_in) + 1
        self.device_index, dev = find_device(sd, name, n_in, rescan=rescan)
        self.device_name = dev["name"]
        self.hostapi = sd.query_hostapis(dev["hostapi"])["name"]
        n_out = max(ch_out) + 1 if ch_out else 0
        if n_out > dev["max_output_channels"]:
            n_out = 0
            self.log.warning("%s has %d outputs: playrec disabled", self.device_name,
                             dev["max_output_channels"])
        self._fs = samplerate
        self._ch_in, self._ch_out, self._n_out = ch_in, ch_out, n_out
        try:
            sd.check_input_settings(device=self.device_index, channels=n_in, dtype="float32",
                                    samplerate=samplerate)
            if n_out:
                sd.check_output_settings(device=self.device_index, channels=n_out,
                                         dtype="float32", samplerate=samplerate)
        except Exception as exc:
            raise self.error(DeviceRefused, f"{self.device_name} refuses {samplerate:g} Hz "
                             f"with {n_in} inputs / {n_out} outputs: {exc}",
                             "use a rate the device supports (the FA-66: 44100 or 48000; a "
                             "JACK device: the server's rate)", reply=str(exc)) from exc

        self.block = int(block)
        self.buffer_frames = max(int(buffer_s * samplerate), 4 * self.block)
        self._ring = np.zeros((self.buffer_frames, 2), np.float32)
        self._written = 0                       # frames captured since open
        self._read_pos = 0                      # next frame read_block returns
        self._stamps: deque[tuple[int, float]] = deque(maxlen=self.buffer_frames // 16 + 64)
        self._cond = threading.Condition()
        self._play: deque[_Play] = deque()
        self._xruns_seen = 0                    # input overflows reported by the callback
        self._xruns_logged = 0
        self._out_underflows = 0
        #: measured round trip (frames), or None to use PortAudio's reported latency
        self.loop_latency = None if loop_latency is None else int(loop_latency)
        self._last_job: _Play | None = None
        self._probe_shift = 0                   # set only while a latency probe plays
        #: False when the last playrec saw an input overflow or output underflow
        self.last_playrec_clean = True
        self._t0: float | None = None           # smoothed capture time of frame 0
        self._late: list[float] = []            # consecutive late stamps (see JUMP_S)

        self._n_in = n_in
        self._rescan_on_reopen = True
        self._open_stream()
        self.log.info("opened %s (%s) at %g Hz, block %d", self.device_name, self.hostapi,
                      samplerate, self.block)

    def _open_stream(self) -> None:
        sd = self._sd
        kw = dict(device=self.device_index, samplerate=self._fs, blocksize=self.block,
                  dtype="float32", callback=self._callback, latency="low")
        try:
            if self._n_out:
                self._stream = sd.Stream(channels=(self._n_in, self._n_out), **kw)
            else:
                kw["callback"] = self._in_callback
                self._stream = sd.InputStream(channels=self._n_in, **kw)
            self._stream.start()
        except Exception as exc:
            raise self.error(DeviceRefused, f"cannot open a stream on {self.device_name}: "
                             f"{exc}", "is the device in use by another program?",
                             reply=str(exc)) from exc

    def _reopen(self) -> None:
        """Find the device again (PortAudio's list re-read) and start a new stream with the
        same rate, channels and block; capture resumes from the new stream's first frame."""
        old = getattr(self, "_stream", None)
        if old is not None:
            try:
                old.abort()
                old.close()
            except Exception:
                pass
            self._stream = None
        name = self.port
        self.device_index, dev = find_device(self._sd, name, self._n_in, rescan=True)
        self.device_name = dev["name"]
        with self._cond:
            self._read_pos = self._written      # the frames of the outage never existed
            self._stamps.clear()
            self._t0 = None
            self._late.clear()
            self._play.clear()
        self._open_stream()

    # -- PortAudio callbacks (the audio thread: no logging, no allocation beyond copies)
    def _in_callback(self, indata, frames, time_info, status) -> None:
        self._capture(indata, frames, time_info, status)

    def _callback(self, indata, outdata, frames, time_info, status) -> None:
        first = self._capture(indata, frames, time_info, status)
        outdata.fill(0.0)
        if status.output_underflow:
            self._out_underflows += 1
        if self._play:                          # one stimulus at a time, in order
            job = self._play[0]
            if job.start_frame is None:
                lag = (time_info.outputBufferDacTime - time_info.inputBufferAdcTime) * self._fs
                job.reported_lag = int(round(lag))
                loop = job.reported_lag if job.loop is None else job.loop
                job.start_frame = first + loop + job.shift
            chunk = job.signal[job.pos:job.pos + frames]
            for j, ch in enumerate(self._ch_out):
                outdata[:len(chunk), ch] = chunk[:, min(j, chunk.shape[1] - 1)]
            job.pos += len(chunk)
            if job.pos >= len(job.signal):
                job.done = True
                self._play.popleft()

    def _capture(self, indata, frames, time_info, status) -> int:
        now = self.clock.now()
        adc = time_info.inputBufferAdcTime
        cur = time_info.currentTime
        t = now - (cur - adc) if adc > 0 and cur >= adc else now - frames / self._fs
        with self._cond:
            first = self._written
            # capture time of frame 0 as this block tells it; callbacks only ever run late, so
            # keep the lower envelope (allowing 100 ppm of clock drift), and re-anchor after an
            # overflow or a jump beyond the jitter (frames lost: the frame count skipped time)
            t0 = t - first / self._fs
            off = self._t0
            if off is None or status.input_overflow:
                off = t0
                self._late.clear()
            elif t0 - off > self.JUMP_S:
                # one late callback is scheduling; several in a row mean time jumped
                self._late.append(t0)
                if len(self._late) >= self.JUMP_BLOCKS:
                    off = min(self._late)
                    self._late.clear()
            else:
                off = min(off + 1e-4 * frames / self._fs, t0)
                self._late.clear()
            self._t0 = off
            t = off + first / self._fs
            i = first % self.buffer_frames
            data = indata[:, self._ch_in]
            k = min(frames, self.buffer_frames - i)
            self._ring[i:i + k] = data[:k]
            if k < frames:
                self._ring[:frames - k] = data[k:]
            self._written += frames
            self._stamps.append((first, t))
            if status.input_overflow:
                self._xruns_seen += 1
            self._cond.notify_all()
        return first

    # -- AudioDevice hooks
    def _samplerate(self) -> float:
        return self._fs

    def _report_xruns(self) -> None:
        new = self._xruns_seen - self._xruns_logged
        if new > 0:
            self._xruns_logged = self._xruns_seen
            self.stats.overruns += new
            self.log.warning("%s: %d input overflow(s) reported by PortAudio (frames lost in "
                             "the device or driver)", self.device_name, new)

    def _time_of(self, frame: int) -> float:
        """Capture time of absolute frame index ``frame`` (call with the lock held)."""
        st = self._stamps
        while len(st) > 1 and st[1][0] <= frame:
            st.popleft()
        f0, t0 = st[0]
        return t0 + (frame - f0) / self._fs

    def _wait_frames(self, upto: int, timeout: float) -> None:
        """Wait (lock held) until frame ``upto`` has been captured, ``timeout`` wall s."""
        deadline = time.monotonic() + max(timeout, 0.0)
        while self._written < upto:
            if self._closed:
                raise self.error(DeviceError, "closed while waiting for frames")
            if self._stream is None or not self._stream.active:
                raise self.error(DeviceLost, "the PortAudio stream stopped",
                                 "was the device unplugged or the JACK server stopped?",
                                 cause="the audio stream stopped")
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise self.error(DeviceTimeout, f"waited {timeout:g} s for audio, "
                                 f"{upto - self._written} frames still missing",
                                 "is the device (or jackd) running?")
            self._cond.wait(min(remaining, 0.1))

    @property
    def input_overflows(self) -> int:
        """Input overflows PortAudio has flagged since open (live; ``stats.overruns`` counts
        them, and ring overruns, as reads report them)."""
        return self._xruns_seen

    def available(self) -> int:
        """Frames captured and not yet read (what a read can return without waiting), capped
        by the capture ring."""
        self._check_open()
        with self._cond:
            return max(0, min(self._written - self._read_pos, self.buffer_frames))

    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock:
        if n_frames > self.buffer_frames:
            raise ValueError(f"n_frames = {n_frames} exceeds the capture ring of "
                             f"{self.buffer_frames} frames; read less at a time or open "
                             f"with a larger buffer_s")
        with self._cond:
            self._report_xruns()
            oldest = self._written - self.buffer_frames
            if self._read_pos < oldest:
                lost = oldest - self._read_pos
                self.stats.overruns += 1
                self.stats.dropped += lost
                self.log.warning("%s: reader fell behind, %d frames (%.3f s) overwritten in "
                                 "the capture ring", self.device_name, lost, lost / self._fs)
                self._read_pos = oldest
            start = self._read_pos
            self._wait_frames(start + n_frames, timeout)
            data = self._copy(start, n_frames)
            t = self._time_of(start)
            self._read_pos = start + n_frames
        self.stats.samples += n_frames
        return AudioBlock(t, data, self._fs)

    def _copy(self, start: int, n: int) -> np.ndarray:
        i = start % self.buffer_frames
        k = min(n, self.buffer_frames - i)
        out = np.empty((n, 2), np.float32)
        out[:k] = self._ring[i:i + k]
        if k < n:
            out[k:] = self._ring[:n - k]
        return out

    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray:
        if not self._n_out:
            raise self.error(DeviceRefused, "this device has no output for the stimulus",
                             "choose a device with outputs (channels_out)")
        n = len(signal)
        if n > self.buffer_frames // 2:
            raise ValueError(f"stimulus of {n} frames is longer than half the capture ring "
                             f"({self.buffer_frames} frames); open with a larger buffer_s")
        job = _Play(np.ascontiguousarray(signal, np.float32), loop=self.loop_latency,
                    shift=self._probe_shift)
        self._last_job = job
        with self._cond:
            xruns0 = self._xruns_seen + self._out_underflows
            self._play.append(job)
            wall_deadline = time.monotonic() + timeout + 1.0
            while job.start_frame is None:
                if time.monotonic() > wall_deadline:
                    raise self.error(DeviceTimeout, "the stimulus never started playing",
                                     "is the device (or jackd) running?")
                self._cond.wait(0.05)
            start = job.start_frame
            self._wait_frames(start + n, max(wall_deadline - time.monotonic(), 0.0))
            self.last_playrec_clean = self._xruns_seen + self._out_underflows == xruns0
            if not self.last_playrec_clean:
                self.log.warning("%s: overflow or underflow during playrec: the recording may "
                                 "be shifted by the frames lost", self.device_name)
            self._report_xruns()
            if start < self._written - self.buffer_frames:
                raise self.error(DeviceError, "the recording was overwritten before it was "
                                 "collected", "open with a larger buffer_s")
            return self._copy(start, n)

    def measure_latency(self, probe_s: float = 0.25, seed: int = 0,
                        timeout: float | None = None, attempts: int = 3) -> int:
        """Measure the loop's round trip on a loopback (output wired to input 0).

        Plays a seeded noise probe, finds its copy in the recording by cross-correlation,
        keeps the round trip in :attr:`loop_latency` and returns it (frames). A probe that saw
        an overflow or underflow is repeated, up to ``attempts`` times.
        """
        for k in range(attempts):
            rt = self._probe_latency(probe_s, seed + k, timeout)
            if rt is not None:
                self.loop_latency = rt
                self.log.info("%s: round trip %d frames (PortAudio reports %d)",
                              self.device_name, rt, self._last_job.reported_lag)
                return rt
        raise self.error(DeviceError, f"every one of {attempts} latency probes saw an "
                         f"overflow or underflow", "reduce the load or use a larger block")

    def _probe_latency(self, probe_s: float, seed: int, timeout: float | None) -> int | None:
        """One probe: the round trip in frames, None if an xrun spoiled it."""
        from scipy.signal import correlate

        rng = np.random.default_rng(seed)
        n = int(probe_s * self._fs)
        probe = (0.25 * rng.standard_normal(n)).astype(np.float64)
        window = self.buffer_frames // 2 - 1
        n_rec = min(window, n + int(self._fs) // 2)  # room for 0.5 s more than expected
        # record from the expected return minus a margin: the loop may be shorter than said
        margin = min(int(self._fs * 0.25), window - n_rec) if window > n_rec else 0
        saved = self.loop_latency
        self.loop_latency, self._probe_shift = None, -margin
        try:
            sig = np.zeros(n_rec, np.float32)
            sig[:n] = probe
            rec = self.playrec(sig, timeout=timeout)[:, 0].astype(np.float64)
        finally:
            self.loop_latency, self._probe_shift = saved, 0
        if not self.last_playrec_clean:
            return None
        cc = correlate(rec, probe, mode="valid", method="fft")
        lag = int(np.argmax(cc))
        peak = cc[lag] / (np.sqrt(np.sum(probe ** 2) * np.sum(rec[lag:lag + n] ** 2)) + 1e-30)
        if peak < 0.5:
            raise self.error(DeviceError, f"the probe did not come back (correlation "
                             f"{peak:.2f})", "wire output 1 to input 1 (loopback) first")
        return self._last_job.reported_lag - margin + lag

    def info(self) -> dict[str, Any]:
        lat = getattr(self._stream, "latency", (0.0, 0.0))
        return {"port": self.port, "device": self.device_name, "hostapi": self.hostapi,
                "samplerate": self._fs, "block": self.block, "channels_in": list(self._ch_in),
                "channels_out": list(self._ch_out) if self._n_out else [],
                "latency_s": list(lat) if isinstance(lat, tuple) else [lat, lat],
                "loop_latency_frames": self.loop_latency,
                "overruns": self.stats.overruns, "dropped": self.stats.dropped,
                "output_underflows": self._out_underflows}

    def _close(self) -> None:
        stream = getattr(self, "_stream", None)
        if stream is not None:
            try:
                stream.abort()
            finally:
                stream.close()
        with self._cond:
            self._cond.notify_all()
