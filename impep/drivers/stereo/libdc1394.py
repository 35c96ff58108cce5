"""A ctypes binding of libdc1394 v2 (Debian package libdc1394-25): the bus and one camera.

The constants and structure layouts are those of its headers ``dc1394/types.h``,
``video.h``, ``capture.h``, ``control.h`` (libdc1394 2.2).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

import numpy as np


from impep.drivers.errors import (DeviceNotFound, DeviceRefused, ProtocolError)

log = logging.getLogger("impep.drivers.stereo")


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
