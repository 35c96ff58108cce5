"""The OpenCV backend: two ``cv2.VideoCapture`` devices, or one delivering side-by-side pairs.
"""

from __future__ import annotations

import glob
import logging
import threading
import time
from collections import deque
from typing import Any

import numpy as np

from impep.clock import Clock, WallClock

from impep.drivers.errors import (DeviceNotFound)

log = logging.getLogger("impep.drivers.stereo")

from .pairing import FrameSource, PairedStereo, RawFrame, ThreadedSource

#: s of failing reads after which a video device counts as gone (an unplugged V4L2 device
#: fails every read at once; a slow one still delivers within a frame period or two)
LOST_AFTER_S = 1.0

def _video_devices() -> str:
    devs = sorted(glob.glob("/dev/video*"))
    return ", ".join(devs) if devs else "none"


def open_opencv(url: str, *, width: int | None = 640, height: int | None = 480,
                fps: float | None = None, pair_tolerance: float = 0.02,
                bayer: str | None = None, buffers: int = 4, clock: Clock | None = None,
                timeout: float = 2.0, api: str = "V4L2", max_outage: float | None = None,
                max_retry: float | None = None) -> PairedStereo:
    """Open ``opencv://L,R`` (two devices) or ``opencv://N`` (one side-by-side device).

    Frames are stamped on arrival (host clock); two USB cameras are not exposed together,
    hence the looser default ``pair_tolerance`` (20 ms). ``api``: the VideoCapture backend
    (``V4L2``, ``ANY`` …). A device that stops delivering for ``LOST_AFTER_S`` is lost; the
    pair comes back through a reopen with the same size and rate (``max_outage``,
    ``max_retry``: the policy).
    """
    import cv2
    rest = url.split("://", 1)[1].strip("/")
    try:
        indices = [int(x) for x in rest.split(",")] if rest else []
    except ValueError:
        indices = []
    if len(indices) not in (1, 2):
        raise ValueError(f"{url!r}: give the device indices, left then right (opencv://0,1), "
                         f"or one side-by-side device (opencv://0)")
    backend = getattr(cv2, f"CAP_{api.upper()}", None)
    if backend is None:
        raise ValueError(f"api {api!r}: not an OpenCV VideoCapture backend (V4L2, ANY, …)")
    caps = []
    for idx in indices:
        cap = cv2.VideoCapture(idx, backend)
        if not cap.isOpened():
            for c in caps:
                c.release()
            cap.release()
            raise DeviceNotFound(f"video device {idx} cannot be opened (video devices here: "
                                 f"{_video_devices()})", device="stereo", port=url,
                                 hint="check the index, the cable and the permissions")
        for prop, value in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT,
                            height), (cv2.CAP_PROP_FPS, fps)):
            if value:
                cap.set(prop, value)
        caps.append(cap)
    clk = clock or WallClock()

    def reader(cap, part: int | None):
        failing = [None]

        def capture(stop: threading.Event) -> RawFrame | None:
            ok, img = cap.read()
            t = clk.now()
            if not ok:
                now = time.monotonic()
                failing[0] = failing[0] or now
                if now - failing[0] > LOST_AFTER_S:   # unplugged: reads fail at once, forever
                    raise DeviceNotFound(f"no frame for {LOST_AFTER_S:g} s", device="stereo",
                                         port=url)
                stop.wait(0.05)
                return None
            failing[0] = None
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if bayer is None else img[..., 0]
            if part is not None:
                half = img.shape[1] // 2
                img = img[:, :half] if part == 0 else img[:, half:]
            return RawFrame(t, np.ascontiguousarray(img))
        return capture

    if len(caps) == 2:
        left = ThreadedSource(f"left video{indices[0]}", reader(caps[0], None), buffers,
                              on_close=caps[0].release)
        right = ThreadedSource(f"right video{indices[1]}", reader(caps[1], None), buffers,
                               on_close=caps[1].release)
    else:
        both = _SplitSource(f"video{indices[0]}", reader(caps[0], None), buffers,
                            caps[0].release)
        left, right = both.sides()
    again = dict(width=width, height=height, fps=fps, pair_tolerance=pair_tolerance,
                 bayer=bayer, buffers=buffers, clock=clk, timeout=timeout, api=api)
    return PairedStereo(left, right, port=url, pair_tolerance=pair_tolerance, bayer=bayer,
                        clock=clk, timeout=timeout,
                        reopen=lambda: open_opencv(url, **again), max_outage=max_outage,
                        max_retry=max_retry,
                        fps=fps, details={"backend": "opencv", "devices": indices})


class _SplitSource:
    """One side-by-side device read by one thread, offered as a left and a right source."""

    def __init__(self, name: str, capture, buffers: int, release) -> None:
        self._src = ThreadedSource(name, capture, buffers, on_close=release)
        self._lock = threading.Lock()
        self._halves: list[deque[RawFrame]] = [deque(), deque()]

    def _next(self, side: int, timeout: float) -> RawFrame:
        with self._lock:
            if not self._halves[side]:
                f = self._src.next(timeout)
                half = f.image.shape[1] // 2
                self._halves[0].append(RawFrame(f.t, f.image[:, :half], f.seq))
                self._halves[1].append(RawFrame(f.t, f.image[:, half:], f.seq))
            return self._halves[side].popleft()

    def sides(self) -> tuple[FrameSource, FrameSource]:
        outer = self

        class Side(FrameSource):
            def __init__(self, side: int) -> None:
                self.side = side
                self.name = f"{'left' if side == 0 else 'right'} half of {outer._src.name}"
                self.overruns = 0

            def next(self, timeout: float) -> RawFrame:
                return outer._next(self.side, timeout)

            def close(self) -> None:
                if self.side == 1:
                    outer._src.close()

            def info(self) -> dict[str, Any]:
                return outer._src.info()
        return Side(0), Side(1)
