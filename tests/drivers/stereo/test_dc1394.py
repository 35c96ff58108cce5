"""The IIDC backend and its libdc1394 binding: missing library, empty bus, modes, trigger."""

import time

import numpy as np
import pytest

from impep.drivers import DeviceNotFound, DeviceRefused, open_stereo
from impep.drivers.stereo import libdc1394
from impep.drivers.stereo.dc1394 import open_dc1394


def test_missing_libdc1394_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(libdc1394.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(DeviceNotFound, match="libdc1394-25"):
        open_stereo("dc1394://")


def test_no_camera_on_the_bus_lists_what_is_there():
    """Runs against the real libdc1394 when it is installed; there is no camera in CI."""
    with pytest.raises(DeviceNotFound) as exc:
        open_stereo("dc1394://")
    text = str(exc.value)
    assert "found 0 (none)" in text or "libdc1394" in text
    with pytest.raises(DeviceNotFound, match="00a0f40000000001 is not on the IEEE 1394 bus|libdc"):
        open_stereo("dc1394://00a0f40000000001,00a0f40000000002")


def test_real_libdc1394_binds_when_installed():
    if libdc1394.ctypes.util.find_library("dc1394") is None:
        pytest.skip("libdc1394 not installed (Debian libdc1394-25)")
    lib = libdc1394.load_libdc1394()
    try:
        bus = libdc1394.Dc1394Bus(lib)
    except DeviceNotFound:
        pytest.skip("libdc1394 cannot open a bus here")
    assert bus.guids() == []
    bus.close()


class FakeDcCamera:
    """A camera as Dc1394Bus.open returns it: frames exposed on a shared trigger clock."""

    def __init__(self, guid, t0, period, modes=("640x480_MONO8", "640x480_YUV422"),
                 rates=(7.5, 15.0, 30.0), lose=()):
        self.guid, self.model = guid, "AVT Guppy F-036B"
        self.t0, self.period, self.modes, self.rates, self.lose = t0, period, modes, rates, lose
        self.k = 0
        self.configured = None
        self.closed = False

    def supported_modes(self):
        return list(self.modes)

    def supported_framerates(self, mode):
        return list(self.rates)

    def configure(self, mode, fps, trigger, buffers):
        self.configured = (mode, fps, trigger, buffers)

    def poll(self):
        due = self.t0 + self.k * self.period
        if time.time() < due:
            return None
        k = self.k
        self.k += 1
        if k in self.lose:
            return None
        return np.full((480, 640), k % 256, np.uint8), due, k

    def close(self):
        self.closed = True


class FakeBus:
    def __init__(self, cams):
        self.cams = {c.guid: c for c in cams}
        self.closed = False

    def guids(self):
        return sorted(self.cams)

    def open(self, guid, port):
        return self.cams[guid]

    def close(self):
        self.closed = True


def test_dc1394_pair_is_configured_triggered_and_paired():
    # frames 0.2 s apart and a 50 ms pairing tolerance: a loaded host that reads late (the
    # driver keeps 4 buffers) or is preempted between its two clock reads still pairs right
    t0 = time.time() + 0.05
    cams = [FakeDcCamera(0xA1, t0, 0.2), FakeDcCamera(0xA2, t0, 0.2, lose=(1,))]
    bus = FakeBus(cams)
    cam = open_dc1394("dc1394://", fps=30.0, trigger=True, bus=bus, pair_tolerance=0.05)
    try:
        assert all(c.configured == ("640x480_MONO8", 30.0, True, 4) for c in cams)
        frames = [cam.grab(timeout=1.0) for _ in range(3)]
        values = [int(f.left[0, 0]) for f in frames]
        assert values == [0, 2, 3]                      # frame 1 lost on the right
        assert all(int(f.right[0, 0]) == v for f, v in zip(frames, values))
        assert cam.stats.extra["unpaired_left"] == 1
        info = cam.info()
        assert info["mode"] == "640x480_MONO8" and info["trigger"] is True
        assert info["cameras"][0].startswith("00000000000000a1")
    finally:
        cam.close()
    assert all(c.closed for c in cams) and bus.closed


def test_dc1394_mode_not_supported_lists_the_modes_and_releases_the_cameras():
    cams = [FakeDcCamera(1, 0, 1.0, modes=("640x480_YUV422", "800x600_MONO8")),
            FakeDcCamera(2, 0, 1.0)]
    with pytest.raises(DeviceRefused, match="does not support mode 640x480_MONO8; it "
                                            "supports 640x480_YUV422, 800x600_MONO8"):
        open_dc1394("dc1394://", bus=FakeBus(cams))
    assert all(c.closed for c in cams)
    with pytest.raises(DeviceRefused, match="does not support 60 fps"):
        open_dc1394("dc1394://", fps=60.0, bus=FakeBus([FakeDcCamera(1, 0, 1), FakeDcCamera(
            2, 0, 1)]))


def test_dc1394_bad_arguments():
    with pytest.raises(ValueError, match="8-bit modes"):
        open_dc1394("dc1394://", mode="640x480_RGB8", bus=FakeBus([]))
    with pytest.raises(ValueError, match="IIDC rates"):
        open_dc1394("dc1394://", fps=25, bus=FakeBus([]))
    with pytest.raises(ValueError, match="GUIDs in hex"):
        open_dc1394("dc1394://left,right", bus=FakeBus([]))
    with pytest.raises(DeviceNotFound, match="found 1 \\(0000000000000001\\)"):
        open_dc1394("dc1394://", bus=FakeBus([FakeDcCamera(1, 0, 1)]))


# --------------------------------------------------------------------------------------------
# OpenCV and replay
