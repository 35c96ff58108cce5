"""The fake Guppy pair: the simulated cameras behind :class:`impep.drivers.StereoCamera`.

Images come from :class:`fakes.sim.camera_render.StereoRenderer`.

Timing (:class:`FakeStereo`): frame k is exposed at ``t_k = k / fps`` on ``world.clock``;
both cameras expose together (the external trigger of the real rig). Exposed frames wait in
a ring of ``buffers`` frames (the DMA ring the real driver sets up, 4 by default, see
:class:`impep.drivers.guppy.ThreadedSource`): a grab returns the oldest frame in it not yet
delivered, at once, or waits for the next exposure; frames pushed out of a full ring before
anyone grabbed them are counted in ``stats.dropped``. So a reader that wakes late (the
process busy) catches up instead of losing the next frame too. The camera is a follower of the
clock: it waits with ``wait_until``. When the clock runs as fast as possible (rate = inf),
a grab is a blocking request of the controller, so (as the PTU emulator does for its
blocking moves, see :class:`fakes.sim.world.SimClock`) it advances the clock to the frame's time
itself; pass ``advance_clock=False`` to make it wait for another controller instead.

Fault: the pair drops off the bus (:meth:`FakeStereo.drop_off_bus`, :meth:`FakeStereo.unplug`
then :meth:`FakeStereo.replug`, or windows in :attr:`FakeStereo.off_bus`, on the world's
clock): grabs raise :class:`DeviceLost` as a camera
that left the IEEE 1394 bus does; once it is back, a reopen sets the mode again and the
cameras stream from their next exposure (the frames exposed meanwhile never existed).
"""

from __future__ import annotations

import math
import threading

import numpy as np

from impep.config import CameraConfig
from impep.drivers import DeviceLost, DeviceNotFound, DeviceTimeout, StereoCamera, StereoFrame
from impep.drivers.interfaces import Recovery

from .sim.camera_render import Exposure, RenderedPair, StereoRenderer
from .sim.world import World


class RenderedOnRead(StereoFrame):
    """A frame of the simulated pair: exposed at ``t`` (the cameras' and the target's poses
    fixed when it was grabbed, :meth:`StereoRenderer.expose`), its pixels rendered the first
    time ``left``, ``right`` or ``pair`` is read, once (thread-safe). A reader thread drains
    the camera at its frame rate as it must a real one; the frames the live loop skips are
    never rendered, which keeps the simulator's cost at the rate the loop consumes. The image
    noise is drawn from the renderer's generator at render time (in reading order)."""

    def __init__(self, t: float, index: int, renderer: "StereoRenderer", exposure: Exposure):
        object.__setattr__(self, "t", float(t))
        object.__setattr__(self, "index", int(index))
        object.__setattr__(self, "_renderer", renderer)
        object.__setattr__(self, "_exposure", exposure)
        object.__setattr__(self, "_pair", None)
        object.__setattr__(self, "_lock", threading.Lock())

    @property
    def pair(self) -> RenderedPair:
        """The rendered views with their truth."""
        with self._lock:
            if self._pair is None:
                object.__setattr__(self, "_pair", self._renderer.render(exposure=self._exposure))
            return self._pair

    @property
    def pixels_ready(self) -> bool:
        return self._pair is not None

    @property
    def left(self) -> np.ndarray:          # type: ignore[override]
        return self.pair.left.image

    @property
    def right(self) -> np.ndarray:         # type: ignore[override]
        return self.pair.right.image

    def __repr__(self) -> str:
        return f"RenderedOnRead(t={self.t:.4f}, index={self.index}, rendered={self.pixels_ready})"


class FakeStereo(StereoCamera):
    """The simulated Guppy pair behind :class:`StereoCamera` (see the module's timing notes).

    Frames are :class:`RenderedOnRead`: rendered when first read. ``last`` is the
    :class:`RenderedPair` (the truth) of the last frame grabbed.
    """

    def __init__(self, world: World, config: CameraConfig | None = None, *,
                 fps: float | None = None, advance_clock: bool | None = None,
                 drop_rate: float = 0.0, port: str = "fake://", timeout: float = 2.0,
                 buffers: int = 4, pair_tolerance: float = 0.005,
                 max_outage: float | None = None, max_retry: float | None = None,
                 **render_opts) -> None:
        self.config = config or CameraConfig()
        super().__init__(port=port, clock=world.clock, timeout=timeout,
                         fps=fps if fps is not None else self.config.fps,
                         recovery=Recovery.from_options(max_outage, max_retry))
        #: (t_out, t_back) windows on the world's clock while the pair is off the bus
        self.off_bus: list[tuple[float, float]] = []
        self.reopens = 0
        self.world = world
        if not pair_tolerance > 0:
            raise ValueError(f"pair_tolerance must be > 0 s, got {pair_tolerance!r}")
        # both views of a rendered pair share one exposure time: always within the tolerance
        self.pair_tolerance = float(pair_tolerance)
        if not (self.fps > 0 and math.isfinite(self.fps)):
            raise ValueError(f"fps must be a finite rate > 0 frames/s, got {fps!r}")
        if not (isinstance(buffers, int) and buffers >= 1):
            raise ValueError(f"buffers must be a whole number of frames >= 1, got {buffers!r}")
        self.buffers = buffers
        if not 0 <= drop_rate < 1:
            raise ValueError(f"drop_rate must be a probability in [0, 1[, got {drop_rate!r}")
        #: the bus loses a frame now and then (an isochronous packet dropped on IEEE 1394):
        #: each frame is lost with this probability, counted in stats.dropped
        self.drop_rate = float(drop_rate)
        self._drops = world.rng("camera-drops")
        fast = math.isinf(world.clock.rate)
        self.advance_clock = fast if advance_clock is None else bool(advance_clock)
        self.renderer = StereoRenderer(world, self.config, **render_opts)
        self._next = 0               # index of the next frame not yet delivered
        self._last: RenderedOnRead | None = None

    @property
    def last(self) -> RenderedPair | None:
        """The truth of the last frame grabbed (rendering it if nobody has read it yet)."""
        return None if self._last is None else self._last.pair

    # -- the bus fault (the module's notes)
    def drop_off_bus(self, duration: float, at: float | None = None) -> None:
        """Leave the bus at world time ``at`` (now by default) for ``duration`` s."""
        t0 = self.clock.now() if at is None else float(at)
        self.off_bus.append((t0, t0 + float(duration)))
        self.off_bus.sort()

    def unplug(self) -> None:
        """Pull the cable now: off the bus until :meth:`replug` (a window open at its end)."""
        self.off_bus.append((self.clock.now(), math.inf))

    def replug(self) -> None:
        """Plug it back now: every open window closes."""
        now = self.clock.now()
        self.off_bus = [(a, min(b, now)) for a, b in self.off_bus]

    def _off_bus(self, t: float) -> bool:
        return any(a <= t < b for a, b in self.off_bus)

    def _reopen(self) -> None:
        now = self.clock.now()
        if self._off_bus(now) and self.advance_clock and math.isinf(self.clock.rate):
            # the pair drives the clock: waiting for it to come back is time passing
            now = max(b for a, b in self.off_bus if a <= now < b)
            if math.isfinite(now):
                self.clock.advance_to(now)
        if self._off_bus(now):
            raise self.error(DeviceNotFound, "the cameras are not on the bus")
        self.off_bus = [w for w in self.off_bus if w[1] > now]
        # the mode set again; the DMA ring starts empty: the next exposure is the first frame
        self._next = math.floor(now * self.fps + 1e-9) + 1
        self.reopens += 1

    def _grab(self, timeout: float) -> StereoFrame:
        now = self.clock.now()
        if self._off_bus(now):
            raise self.error(DeviceLost, "the cameras left the bus",
                             cause="the cameras left the bus")
        # frames 0 … exposed have been taken; the ring still holds the newest `buffers`
        exposed = math.floor(now * self.fps + 1e-9)
        due = max(self._next, exposed - self.buffers + 1)
        if due > self._next:
            self.stats.dropped += due - self._next
        while self.drop_rate and self._drops.random() < self.drop_rate:
            self.stats.dropped += 1                       # lost on the bus: wait for the next
            due += 1
        t_k = due / self.fps
        if t_k > now and self.advance_clock:              # (a frame in the ring: at once)
            self.clock.advance_to(t_k)
        elif t_k > now and not self.clock.wait_until(t_k, wall_timeout=timeout):
            raise self.error(DeviceTimeout, f"no frame within {timeout:g} s (frame {due} due "
                                            f"at t = {t_k:.3f} s, clock at "
                                            f"{self.clock.now():.3f} s)",
                             "the simulated clock is not advancing: drive it, or let the "
                             "camera advance it (advance_clock=True)")
        if self._off_bus(t_k):
            raise self.error(DeviceLost, "the cameras left the bus",
                             cause="the cameras left the bus")
        frame = RenderedOnRead(t_k, due, self.renderer, self.renderer.expose(t_k))
        self._last = frame
        self._next = due + 1
        return frame

    def true_rig(self, **kw):
        """The rig of the simulated cameras (see :meth:`StereoRenderer.true_rig`)."""
        return self.renderer.true_rig(**kw)

    def info(self) -> dict:
        cam = self.renderer.cameras[0]
        return {"port": self.port, "model": "simulated Guppy pair (ray-cast)",
                "size": [cam.width, cam.height], "fps": self.fps,
                "focal_px": cam.focal_px, "baseline_m": self.renderer.baseline,
                "format": "mono8", "dropped": self.stats.dropped}


def open_fake_stereo(url: str = "fake://", *, world: World | None = None,
                     config: CameraConfig | None = None, **opts) -> FakeStereo:
    """``open_stereo("fake://")``: the simulated pair looking at ``world`` (a fresh world
    of the ``lab`` scenario when none is given)."""
    if world is None:
        world = World.from_scenario("lab")
    return FakeStereo(world, config, port=url, **opts)


# --------------------------------------------------------------------------------------------
# The calibration target's script
