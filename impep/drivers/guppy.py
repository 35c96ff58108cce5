"""The stereo pair: two Allied Vision Guppy cameras (IEEE 1394 IIDC) or any other pair.

Backends (the scheme of the URL, see :func:`impep.drivers.base.open_stereo`):

=========================  ===================================================================
``dc1394://``              the first two IIDC cameras on the bus (GUID order: left, right)
``dc1394://GL,GR``         the cameras with these GUIDs (hex), left then right
``opencv://0,1``           two ``cv2.VideoCapture`` devices (V4L2 on Linux), left and right
``opencv://0``             one device delivering side-by-side pairs (split in the middle)
``replay://DIR``           a recording: DIR/left_000123.png, DIR/right_000123.png and
                           DIR/timestamps.csv (``index,t_left,t_right``), see :func:`record`
=========================  ===================================================================

Every backend delivers each camera's frames with a time stamp into its own short queue (a
daemon thread per live camera, so no read ever waits past its timeout); :class:`PairedStereo`
pairs left and right frames whose time stamps agree within ``pair_tolerance`` s and drops the
older frame otherwise. ``stats.dropped`` counts every frame dropped; ``stats.extra`` splits
them into ``unpaired_left``, ``unpaired_right`` and ``overrun_left``/``overrun_right`` (queue
full: the consumer was too slow).

libdc1394 (v2, Debian package libdc1394-25) is reached through ctypes; the constants and
structure layouts below are those of its headers ``dc1394/types.h``, ``video.h``,
``capture.h``, ``control.h`` (libdc1394 2.2). With the Guppy, 640×480 MONO8 is the native
mode (the colour Guppy F-036C/F-080C send their raw Bayer mosaic in it: pass ``bayer=``);
``trigger=True`` switches both cameras to external trigger mode 0 so that one pulse exposes
both (the Guppy's trigger input, Allied Vision Guppy technical manual, "Trigger modes").
"""

from __future__ import annotations

import csv
import ctypes
import ctypes.util
import glob
import logging
import os
import re
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from impep.clock import Clock, WallClock

from .base import (DeviceError, DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError,
                   StereoCamera, StereoFrame)

log = logging.getLogger("impep.drivers.guppy")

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
                 details: dict[str, Any] | None = None) -> None:
        if not pair_tolerance > 0:
            raise ValueError(f"pair_tolerance must be > 0 s, got {pair_tolerance!r}")
        if bayer is not None and bayer.upper() not in _BAYER_CODES:
            raise ValueError(f"bayer pattern {bayer!r}; use one of {', '.join(_BAYER_CODES)}")
        super().__init__(port=port, clock=clock, timeout=timeout)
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
        return src.next(max(deadline - time.monotonic(), 0.0))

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


# --------------------------------------------------------------------------------------------
# libdc1394 through ctypes

DC1394_SUCCESS = 0
DC1394_ON, DC1394_OFF = 1, 0
DC1394_CAPTURE_POLICY_POLL = 673          # capture.h: WAIT = 672, POLL
DC1394_CAPTURE_FLAGS_DEFAULT = 0x04       # capture.h
DC1394_ISO_SPEED_400 = 2                  # types.h: 100 = 0, 200, 400, 800 …
DC1394_TRIGGER_MODE_0 = 384               # control.h
DC1394_TRIGGER_SOURCE_0 = 576             # control.h
DC1394_VIDEO_MODE_NUM = 32                # types.h: 160x120_YUV444 = 64 … FORMAT7_7 = 95
DC1394_FRAMERATE_NUM = 8

#: video modes (types.h, dc1394video_mode_t; 160x120_YUV444 = 64 and on in this order)
VIDEO_MODES = {name: 64 + i for i, name in enumerate((
    "160x120_YUV444", "320x240_YUV422", "640x480_YUV411", "640x480_YUV422", "640x480_RGB8",
    "640x480_MONO8", "640x480_MONO16", "800x600_YUV422", "800x600_RGB8", "800x600_MONO8",
    "1024x768_YUV422", "1024x768_RGB8", "1024x768_MONO8", "800x600_MONO16",
    "1024x768_MONO16", "1280x960_YUV422", "1280x960_RGB8", "1280x960_MONO8",
    "1600x1200_YUV422", "1600x1200_RGB8", "1600x1200_MONO8", "1280x960_MONO16",
    "1600x1200_MONO16", "EXIF", "FORMAT7_0", "FORMAT7_1", "FORMAT7_2", "FORMAT7_3",
    "FORMAT7_4", "FORMAT7_5", "FORMAT7_6", "FORMAT7_7"))}
#: frame rates (types.h, dc1394framerate_t; 1.875 = 32 …)
FRAMERATES = {1.875: 32, 3.75: 33, 7.5: 34, 15.0: 35, 30.0: 36, 60.0: 37, 120.0: 38,
              240.0: 39}
MONO8_MODES = {k: v for k, v in VIDEO_MODES.items() if k.endswith("MONO8")}


class _CameraId(ctypes.Structure):
    _fields_ = [("unit", ctypes.c_uint16), ("guid", ctypes.c_uint64)]


class _CameraList(ctypes.Structure):
    _fields_ = [("num", ctypes.c_uint32), ("ids", ctypes.POINTER(_CameraId))]


class _VideoModes(ctypes.Structure):
    _fields_ = [("num", ctypes.c_uint32), ("modes", ctypes.c_int * DC1394_VIDEO_MODE_NUM)]


class _Framerates(ctypes.Structure):
    _fields_ = [("num", ctypes.c_uint32), ("framerates", ctypes.c_int * DC1394_FRAMERATE_NUM)]


class _Camera(ctypes.Structure):
    _fields_ = [("guid", ctypes.c_uint64), ("unit", ctypes.c_int),
                ("unit_spec_ID", ctypes.c_uint32), ("unit_sw_version", ctypes.c_uint32),
                ("unit_sub_sw_version", ctypes.c_uint32),
                ("command_registers_base", ctypes.c_uint32),
                ("unit_directory", ctypes.c_uint32),
                ("unit_dependent_directory", ctypes.c_uint32),
                ("advanced_features_csr", ctypes.c_uint64),
                ("PIO_control_csr", ctypes.c_uint64), ("SIO_control_csr", ctypes.c_uint64),
                ("strobe_control_csr", ctypes.c_uint64),
                ("format7_csr", ctypes.c_uint64 * 8), ("iidc_version", ctypes.c_int),
                ("vendor", ctypes.c_char_p), ("model", ctypes.c_char_p)]


class _VideoFrame(ctypes.Structure):
    _fields_ = [("image", ctypes.c_void_p), ("size", ctypes.c_uint32 * 2),
                ("position", ctypes.c_uint32 * 2), ("color_coding", ctypes.c_int),
                ("color_filter", ctypes.c_int), ("yuv_byte_order", ctypes.c_uint32),
                ("data_depth", ctypes.c_uint32), ("stride", ctypes.c_uint32),
                ("video_mode", ctypes.c_int), ("total_bytes", ctypes.c_uint64),
                ("image_bytes", ctypes.c_uint32), ("padding_bytes", ctypes.c_uint32),
                ("packet_size", ctypes.c_uint32), ("packets_per_frame", ctypes.c_uint32),
                ("timestamp", ctypes.c_uint64), ("frames_behind", ctypes.c_uint32),
                ("camera", ctypes.c_void_p), ("id", ctypes.c_uint32),
                ("allocated_image_bytes", ctypes.c_uint64), ("little_endian", ctypes.c_int),
                ("data_in_padding", ctypes.c_int)]


def load_libdc1394(name: str | None = None) -> ctypes.CDLL:
    """The libdc1394 shared library, or :class:`DeviceNotFound` saying how to install it."""
    path = name or ctypes.util.find_library("dc1394")
    if not path:
        raise DeviceNotFound("libdc1394 is not installed", device="stereo", port="dc1394://",
                             hint="install the Debian package libdc1394-25 "
                                  "(apt-get install libdc1394-25)")
    try:
        lib = ctypes.CDLL(path)
    except OSError as exc:
        raise DeviceNotFound(f"libdc1394 ({path}) cannot be loaded: {exc}", device="stereo",
                             port="dc1394://", hint="reinstall libdc1394-25") from None
    P = ctypes.POINTER
    sig = {"dc1394_new": (ctypes.c_void_p, []),
           "dc1394_free": (None, [ctypes.c_void_p]),
           "dc1394_camera_enumerate": (ctypes.c_int, [ctypes.c_void_p,
                                                      P(P(_CameraList))]),
           "dc1394_camera_free_list": (None, [P(_CameraList)]),
           "dc1394_camera_new": (P(_Camera), [ctypes.c_void_p, ctypes.c_uint64]),
           "dc1394_camera_free": (None, [P(_Camera)]),
           "dc1394_video_get_supported_modes": (ctypes.c_int, [P(_Camera), P(_VideoModes)]),
           "dc1394_video_get_supported_framerates": (ctypes.c_int, [P(_Camera), ctypes.c_int,
                                                                    P(_Framerates)]),
           "dc1394_video_set_iso_speed": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_video_set_mode": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_video_set_framerate": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_video_set_transmission": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_external_trigger_set_power": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_external_trigger_set_mode": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_external_trigger_set_source": (ctypes.c_int, [P(_Camera), ctypes.c_int]),
           "dc1394_capture_setup": (ctypes.c_int, [P(_Camera), ctypes.c_uint32,
                                                   ctypes.c_uint32]),
           "dc1394_capture_stop": (ctypes.c_int, [P(_Camera)]),
           "dc1394_capture_dequeue": (ctypes.c_int, [P(_Camera), ctypes.c_int,
                                                     P(P(_VideoFrame))]),
           "dc1394_capture_enqueue": (ctypes.c_int, [P(_Camera), P(_VideoFrame)]),
           "dc1394_error_get_string": (ctypes.c_char_p, [ctypes.c_int])}
    for fname, (res, args) in sig.items():
        try:
            fn = getattr(lib, fname)
        except AttributeError:
            raise DeviceNotFound(f"{path} has no {fname}: not libdc1394 version 2",
                                 device="stereo", port="dc1394://",
                                 hint="install libdc1394-25") from None
        fn.restype, fn.argtypes = res, args
    return lib


class Dc1394Bus:
    """The IEEE 1394 bus as libdc1394 sees it: a context, the cameras' GUIDs."""

    def __init__(self, lib: ctypes.CDLL | None = None) -> None:
        self.lib = lib or load_libdc1394()
        self.ctx = self.lib.dc1394_new()
        if not self.ctx:
            raise DeviceNotFound("libdc1394 could not open the IEEE 1394 bus", device="stereo",
                                 port="dc1394://",
                                 hint="is a FireWire card present, the firewire-core module "
                                      "loaded and /dev/fw* readable by this user?")

    def _check(self, err: int, what: str, port: str) -> None:
        if err != DC1394_SUCCESS:
            text = self.lib.dc1394_error_get_string(err)
            raise DeviceRefused(f"{what} failed: {text.decode() if text else err}",
                                reply=str(err), device="stereo", port=port)

    def guids(self) -> list[int]:
        """GUIDs of the cameras on the bus, sorted."""
        lst = ctypes.POINTER(_CameraList)()
        self._check(self.lib.dc1394_camera_enumerate(self.ctx, ctypes.byref(lst)),
                    "camera enumeration", "dc1394://")
        try:
            return sorted({int(lst.contents.ids[i].guid) for i in range(lst.contents.num)})
        finally:
            self.lib.dc1394_camera_free_list(lst)

    def open(self, guid: int, port: str) -> "Dc1394Camera":
        cam = self.lib.dc1394_camera_new(self.ctx, ctypes.c_uint64(guid))
        if not cam:
            raise DeviceNotFound(f"camera {guid:016x} could not be opened", device="stereo",
                                 port=port, hint="is another program using it?")
        return Dc1394Camera(self, cam, guid, port)

    def close(self) -> None:
        if self.ctx:
            self.lib.dc1394_free(self.ctx)
            self.ctx = None


class Dc1394Camera:
    """One IIDC camera: mode, frame rate, trigger, capture (POLL dequeue, never blocking)."""

    def __init__(self, bus: Dc1394Bus, cam, guid: int, port: str) -> None:
        self.bus, self.lib, self.cam, self.guid, self.port = bus, bus.lib, cam, guid, port
        self.model = " ".join(s.decode(errors="replace") for s in (cam.contents.vendor,
                                                                    cam.contents.model) if s)
        self.capturing = False

    def supported_modes(self) -> list[str]:
        modes = _VideoModes()
        self.bus._check(self.lib.dc1394_video_get_supported_modes(self.cam, ctypes.byref(modes)),
                        "reading the video modes", self.port)
        names = {v: k for k, v in VIDEO_MODES.items()}
        return [names.get(modes.modes[i], str(modes.modes[i])) for i in range(modes.num)]

    def supported_framerates(self, mode: str) -> list[float]:
        rates = _Framerates()
        self.bus._check(self.lib.dc1394_video_get_supported_framerates(
            self.cam, VIDEO_MODES[mode], ctypes.byref(rates)), "reading the frame rates",
            self.port)
        names = {v: k for k, v in FRAMERATES.items()}
        return [names[rates.framerates[i]] for i in range(rates.num)
                if rates.framerates[i] in names]

    def configure(self, mode: str, fps: float, trigger: bool, buffers: int) -> None:
        c = self.bus._check
        c(self.lib.dc1394_video_set_iso_speed(self.cam, DC1394_ISO_SPEED_400), "ISO speed 400",
          self.port)
        c(self.lib.dc1394_video_set_mode(self.cam, VIDEO_MODES[mode]), f"mode {mode}",
          self.port)
        c(self.lib.dc1394_video_set_framerate(self.cam, FRAMERATES[fps]), f"{fps:g} fps",
          self.port)
        if trigger:
            c(self.lib.dc1394_external_trigger_set_mode(self.cam, DC1394_TRIGGER_MODE_0),
              "trigger mode 0", self.port)
            c(self.lib.dc1394_external_trigger_set_source(self.cam, DC1394_TRIGGER_SOURCE_0),
              "trigger source 0", self.port)
        c(self.lib.dc1394_external_trigger_set_power(self.cam, DC1394_ON if trigger
                                                     else DC1394_OFF), "external trigger",
          self.port)
        c(self.lib.dc1394_capture_setup(self.cam, buffers, DC1394_CAPTURE_FLAGS_DEFAULT),
          "capture setup (DMA buffers)", self.port)
        self.capturing = True
        c(self.lib.dc1394_video_set_transmission(self.cam, DC1394_ON), "starting transmission",
          self.port)

    def poll(self) -> tuple[np.ndarray, float, int] | None:
        """A frame if one is waiting: (image copy (H, W) uint8, unix time s, ring id)."""
        frame = ctypes.POINTER(_VideoFrame)()
        err = self.lib.dc1394_capture_dequeue(self.cam, DC1394_CAPTURE_POLICY_POLL,
                                              ctypes.byref(frame))
        self.bus._check(err, "dequeuing a frame", self.port)
        if not frame:
            return None
        try:
            f = frame.contents
            w, h, stride = int(f.size[0]), int(f.size[1]), int(f.stride)
            if f.data_depth not in (0, 8) or stride < w:
                raise ProtocolError(f"frame of {f.data_depth} bits, stride {stride}: expected "
                                    f"8-bit mono", device="stereo", port=self.port)
            buf = (ctypes.c_uint8 * (stride * h)).from_address(f.image)
            img = np.frombuffer(buf, np.uint8).reshape(h, stride)[:, :w].copy()
            return img, f.timestamp * 1e-6, int(f.id)
        finally:
            self.lib.dc1394_capture_enqueue(self.cam, frame)

    def close(self) -> None:
        if self.cam:
            if self.capturing:
                self.lib.dc1394_video_set_transmission(self.cam, DC1394_OFF)
                self.lib.dc1394_capture_stop(self.cam)
                self.capturing = False
            self.lib.dc1394_camera_free(self.cam)
            self.cam = None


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
                timeout: float = 2.0, bus: Any = None) -> PairedStereo:
    """Open two IIDC cameras through libdc1394 (see the module's table of URLs).

    mode: an IIDC format 0–2 mono8 mode (``640x480_MONO8`` for the Guppy); fps: one of the
    IIDC rates (1.875 … 240); trigger: both cameras wait for the external trigger (mode 0);
    bayer: demosaic raw colour frames (RGGB, GBRG, GRBG, BGGR). ``bus`` replaces the
    libdc1394 bus (tests).
    """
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
    return PairedStereo(sources[0], sources[1], port=url, pair_tolerance=pair_tolerance,
                        bayer=bayer, clock=clk, timeout=timeout,
                        details={"backend": "libdc1394", "mode": mode, "fps": float(fps),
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


# --------------------------------------------------------------------------------------------
# OpenCV VideoCapture


def _video_devices() -> str:
    devs = sorted(glob.glob("/dev/video*"))
    return ", ".join(devs) if devs else "none"


def open_opencv(url: str, *, width: int | None = 640, height: int | None = 480,
                fps: float | None = None, pair_tolerance: float = 0.02,
                bayer: str | None = None, buffers: int = 4, clock: Clock | None = None,
                timeout: float = 2.0, api: str = "V4L2") -> PairedStereo:
    """Open ``opencv://L,R`` (two devices) or ``opencv://N`` (one side-by-side device).

    Frames are stamped on arrival (host clock); two USB cameras are not exposed together,
    hence the looser default ``pair_tolerance`` (20 ms). ``api``: the VideoCapture backend
    (``V4L2``, ``ANY`` …).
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
        def capture(stop: threading.Event) -> RawFrame | None:
            ok, img = cap.read()
            t = clk.now()
            if not ok:
                stop.wait(0.05)
                return None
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
    return PairedStereo(left, right, port=url, pair_tolerance=pair_tolerance, bayer=bayer,
                        clock=clk, timeout=timeout,
                        details={"backend": "opencv", "devices": indices})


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


# --------------------------------------------------------------------------------------------
# Replay

_NAME = re.compile(r"^(left|right)_(\d+)\.(png|pgm|tif|tiff|bmp)$")


class ReplaySource(FrameSource):
    """One side of a recording: its files in index order with their time stamps."""

    def __init__(self, name: str, files: list[tuple[float, int, Path]]) -> None:
        self.name = name
        self._files = files
        self._pos = 0

    def next(self, timeout: float) -> RawFrame:
        import cv2
        if self._pos >= len(self._files):
            raise DeviceTimeout(f"the recording has no more {self.name} frames",
                                device="stereo", port=self.name, hint="end of the replay")
        t, idx, path = self._files[self._pos]
        self._pos += 1
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ProtocolError(f"{path} is not a readable image", device="stereo",
                                port=self.name)
        return RawFrame(t, img, idx)

    def info(self) -> dict[str, Any]:
        return {"frames": len(self._files), "position": self._pos}


def open_replay(url: str, *, fps: float = 15.0, pair_tolerance: float = 0.005,
                bayer: str | None = None, clock: Clock | None = None,
                timeout: float = 2.0) -> PairedStereo:
    """Open ``replay://DIR``: the pairs recorded there, as fast as they are grabbed.

    Time stamps come from DIR/timestamps.csv (``index,t_left,t_right``, s); without it frame
    ``i`` is at ``i / fps``. A file missing on one side leaves its partner unpaired (and
    dropped, counted). The end of the recording is a :class:`DeviceTimeout`.
    """
    folder = Path(url.split("://", 1)[1])
    if not folder.is_dir():
        raise DeviceNotFound(f"no recording directory {folder}", device="stereo", port=url,
                             hint="record one with impep.drivers.guppy.record()")
    found: dict[str, dict[int, Path]] = {"left": {}, "right": {}}
    for p in folder.iterdir():
        m = _NAME.match(p.name)
        if m:
            found[m.group(1)][int(m.group(2))] = p
    if not found["left"] or not found["right"]:
        raise DeviceNotFound(f"{folder} holds no left_NNNNNN.png / right_NNNNNN.png pairs",
                             device="stereo", port=url, hint="is it a recording directory?")
    stamps: dict[int, tuple[float, float]] = {}
    ts_file = folder / "timestamps.csv"
    if ts_file.exists():
        with ts_file.open() as fh:
            for row in csv.DictReader(fh):
                try:
                    stamps[int(row["index"])] = (float(row["t_left"]), float(row["t_right"]))
                except (KeyError, ValueError):
                    raise ProtocolError(f"{ts_file}: rows must be index,t_left,t_right "
                                        f"numbers, got {row}", device="stereo",
                                        port=url) from None
    sides = []
    for k, side in enumerate(("left", "right")):
        files = []
        for idx, path in sorted(found[side].items()):
            t = stamps[idx][k] if idx in stamps else idx / fps
            files.append((t, idx, path))
        sides.append(ReplaySource(f"{side} of {folder}", files))
    return PairedStereo(sides[0], sides[1], port=url, pair_tolerance=pair_tolerance,
                        bayer=bayer, clock=clock, timeout=timeout,
                        details={"backend": "replay", "directory": str(folder),
                                 "pairs": min(len(found["left"]), len(found["right"]))})


def record(camera: StereoCamera, directory: str | os.PathLike, n_frames: int,
           timeout: float | None = None) -> Path:
    """Grab ``n_frames`` pairs from ``camera`` into ``directory`` in the replay format."""
    import cv2
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for _ in range(int(n_frames)):
        f = camera.grab(timeout)
        for side, img in (("left", f.left), ("right", f.right)):
            if not cv2.imwrite(str(out / f"{side}_{f.index:06d}.png"), img):
                raise OSError(f"cannot write {out / f'{side}_{f.index:06d}.png'}")
        rows.append((f.index, f.t, f.t))
    with (out / "timestamps.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "t_left", "t_right"])
        w.writerows(rows)
    return out
