"""The IEEE 1394 (IIDC) backend: two Allied Vision Guppy cameras through libdc1394.

With the Guppy, 640x480 MONO8 is the native mode (the colour Guppy F-036C/F-080C send their
raw Bayer mosaic in it: pass ``bayer=``); ``trigger=True`` switches both cameras to external
trigger mode 0 so that one pulse exposes both (the Guppy's trigger input, Allied Vision Guppy
technical manual, "Trigger modes").
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from typing import Any, Callable

import numpy as np

from impep.clock import Clock, WallClock

from impep.drivers.errors import (DeviceNotFound, DeviceRefused)

log = logging.getLogger("impep.drivers.stereo")

from .libdc1394 import FRAMERATES, MONO8_MODES, Dc1394Bus
from .pairing import PairedStereo, RawFrame, ThreadedSource

def _parse_guids(url: str) -> list[int]:
    rest = url.split("://", 1)[1].strip("/")
    if not rest:
        return []
    try:
        return [int(g, 16) for g in rest.split(",")]
    except ValueError:
        raise ValueError(f"{url!r}: give the cameras' GUIDs in hex, left then right "
                         f"(dc1394://00a0f4a2b3c4d5e6,00a0f4a2b3c4d5e7), or dc1394:// for "
                         f"the first two on the bus") from None


def open_dc1394(url: str, *, mode: str = "640x480_MONO8", fps: float = 15.0,
                trigger: bool = False, bayer: str | None = None,
                pair_tolerance: float = 0.005, buffers: int = 4, clock: Clock | None = None,
                timeout: float = 2.0, bus: Any = None, max_outage: float | None = None,
                max_retry: float | None = None) -> PairedStereo:
    """Open two IIDC cameras through libdc1394 (see the module's table of URLs).

    mode: an IIDC format 0–2 mono8 mode (``640x480_MONO8`` for the Guppy); fps: one of the
    IIDC rates (1.875 … 240); trigger: both cameras wait for the external trigger (mode 0);
    bayer: demosaic raw colour frames (RGGB, GBRG, GRBG, BGGR). ``bus`` replaces the
    libdc1394 bus (tests). A camera that leaves the bus comes back through a reopen with
    the same cameras, mode, rate and trigger (``max_outage``, ``max_retry``: the policy).
    """
    again = dict(mode=mode, fps=fps, trigger=trigger, bayer=bayer, pair_tolerance=pair_tolerance,
                 buffers=buffers, clock=clock, timeout=timeout, bus=None if bus is None else bus)
    if mode not in MONO8_MODES:
        raise ValueError(f"mode {mode!r}: this driver reads 8-bit modes, one of "
                         f"{', '.join(MONO8_MODES)}")
    if float(fps) not in FRAMERATES:
        raise ValueError(f"fps {fps!r}: IIDC rates are {', '.join(f'{r:g}' for r in FRAMERATES)}")
    wanted = _parse_guids(url)
    bus = bus if bus is not None else Dc1394Bus()
    cams: list[Any] = []
    try:
        present = bus.guids()
        listing = ", ".join(f"{g:016x}" for g in present) or "none"
        if wanted:
            missing = [g for g in wanted if g not in present]
            if missing:
                raise DeviceNotFound(f"camera {missing[0]:016x} is not on the IEEE 1394 bus "
                                     f"(cameras there: {listing})", device="stereo", port=url,
                                     hint="check the cable and the GUID")
            if len(wanted) != 2:
                raise ValueError(f"{url!r}: a stereo pair needs two GUIDs, left then right")
        else:
            if len(present) < 2:
                raise DeviceNotFound(f"a stereo pair needs two IIDC cameras on the IEEE 1394 "
                                     f"bus; found {len(present)} ({listing})", device="stereo",
                                     port=url, hint="check both cameras' cables and power")
            wanted = present[:2]
        for g in wanted:
            cams.append(bus.open(g, url))
        for cam in cams:
            modes = cam.supported_modes()
            if mode not in modes:
                raise DeviceRefused(f"camera {cam.guid:016x} ({cam.model}) does not support "
                                    f"mode {mode}; it supports {', '.join(modes)}",
                                    device="stereo", port=url, reply="mode not supported")
            rates = cam.supported_framerates(mode)
            if float(fps) not in rates:
                raise DeviceRefused(f"camera {cam.guid:016x} ({cam.model}) does not support "
                                    f"{fps:g} fps in {mode}; it supports "
                                    f"{', '.join(f'{r:g}' for r in rates)}", device="stereo",
                                    port=url, reply="frame rate not supported")
        for cam in cams:
            cam.configure(mode, float(fps), trigger, buffers)
    except BaseException:
        for cam in cams:
            cam.close()
        if hasattr(bus, "close"):
            bus.close()
        raise
    clk = clock or WallClock()
    sources = []
    for side, cam in zip(("left", "right"), cams):
        sources.append(ThreadedSource(f"{side} {cam.guid:016x}", _dc1394_capture(cam, clk),
                                      buffers, on_close=cam.close))
    closer = sources[1]._on_close

    def close_right_and_bus() -> None:
        closer()
        if hasattr(bus, "close"):
            bus.close()
    sources[1]._on_close = close_right_and_bus
    again["clock"] = clk
    return PairedStereo(sources[0], sources[1], port=url, pair_tolerance=pair_tolerance,
                        bayer=bayer, clock=clk, timeout=timeout,
                        reopen=lambda: open_dc1394(url, **again), max_outage=max_outage,
                        max_retry=max_retry,
                        fps=float(fps), details={"backend": "libdc1394", "mode": mode, "fps": float(fps),
                                 "trigger": trigger,
                                 "cameras": [f"{c.guid:016x} {c.model}" for c in cams]})


def _dc1394_capture(cam, clock: Clock) -> Callable[[threading.Event], RawFrame | None]:
    """Poll the camera's DMA ring; stamp frames on ``clock`` from libdc1394's unix time.

    The ring buffer's stamp (unix time, µs) is moved to ``clock`` by the offset between the
    two clocks, the median of the last 31 readings, so that a thread preempted between
    reading one clock and the other does not shift a frame's time.
    """
    offsets: deque[float] = deque(maxlen=31)

    def capture(stop: threading.Event) -> RawFrame | None:
        got = cam.poll()
        if got is None:
            stop.wait(0.002)
            return None
        img, unix_t, ring_id = got
        offsets.append(clock.now() - time.time())
        return RawFrame(unix_t + float(np.median(offsets)), img, ring_id)
    return capture
