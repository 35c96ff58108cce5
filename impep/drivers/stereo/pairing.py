"""Frame sources and the pairing of a left and a right camera into one stereo stream.

Every backend delivers each camera's frames with a time stamp into its own short queue (a
daemon thread per live camera, so no read ever waits past its timeout); :class:`PairedStereo`
pairs left and right frames whose time stamps agree within ``pair_tolerance`` s and drops the
older frame otherwise. ``stats.dropped`` counts every frame dropped; ``stats.extra`` splits
them into ``unpaired_left``, ``unpaired_right`` and ``overrun_left``/``overrun_right`` (queue
full: the consumer was too slow).

Coming back: a camera whose capture stops (it left the IEEE 1394 bus, the USB device went
away) raises :class:`DeviceLost`; a backend that passes ``reopen`` (a factory opening the
pair again as it was opened: the same cameras, mode, rate, trigger) lets the pair's
``_reopen`` replace both sources, so the recovery policy of
:mod:`impep.drivers.interfaces` brings the pair back with its camera mode set again.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from impep.clock import Clock

from impep.drivers.errors import DeviceError, DeviceLost, DeviceTimeout
from impep.drivers.interfaces import Recovery, StereoCamera
from impep.drivers.samples import StereoFrame

log = logging.getLogger("impep.drivers.stereo")


#: OpenCV's Bayer conversion codes are named after the second row's second and third pixels,
#: so a sensor whose mosaic starts R G / G B (RGGB) is COLOR_BayerBG2BGR (OpenCV cvtColor
#: documentation, "Bayer → RGB").
_BAYER_CODES = {"RGGB": "COLOR_BayerBG2BGR", "GBRG": "COLOR_BayerGR2BGR",
                "GRBG": "COLOR_BayerGB2BGR", "BGGR": "COLOR_BayerRG2BGR"}


@dataclass(frozen=True)
class RawFrame:
    """One camera's frame: t (s, on the driver's clock), image (H, W[, 3]) uint8, seq (the
    camera's own frame number)."""

    t: float
    image: np.ndarray
    seq: int = 0


def demosaic(image: np.ndarray, pattern: str | None) -> np.ndarray:
    """A raw Bayer mosaic (H, W) uint8 → BGR (H, W, 3); unchanged if ``pattern`` is None."""
    if pattern is None:
        return image
    import cv2
    key = pattern.upper()
    if key not in _BAYER_CODES:
        raise ValueError(f"bayer pattern {pattern!r}; use one of {', '.join(_BAYER_CODES)}")
    return cv2.cvtColor(image, getattr(cv2, _BAYER_CODES[key]))


# --------------------------------------------------------------------------------------------
# Frame sources


class FrameSource:
    """One camera's frames in arrival order. ``next(timeout)`` returns the oldest frame not
    yet taken, or raises :class:`DeviceTimeout`."""

    name = "camera"

    def next(self, timeout: float) -> RawFrame:
        raise NotImplementedError

    def close(self) -> None:
        pass

    def info(self) -> dict[str, Any]:
        return {}


class ThreadedSource(FrameSource):
    """Runs ``capture(stop_event) -> RawFrame | None`` in a daemon thread into a queue of
    ``buffers`` frames; a frame arriving to a full queue pushes out the oldest (counted in
    ``overruns``). ``capture`` returns None when it has nothing yet (it must return within
    about 0.1 s so that close() is prompt) and raises to end the stream."""

    def __init__(self, name: str, capture: Callable[[threading.Event], RawFrame | None],
                 buffers: int = 4, on_close: Callable[[], None] | None = None) -> None:
        self.name = name
        self._capture = capture
        self._queue: deque[RawFrame] = deque()
        self._buffers = int(buffers)
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._on_close = on_close
        self.overruns = 0
        self.frames = 0
        self._thread = threading.Thread(target=self._run, name=f"impep-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                frame = self._capture(self._stop)
                if frame is None:
                    continue
                with self._cond:
                    if len(self._queue) >= self._buffers:
                        self._queue.popleft()
                        self.overruns += 1
                    self._queue.append(frame)
                    self.frames += 1
                    self._cond.notify_all()
        except BaseException as exc:  # handed to the reader
            with self._cond:
                self._error = exc
                self._cond.notify_all()

    def next(self, timeout: float) -> RawFrame:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not self._queue:
                if self._error is not None:
                    err = self._error
                    if isinstance(err, DeviceError):
                        raise err
                    raise DeviceError(f"capture stopped: {err}", device="stereo",
                                      port=self.name)
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise DeviceTimeout(f"no frame from the {self.name} camera within "
                                        f"{timeout:g} s", device="stereo", port=self.name,
                                        hint="check the cable, the trigger and the frame rate")
                self._cond.wait(remaining)
            return self._queue.popleft()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        if self._on_close is not None:
            self._on_close()

    def info(self) -> dict[str, Any]:
        return {"frames": self.frames, "overruns": self.overruns}


# --------------------------------------------------------------------------------------------
# The pair


class PairedStereo(StereoCamera):
    """A :class:`StereoCamera` from two :class:`FrameSource` objects, paired by time stamp.

    The older of two frames whose stamps differ by more than ``pair_tolerance`` seconds is
    dropped (it has no partner: its partner was lost or the cameras are not triggered
    together), and the next frame of that camera is read, until a pair agrees or ``timeout``
    passes. ``bayer`` demosaics both images (RGGB, GBRG, GRBG, BGGR).
    """

    def __init__(self, left: FrameSource, right: FrameSource, *, port: str,
                 pair_tolerance: float = 0.005, bayer: str | None = None,
                 clock: Clock | None = None, timeout: float = 2.0,
                 details: dict[str, Any] | None = None, fps: float | None = None,
                 reopen: Callable[[], "PairedStereo"] | None = None,
                 max_outage: float | None = None, max_retry: float | None = None) -> None:
        if not pair_tolerance > 0:
            raise ValueError(f"pair_tolerance must be > 0 s, got {pair_tolerance!r}")
        if bayer is not None and bayer.upper() not in _BAYER_CODES:
            raise ValueError(f"bayer pattern {bayer!r}; use one of {', '.join(_BAYER_CODES)}")
        super().__init__(port=port, clock=clock, timeout=timeout, fps=fps,
                         recovery=Recovery.from_options(max_outage, max_retry))
        self._factory = reopen
        self.left, self.right = left, right
        self.pair_tolerance = float(pair_tolerance)
        self.bayer = bayer
        self.details = dict(details or {})
        self._pending: list[RawFrame | None] = [None, None]
        self._index = 0
        for key in ("unpaired_left", "unpaired_right"):
            self.stats.extra[key] = 0

    def _take(self, side: int, deadline: float) -> RawFrame:
        frame = self._pending[side]
        if frame is not None:
            self._pending[side] = None
            return frame
        src = self.left if side == 0 else self.right
        try:
            return src.next(max(deadline - time.monotonic(), 0.0))
        except (DeviceTimeout, DeviceLost):
            raise
        except DeviceError as exc:   # its capture stopped: the camera went away
            raise self.error(DeviceLost, f"the {src.name} camera stopped: {exc.message}",
                             "check its cable and power",
                             cause=f"the {src.name} camera stopped") from None

    def _reopen(self) -> None:
        """Open the pair again with the backend's factory (the module's notes)."""
        if self._factory is None:
            super()._reopen()
        new = self._factory()
        old = (self.left, self.right)
        self.left, self.right = new.left, new.right
        self.details = new.details
        self._pending = [None, None]
        new._closed = True           # its sources are this pair's now
        for src in old:
            try:
                src.close()
            except Exception as exc:  # pragma: no cover - the old camera is gone anyway
                self.log.debug("closing the lost %s: %s", src.name, exc)

    def _grab(self, timeout: float) -> StereoFrame:
        deadline = time.monotonic() + timeout
        fl = self._take(0, deadline)
        try:
            fr = self._take(1, deadline)
        except DeviceError:
            self._pending[0] = fl         # keep it: its partner may still come
            raise
        while abs(fl.t - fr.t) > self.pair_tolerance:
            if fl.t < fr.t:
                self.stats.extra["unpaired_left"] += 1
                self.stats.dropped += 1
                try:
                    fl = self._take(0, deadline)
                except DeviceTimeout:
                    self._pending[1] = fr
                    raise
            else:
                self.stats.extra["unpaired_right"] += 1
                self.stats.dropped += 1
                try:
                    fr = self._take(1, deadline)
                except DeviceTimeout:
                    self._pending[0] = fl
                    raise
        self._sync_overruns()
        index = self._index
        self._index += 1
        return StereoFrame(0.5 * (fl.t + fr.t), demosaic(fl.image, self.bayer),
                           demosaic(fr.image, self.bayer), index)

    def _sync_overruns(self) -> None:
        for name, src in (("overrun_left", self.left), ("overrun_right", self.right)):
            n = getattr(src, "overruns", 0)
            old = self.stats.extra.get(name, 0)
            if n > old:
                self.stats.dropped += n - old
                self.stats.overruns += n - old
                self.stats.extra[name] = n

    def _close(self) -> None:
        for src in (self.left, self.right):
            try:
                src.close()
            except Exception as exc:  # pragma: no cover - best effort on the way out
                self.log.warning("closing %s: %s", src.name, exc)

    def info(self) -> dict[str, Any]:
        out = {"port": self.port, "pair_tolerance_s": self.pair_tolerance,
               "bayer": self.bayer, "frames": self.stats.samples,
               "dropped": self.stats.dropped, **self.stats.extra, **self.details}
        out["left"] = {"name": self.left.name, **self.left.info()}
        out["right"] = {"name": self.right.name, **self.right.info()}
        return out
