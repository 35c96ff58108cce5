"""The fake binaural audio: the world's sound sources as the IMPEP head's microphones hear them.

Physics (per source, per microphone):

- **Head**: a rigid sphere of radius ``a`` centred at ``head_centre`` in {E}; the microphones
  sit on its surface where :class:`impep.geometry.HeadGeometry` puts them. They are *not*
  diametrically opposite (by default the centre lies 4 cm in front of and 2 cm below the
  microphones' midpoint, so the two ear vectors are 118° apart and point backwards and up):
  front/back and elevation then change the cues, as on the real head.
- **Head-related transfer function**: the exact series solution for a point source at
  distance r from the centre of a rigid sphere (R. O. Duda & W. L. Martens, "Range dependence
  of the response of a spherical head model", JASA 104(5), 1998, eq. 8 and the recurrences of
  its appendix), normalised to the free-field pressure at the head centre. It makes level
  differences grow for sources closer than about 1 m (the proximity effect).
- **Propagation**: delay r/c and 1/r spherical spreading (c = 343 m/s); the source level is dB
  SPL at 1 m; 0 dBFS rms is ``full_scale_spl`` dB SPL at the microphone.
- **Microphone noise**: white Gaussian, ``noise_spl`` dB SPL per microphone, independent.
- **Reflections** (optional): first-order image sources in every plane of the scene (and an
  optional floor), with pressure reflection coefficient ``reflection_gain``.
- **Room** (the scenario's ``[room]``, :mod:`.sim.room`): a shoebox around the head; its
  image sources up to the mixing time through the sphere's response for the direction each
  arrives from, then a diffuse tail with the room's Sabine decay and the interaural coherence
  of a diffuse field on the sphere; a diffuse background noise (``noise_db``).

Signals (``SoundSource.signal``): ``noise`` (white Gaussian; bursts come from the source's
``active`` intervals), ``speech`` (a seeded babble of syllables: voiced harmonic segments at
90–220 Hz with formant resonances and unvoiced fricative noise, ~4 syllables/s), ``tone`` at
``frequency`` Hz, ``silence``. Every signal is a pure function of absolute sample index, drawn
page by page from generators seeded by the source's seed, so a rendered stream does not depend
on how it was read.

Rendering (:mod:`.binaural_render`) is in hops of ``hop`` samples aligned to absolute sample
indices, the geometry taken at each hop's centre and filter changes cross-faded over a hop; a
span over which neither the head nor the source moves is one FFT convolution.

Modules: :mod:`.sphere_head` (the sphere), :mod:`.sound_signals` (what sources emit),
:mod:`.binaural_render` (the renderer), this one (the device); the names are re-exported here.

Device (:class:`FakeAudio`): 44.1 or 48 kHz, two inputs; frame k is captured at k / fs on the
world clock. Reading is a follower of the clock (``wait_until``); with ``advance_clock=True``
a read on an as-fast-as-possible clock advances time itself, as a controller's blocking read.
The capture ring holds ``buffer_s`` seconds: frames older than that when read are lost, counted
in ``stats.overruns`` / ``stats.dropped`` and logged. Samples beyond ±1 are clipped and
counted in ``stats.extra["clipped"]``. ``playrec`` plays the stimulus on the calibration
loudspeaker at ``speaker_position`` ({W}, settable) and advances the clock by its duration
(``playrec`` is the controller's blocking call); the stimulus is heard on the stream too.
Fault: the stream is lost (:meth:`FakeAudio.lose_stream`, :meth:`FakeAudio.unplug` then
:meth:`FakeAudio.replug`, or windows in :attr:`FakeAudio.stream_lost`, on the world's clock) as when the FA-66 is unplugged: reads
raise :class:`DeviceLost`; once it is back a reopen starts a new stream, whose first frame is
the next one captured (what fell in the outage was never captured).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from impep.drivers.errors import DeviceLost, DeviceNotFound, DeviceTimeout
from impep.drivers.interfaces import AudioDevice, Recovery
from impep.drivers.samples import AudioBlock

from .sim.binaural_render import P_REF, BinauralRenderer
from .sim.sound_signals import SourceSignal
from .sim.sphere_head import SPEED_OF_SOUND, SphereHead, sphere_response, woodworth_delay
from .sim.world import World

__all__ = ["FakeAudio", "open_fake_audio", "BinauralRenderer", "SourceSignal", "SphereHead",
           "sphere_response", "woodworth_delay", "SPEED_OF_SOUND", "P_REF",
           "SUPPORTED_RATES"]

log = logging.getLogger("impep.fakes.audio")

SUPPORTED_RATES = (44100.0, 48000.0)   # the FA-66 rates the IMPEP rig uses


class FakeAudio(AudioDevice):
    """The simulated FA-66 with its two microphones and the calibration loudspeaker.

    Parameters
    ----------
    world : World
    samplerate : {44100, 48000}
    speaker_position : (3,) m in {W}
        Where the calibration loudspeaker stands (default 1 m straight ahead of the PTU
        base); set :attr:`speaker_position` to move it.
    speaker_spl : float
        dB SPL at 1 m for an output of rms 1.
    buffer_s : float
        Capture ring length (s): older unread frames are lost (an overrun).
    advance_clock : bool
        On an as-fast-as-possible clock, a read advances time itself instead of waiting for
        a controller.
    block, channels_in :
        The real driver's options, accepted and checked so a rig file opens either.
    **render_opts :
        Passed to :class:`BinauralRenderer` (``noise_spl``, ``reflections`` …).
    """

    def __init__(self, world: World, *, samplerate: float = 44100.0,
                 speaker_position: np.ndarray | None = None, speaker_spl: float = 94.0,
                 buffer_s: float = 2.0, advance_clock: bool = False, port: str = "fake://",
                 timeout: float = 2.0, block: int = 2048, channels_in: tuple = (0, 1),
                 max_outage: float | None = None, max_retry: float | None = None,
                 **render_opts: Any) -> None:
        super().__init__(port=port, clock=world.clock, timeout=timeout,
                         recovery=Recovery.from_options(max_outage, max_retry))
        #: (t_out, t_back) windows on the world's clock while the stream is lost
        self.stream_lost: list[tuple[float, float]] = []
        self.reopens = 0
        # the real driver's options, checked the same way (the fake has no callback blocks)
        if int(block) <= 0:
            raise ValueError(f"block must be a positive number of frames, got {block!r}")
        if len(tuple(channels_in)) != 2:
            raise ValueError(f"channels_in must be two device channels (left, right), "
                             f"got {channels_in!r}")
        self.block = int(block)
        samplerate = float(samplerate)
        if samplerate not in SUPPORTED_RATES:
            raise ValueError(f"sample rate {samplerate:g} Hz is not supported by the FA-66 "
                             f"setup; use 44100 or 48000")
        if not buffer_s > 0:
            raise ValueError(f"buffer_s must be > 0 s, got {buffer_s}")
        self.world = world
        self._fs = samplerate
        self.renderer = BinauralRenderer(world, samplerate, **render_opts)
        self.speaker_position = (np.array([0.0, 0.0, 1.0]) if speaker_position is None
                                 else np.asarray(speaker_position, float))
        self.speaker_spl = float(speaker_spl)
        self.buffer_frames = int(buffer_s * samplerate)
        self.advance_clock = bool(advance_clock)
        self._next = int(math.ceil(self.clock.now() * samplerate - 1e-9))
        self.stats.extra["clipped"] = 0

    @property
    def speaker_position(self) -> np.ndarray:
        """Where the calibration loudspeaker stands: (3,) m in {W} (the PTU base frame)."""
        return self._speaker

    @speaker_position.setter
    def speaker_position(self, p: np.ndarray) -> None:
        p = np.asarray(p, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise ValueError(f"speaker_position must be 3 finite numbers (m, {{W}}), got {p!r}")
        if np.linalg.norm(p - self.world.head.pose("E").t) < 1.05 * self.renderer.head.radius:
            raise ValueError(f"speaker_position {p.tolist()} is inside the head")
        self._speaker = p.copy()

    def _samplerate(self) -> float:
        return self._fs

    def info(self) -> dict[str, Any]:
        return {"port": self.port, "model": "fake FA-66 (spherical head, Duda & Martens 1998)",
                "samplerate": self._fs, "channels": 2,
                "head_radius_m": round(self.renderer.head.radius, 4),
                "sources": [s.name for s in self.world.scene.sources],
                "overruns": self.stats.overruns}

    def available(self) -> int:
        """Frames captured and not yet read (what a read can return without waiting), capped
        by the capture ring."""
        self._check_open()
        n = int(math.floor(self.clock.now() * self._fs + 1e-9)) - self._next
        return max(0, min(n, self.buffer_frames))

    def _finish(self, data: np.ndarray) -> np.ndarray:
        clipped = int(np.count_nonzero(np.abs(data) > 1.0))
        if clipped:
            self.stats.extra["clipped"] += clipped
            log.warning("fake audio: %d samples clipped at full scale", clipped)
        return np.clip(data, -1.0, 1.0).astype(np.float32)

    # -- the stream-lost fault (the module's notes)
    def lose_stream(self, duration: float, at: float | None = None) -> None:
        """Lose the stream at world time ``at`` (now by default) for ``duration`` s."""
        t0 = self.clock.now() if at is None else float(at)
        self.stream_lost.append((t0, t0 + float(duration)))
        self.stream_lost.sort()

    def unplug(self) -> None:
        """Pull the interface's cable now: the stream is lost until :meth:`replug`."""
        self.stream_lost.append((self.clock.now(), math.inf))

    def replug(self) -> None:
        """Plug it back now: every open window closes."""
        now = self.clock.now()
        self.stream_lost = [(a, min(b, now)) for a, b in self.stream_lost]

    def _lost_at(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.stream_lost)

    def _stream_error(self) -> DeviceLost:
        return self.error(DeviceLost, "the audio stream stopped (the device went away)",
                          cause="the audio stream stopped")

    def _reopen(self) -> None:
        now = self.clock.now()
        if self._lost_at(now) and self.advance_clock and getattr(self.clock, "fast", False):
            # the reads drive the clock: waiting for the device is time passing
            now = max(b for a, b in self.stream_lost if a <= now < b)
            if math.isfinite(now):
                self.clock.advance_to(now)
        if self._lost_at(now):
            raise self.error(DeviceNotFound, "no such audio device (still unplugged)")
        self.stream_lost = [w for w in self.stream_lost if w[1] > now]
        self._next = int(math.ceil(now * self._fs - 1e-9))
        self.reopens += 1

    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock:
        fs = self._fs
        if self._lost_at(self.clock.now()):
            raise self._stream_error()
        t_end = (self._next + n_frames) / fs
        if self.advance_clock and getattr(self.clock, "fast", False):
            self.clock.advance_to(t_end)
        elif not self.clock.wait_until(t_end, wall_timeout=timeout):
            raise self.error(DeviceTimeout, f"no {n_frames} frames within {timeout:g} s",
                             "on a simulated clock running as fast as possible, a controller "
                             "must advance time (or open with advance_clock=True)")
        if any(a < t_end and self._next / fs < b for a, b in self.stream_lost):
            raise self._stream_error()            # the stream stopped inside this block
        oldest = int(math.floor(self.clock.now() * fs)) - self.buffer_frames
        if self._next < oldest:
            lost = oldest - self._next
            self.stats.overruns += 1
            self.stats.dropped += lost
            log.warning("fake audio: capture ring overrun, %d frames (%.3f s) lost", lost,
                        lost / fs)
            self._next = oldest
        n0 = self._next
        data = self._finish(self.renderer.render(n0, n_frames))
        self._next = n0 + n_frames
        self.stats.samples += n_frames
        return AudioBlock(n0 / fs, data, fs)

    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray:
        fs = self._fs
        n0 = int(math.ceil(self.clock.now() * fs - 1e-9))
        mono = signal[:, 0].astype(np.float64)
        self.renderer.add_transient(n0, mono, self.speaker_position, self.speaker_spl)
        rec = self._finish(self.renderer.render(n0, len(mono)))
        self.clock.advance_to((n0 + len(mono)) / fs)
        return rec


def open_fake_audio(url: str = "fake://", *, world: World | None = None,
                    **opts: Any) -> FakeAudio:
    """``open_audio("fake://")``: the fake on ``world`` (a fresh empty world by default).

    ``fake://SCENARIO`` loads that shipped scenario when no world is given.
    """
    if world is None:
        rest = url.split("://", 1)[1] if "://" in url else ""
        world = World.from_scenario(rest) if rest else World()
    return FakeAudio(world, port=url, **opts)
