"""One reader thread per streaming device, and the newest output each keeps for the loop.
"""


import math
import threading
import time
from typing import Any, Callable

import numpy as np

from impep.drivers.errors import DeviceTimeout


class Reader(threading.Thread):
    """Calls ``fetch()`` in a loop and hands each result to ``consume``; remembers the first
    device error so the loop can stop with it. ``watermark`` is the device time up to which
    data has been consumed. ``tap`` (optional) sees each item as it arrives (the bag
    recording: it must not block)."""

    def __init__(self, name: str, fetch: Callable[[], Any], consume: Callable[[Any], float],
                 tap: Callable[[Any], None] | None = None):
        super().__init__(name=f"reader-{name}", daemon=True)
        self.device = name
        self.fetch = fetch
        self.consume = consume
        self.tap = tap
        self.error: Exception | None = None
        self.watermark = -math.inf
        self.count = 0
        self._halted = threading.Event()
        self._cond = threading.Condition()

    def run(self) -> None:
        # (readers keep the loop's priority: lowered, they delivered frames late)
        while not self._halted.is_set():
            try:
                item = self.fetch()
            except DeviceTimeout:
                continue            # nothing this time; the loop decides what is too late
            except Exception as exc:  # a device that failed: report it, stop reading
                if not self._halted.is_set():
                    self.error = exc
                with self._cond:
                    self._cond.notify_all()
                return
            if self.tap is not None:
                self.tap(item)
            t = self.consume(item)
            with self._cond:
                self.watermark = max(self.watermark, t)
                self.count += 1
                self._cond.notify_all()

    def wait_for(self, t: float, wall_timeout: float) -> bool:
        """Block until data up to device time ``t`` is in (or an error, or the timeout)."""
        end = time.monotonic() + wall_timeout
        with self._cond:
            while self.watermark < t and self.error is None and not self._halted.is_set():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
        return self.watermark >= t

    def stop(self) -> None:
        self._halted.set()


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
    """Binaural cue vectors since the last step (each with its time)."""

    def __init__(self, stream) -> None:
        self.stream = stream
        self.items: list = []
        self.tap: Callable[[list], None] | None = None    # sees each block's cue vectors
        self._lock = threading.Lock()

    def put(self, block) -> float:
        cues = self.stream.push(block.data, block.t)
        if self.tap is not None and cues:
            self.tap(cues)
        with self._lock:
            self.items.extend(cues)
        return float(block.t + len(block.data) / block.samplerate)

    def take(self) -> list:
        with self._lock:
            out, self.items = self.items, []
        return out


class InertialState:
    """The vestibular filter fed sample by sample; its latest estimate."""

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
            if self._last_t is None:
                self.filt.initialise(np.asarray(s.acc, float))
            else:
                self.estimate = self.filt.update(np.asarray(s.gyr, float),
                                                 np.asarray(s.acc, float), dt)
        if self.tap is not None and self.estimate is not None:
            self.tap((s.t_device if s.t_device is not None else s.t, self.estimate))
        self._last_t = s.t_device if s.t_device is not None else s.t
        return float(s.t_device if s.t_device is not None else s.t)
