"""One reader thread per streaming device, and the newest output each keeps for the loop.

A device that goes away (:class:`~impep.drivers.errors.DeviceLost`: its driver reconnects,
see :mod:`impep.drivers.interfaces`) is a gap, not a failure: the reader keeps calling (each
call waits for the device within its timeout) and copies the driver's own outages, with
their times on the device's clock, into the run's :class:`~.summary.Gaps` (so an outage the
driver recovered from within one call is a gap too). A sensor given up
(:class:`~impep.drivers.errors.DeviceGone`) leaves its gap open to the end of the run and
its reader stops; only other errors stop the loop. :class:`PtuWatch` does the same for the
PTU, which has no reader: the loop asks it for the head's position each step.
"""


import math
import threading
import time
from typing import Any, Callable

import numpy as np

from impep.drivers.errors import DeviceGone, DeviceLost, DeviceTimeout
from impep.sched import lower_priority

from .summary import Gaps


#: what the loop's frame wait returns while the cameras are away (the step runs without them)
NO_FRAME = object()


class Reader(threading.Thread):
    """Calls ``fetch()`` in a loop and hands each result to ``consume``; remembers the first
    device error so the loop can stop with it. ``watermark`` is the device time up to which
    data has been consumed. ``tap`` (optional) sees each item as it arrives (the bag
    recording: it must not block)."""

    def __init__(self, name: str, fetch: Callable[[], Any], consume: Callable[[Any], float],
                 tap: Callable[[Any], None] | None = None, gaps: Gaps | None = None,
                 clock=None, source=None, nice: int = 0):
        super().__init__(name=f"reader-{name}", daemon=True)
        self.nice = int(nice)
        self.device = name
        self.fetch = fetch
        self.consume = consume
        self.tap = tap
        self.gaps = gaps if gaps is not None else Gaps()
        self.clock = clock
        self.error: Exception | None = None
        self.watermark = -math.inf
        self.count = 0
        self.lost = False          # the device is away (a gap is open)
        self.gone = False          # given up: away to the end of the run
        #: the driver whose outages are the gaps (an outage shorter than a read's timeout
        #: never reaches the reader as an error: the driver came back within the call)
        self.source = source
        self._outages_seen = 0
        self._halted = threading.Event()
        self._cond = threading.Condition()

    def _now(self) -> float:
        return self.clock.now() if self.clock is not None else time.monotonic()

    def run(self) -> None:
        # (readers keep the loop's priority, but for one the loop never waits for: lowered,
        # they delivered frames late)
        lower_priority(self.nice)
        while not self._halted.is_set():
            try:
                item = self.fetch()
            except DeviceLost as exc:   # (before the timeouts: a silent unit is both)
                if not self.lost:
                    self.lost = True   # (from when the driver saw it: the call then waited)
                    t = exc.t_lost if exc.t_lost is not None else self._now()
                    self.gaps.open(self.device, min(t, self._now()), exc.cause or exc.message)
                sync_outages(self.source, self.device, self.gaps, self)
                if isinstance(exc, DeviceGone):
                    self.gone = True
                with self._cond:
                    self._cond.notify_all()
                if self.gone:
                    return
                self._halted.wait(0.005)   # (the call itself waited for the device)
                continue
            except DeviceTimeout:
                continue            # nothing this time; the loop decides what is too late
            except Exception as exc:  # a device that failed: report it, stop reading
                if not self._halted.is_set():
                    self.error = exc
                with self._cond:
                    self._cond.notify_all()
                return
            sync_outages(self.source, self.device, self.gaps, self)
            if self.lost:
                self.lost = False
                self.gaps.close(self.device, self._now())
            if self.tap is not None:
                self.tap(item)
            t = self.consume(item)
            with self._cond:
                self.watermark = max(self.watermark, t)
                self.count += 1
                self._cond.notify_all()

    def caught_up(self, t: float) -> bool:
        """Everything the device has up to device time ``t`` is in: consumed, or (a replay
        waiting for a later item) there is nothing more before ``t``."""
        until = self.source.delivered_until() if self.source is not None else -math.inf
        return self.watermark >= t or until > t

    def wait_for(self, t: float, wall_timeout: float) -> bool:
        """Block until data up to device time ``t`` is in (or an error, or the timeout)."""
        end = time.monotonic() + wall_timeout
        with self._cond:
            while (not self.caught_up(t) and self.error is None and not self.lost
                   and not self._halted.is_set()):
                left = end - time.monotonic()
                if left <= 0:
                    return False
                # (a replay's wait for a later item notifies nobody: looked at again soon)
                self._cond.wait(min(left, 0.005))
        return self.caught_up(t)

    def stop(self) -> None:
        self._halted.set()


def sync_outages(dev, name: str, gaps: Gaps, owner) -> None:
    """Copy the driver's outages not yet seen by ``owner`` (``_outages_seen``) into ``gaps``
    with the driver's own times (the device's clock)."""
    outs = getattr(dev, "outages", None)
    if not outs:
        return
    while owner._outages_seen < len(outs):
        o = outs[owner._outages_seen]
        gaps.record(name, o.t_lost, o.t_back, o.cause)
        if o.t_back is None:
            return                   # still away: looked at again on the next call
        owner._outages_seen += 1


class PtuGone(Exception):
    """The PTU has been away longer than the run allows (``runtime.ptu_outage_s``)."""


class PtuWatch:
    """The head's position for each step, through the PTU going away and coming back.

    :meth:`pose` returns (pan, tilt), or None while the PTU is away (the step is held: the
    head's pose is unknown and the loop must not command it blind); it opens and closes the
    PTU's gap, and raises :class:`PtuGone` once the PTU has been away longer than
    ``outage_s`` (s of the run's clock) or its driver gave up.
    """

    def __init__(self, ptu, gaps: Gaps, clock, outage_s: float) -> None:
        self.ptu = ptu
        self.gaps = gaps
        self.clock = clock
        self.outage_s = float(outage_s)
        self.away_since: float | None = None
        self._outages_seen = 0

    @property
    def away(self) -> bool:
        return self.away_since is not None

    def lost(self, exc: DeviceLost) -> None:
        """A PTU call raised ``exc``: open the gap (the loop stops commanding)."""
        if self.away_since is None:
            now = self.clock.now()
            self.away_since = min(now, exc.t_lost) if exc.t_lost is not None else now
            self.gaps.open("ptu", self.away_since, exc.cause or exc.message)
        if isinstance(exc, DeviceGone):
            raise PtuGone(f"the PTU is gone ({exc})") from None

    def pose(self) -> tuple[float, float] | None:
        try:
            pan, tilt = self.ptu.position()
        except DeviceLost as exc:
            self.lost(exc)
            sync_outages(self.ptu, "ptu", self.gaps, self)
            away = self.clock.now() - self.away_since
            if away > self.outage_s:
                raise PtuGone(f"the PTU has been away for {away:.1f} s, longer than "
                              f"runtime.ptu_outage_s = {self.outage_s:g} s ({exc.cause or exc})"
                              ) from None
            return None
        sync_outages(self.ptu, "ptu", self.gaps, self)
        if self.away_since is not None:
            self.away_since = None
            self.gaps.close("ptu", self.clock.now())
        return pan, tilt


class LatestFrame:
    """The newest stereo frame and its sequence number."""

    def __init__(self) -> None:
        self.frame = None
        self.seq = 0
        self._lock = threading.Lock()

    def put(self, frame) -> float:
        with self._lock:
            self.frame = frame
            self.seq += 1
        return float(frame.t)

    def get(self):
        with self._lock:
            return self.frame, self.seq


class CueBuffer:
    """Binaural cue vectors since the last step (each with its time). ``known_until``: told
    each block's end before its cues are computed (see
    :class:`~.audition.RecordedHeadMotion`)."""

    def __init__(self, stream, known_until: Callable[[float], None] | None = None) -> None:
        self.stream = stream
        self.items: list = []                 # (the end of the block that completed it, cue)
        self.tap: Callable[[list], None] | None = None    # sees each block's cue vectors
        self.known_until = known_until
        self._lock = threading.Lock()

    def put(self, block) -> float:
        t_end = float(block.t + len(block.data) / block.samplerate)
        if self.known_until is not None:
            self.known_until(t_end)
        cues = self.stream.push(block.data, block.t)
        if self.tap is not None and cues:
            self.tap(cues)
        with self._lock:
            self.items.extend((t_end, c) for c in cues)
        return t_end

    def take(self, until: float | None = None) -> list:
        """The cues heard so far (``until``: only those of blocks ending by then, for a
        reader that runs ahead of the steps)."""
        with self._lock:
            if until is None:
                out, self.items = self.items, []
            else:
                out = [e for e in self.items if e[0] <= until]
                self.items = self.items[len(out):]
        return [c for _, c in out]


class InertialState:
    """The vestibular filter fed sample by sample; its latest estimate. After a gap of more
    than ``GAP_S`` (the unit away) the filter starts again from the gravity it feels: no
    integration step spans an outage."""

    GAP_S = 0.5

    def __init__(self, filt) -> None:
        self.filt = filt
        self.estimate = None
        self._last_t: float | None = None
        self.tap: Callable[[tuple], None] | None = None   # sees (t, estimate) per sample
        self._lock = threading.Lock()

    def put(self, s) -> float:
        dt = None if self._last_t is None else max(1e-4, s.t_device - self._last_t
                                                   if s.t_device is not None else 0.01)
        with self._lock:
            if self._last_t is None or (dt is not None and dt > self.GAP_S):
                self.filt.initialise(np.asarray(s.acc, float))
            else:
                self.estimate = self.filt.update(np.asarray(s.gyr, float),
                                                 np.asarray(s.acc, float), dt)
        if self.tap is not None and self.estimate is not None:
            self.tap((s.t_device if s.t_device is not None else s.t, self.estimate))
        self._last_t = s.t_device if s.t_device is not None else s.t
        return float(s.t_device if s.t_device is not None else s.t)
