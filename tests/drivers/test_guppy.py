"""The stereo driver: pairing, drops, libdc1394 errors, OpenCV and replay backends."""

import threading
import time

import numpy as np
import pytest

from impep.config import CameraConfig
from impep.drivers import guppy
from impep.drivers.base import (DeviceNotFound, DeviceRefused, DeviceTimeout, ProtocolError,
                                open_stereo)
from impep.drivers.guppy import (FrameSource, PairedStereo, RawFrame, ThreadedSource,
                                 demosaic, open_dc1394, open_replay, record)


class ListSource(FrameSource):
    def __init__(self, name, times):
        self.name = name
        self.frames = [RawFrame(t, np.full((4, 6), k, np.uint8), k) for k, t in
                       enumerate(times)]

    def next(self, timeout):
        if not self.frames:
            raise DeviceTimeout(f"no more {self.name} frames", device="stereo", port=self.name)
        return self.frames.pop(0)


def test_pairs_by_timestamp_and_counts_the_unpaired():
    period = 1 / 15
    left = ListSource("left", [k * period for k in range(6)])
    right = ListSource("right", [k * period + 0.001 for k in range(6) if k != 2])  # one lost
    cam = PairedStereo(left, right, port="test://", pair_tolerance=0.005)
    frames = [cam.grab(timeout=0.1) for _ in range(5)]
    assert [int(f.left[0, 0]) for f in frames] == [0, 1, 3, 4, 5]
    assert all(int(f.left[0, 0]) == int(f.right[0, 0]) + (f.left[0, 0] > 2) for f in frames)
    assert cam.stats.extra["unpaired_left"] == 1 and cam.stats.dropped == 1
    assert frames[0].t == pytest.approx(0.0005) and frames[1].index == 1
    with pytest.raises(DeviceTimeout):
        cam.grab(timeout=0.1)


def test_a_stalled_camera_times_out_and_keeps_its_partner():
    left = ListSource("left", [0.0, 0.1, 0.2])
    right = ListSource("right", [0.1])
    cam = PairedStereo(left, right, port="test://")
    f = cam.grab(timeout=0.1)                 # left 0.0 has no partner: dropped
    assert f.t == pytest.approx(0.1) and cam.stats.extra["unpaired_left"] == 1
    with pytest.raises(DeviceTimeout, match="no more right"):
        cam.grab(timeout=0.05)
    right.frames.append(RawFrame(0.2, np.zeros((4, 6), np.uint8), 9))
    assert cam.grab(timeout=0.05).t == pytest.approx(0.2)     # the left frame was kept


def test_threaded_source_overruns_are_counted_and_close_stops_the_thread():
    n = [0]

    def capture(stop):
        n[0] += 1
        time.sleep(0.001)
        return RawFrame(time.monotonic(), np.zeros((2, 2), np.uint8), n[0])
    src_l = ThreadedSource("left", capture, buffers=2)
    src_r = ThreadedSource("right", capture, buffers=2)
    time.sleep(0.05)
    cam = PairedStereo(src_l, src_r, port="test://", pair_tolerance=10.0)
    cam.grab(timeout=1.0)
    assert cam.stats.overruns > 0 and cam.stats.dropped >= cam.stats.overruns
    assert cam.info()["left"]["overruns"] > 0
    cam.close()
    assert not src_l._thread.is_alive() and not src_r._thread.is_alive()


def _nothing(stop):
    stop.wait(0.01)
    return None


def test_threaded_source_times_out_when_nothing_comes():
    src = ThreadedSource("left", _nothing)
    with pytest.raises(DeviceTimeout, match="no frame from the left camera within 0.05 s"):
        src.next(0.05)
    src.close()


def test_demosaic_rggb():
    mosaic = np.zeros((8, 8), np.uint8)
    mosaic[0::2, 0::2] = 200                 # R sites of an RGGB sensor
    bgr = demosaic(mosaic, "RGGB")
    assert bgr.shape == (8, 8, 3)
    inner = bgr[2:6, 2:6].reshape(-1, 3).mean(axis=0)
    assert inner[2] > 150 and inner[0] < 20 and inner[1] < 20
    with pytest.raises(ValueError, match="RGGB"):
        demosaic(mosaic, "RGBW")


# --------------------------------------------------------------------------------------------
# libdc1394


def test_missing_libdc1394_is_a_clear_error(monkeypatch):
    monkeypatch.setattr(guppy.ctypes.util, "find_library", lambda name: None)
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
    if guppy.ctypes.util.find_library("dc1394") is None:
        pytest.skip("libdc1394 not installed (Debian libdc1394-25)")
    lib = guppy.load_libdc1394()
    try:
        bus = guppy.Dc1394Bus(lib)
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
    t0 = time.time() + 0.02
    cams = [FakeDcCamera(0xA1, t0, 0.02), FakeDcCamera(0xA2, t0, 0.02, lose=(1,))]
    bus = FakeBus(cams)
    cam = open_dc1394("dc1394://", fps=30.0, trigger=True, bus=bus, pair_tolerance=0.002)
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


def test_opencv_missing_device_is_a_clear_error():
    with pytest.raises(DeviceNotFound, match="video device 97 cannot be opened"):
        open_stereo("opencv://97,98")
    with pytest.raises(ValueError, match="opencv://0,1"):
        open_stereo("opencv://left")


def test_replay_round_trip_and_a_missing_file(tmp_path):
    from impep.fakes.cameras import open_fake_stereo
    from impep.fakes.world import World
    small = CameraConfig(width=96, height=64, focal_px=100.0)
    fake = open_fake_stereo(world=World.from_scenario("lab"), config=small, fps=10.0)
    record(fake, tmp_path, 4)
    fake.close()
    cam = open_replay(f"replay://{tmp_path}")
    frames = [cam.grab() for _ in range(4)]
    assert [f.t for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert frames[0].left.shape == (64, 96) and frames[0].left.dtype == np.uint8
    with pytest.raises(DeviceTimeout, match="no more"):
        cam.grab()
    (tmp_path / "right_000001.png").unlink()
    cam = open_replay(f"replay://{tmp_path}")
    assert [cam.grab().t for _ in range(3)] == pytest.approx([0.0, 0.2, 0.3])
    assert cam.stats.extra["unpaired_left"] == 1 and cam.stats.dropped == 1
    assert cam.info()["backend"] == "replay"


def test_replay_errors(tmp_path):
    with pytest.raises(DeviceNotFound, match="no recording directory"):
        open_replay(f"replay://{tmp_path / 'nope'}")
    with pytest.raises(DeviceNotFound, match="no left_NNNNNN.png"):
        open_replay(f"replay://{tmp_path}")
    import cv2
    cv2.imwrite(str(tmp_path / "left_000000.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "right_000000.png"), np.zeros((4, 4), np.uint8))
    (tmp_path / "timestamps.csv").write_text("index,t_left,t_right\n0,zero,0\n")
    with pytest.raises(ProtocolError, match="index,t_left,t_right"):
        open_replay(f"replay://{tmp_path}")


def test_no_thread_left_behind():
    before = {t.name for t in threading.enumerate()}
    src = ThreadedSource("left", _nothing)
    src.close()
    assert {t.name for t in threading.enumerate()} <= before | set()


@pytest.mark.hardware
def test_a_real_pair_delivers_paired_frames():
    """Opt-in: ``IMPEP_STEREO=dc1394:// pytest -m hardware tests/drivers/test_guppy.py``."""
    import os
    url = os.environ.get("IMPEP_STEREO")
    if not url:
        pytest.skip("set IMPEP_STEREO to a stereo URL (dc1394://, opencv://0,1) to run")
    with open_stereo(url) as cam:
        frames = [cam.grab(timeout=3.0) for _ in range(10)]
        info = cam.info()
    ts = [f.t for f in frames]
    assert all(b > a for a, b in zip(ts, ts[1:]))
    assert all(f.left.shape == f.right.shape == frames[0].left.shape for f in frames)
    assert info["frames"] == 10 and "backend" in info
