"""Pairing a left and a right camera: time stamps, drops, overruns, timeouts, demosaicing."""

import threading
import time

import numpy as np
import pytest

from impep.drivers import DeviceTimeout, open_stereo
from impep.drivers.stereo.pairing import (FrameSource, PairedStereo, RawFrame, ThreadedSource,
                                          demosaic)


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


def test_no_thread_left_behind():
    before = {t.name for t in threading.enumerate()}
    src = ThreadedSource("left", _nothing)
    src.close()
    assert {t.name for t in threading.enumerate()} <= before | set()


@pytest.mark.hardware
def test_a_real_pair_delivers_paired_frames():
    """Opt-in: ``IMPEP_STEREO=dc1394:// pytest -m hardware tests/drivers/test_libdc1394.py``."""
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
