"""The depth thread: one frame in flight, its evidence one step late, errors handed over,
the same map as the loop computing depth in its own step (up to that step of latency)."""

import os
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

from impep.bvm.live.depth_worker import DepthWorker


class _Rig:
    """A stand-in StereoRig: cyclopean_depth is replaced below, so only identity matters."""


@pytest.fixture
def fake_depth(monkeypatch):
    calls = []

    def depth(left, right, rig, full_resolution=True):
        calls.append((threading.current_thread().name, int(left[0, 0])))
        if left[0, 0] == 99:
            raise ValueError("matcher failed")
        v = np.full((4, 4), float(left[0, 0]), np.float32)
        return SimpleNamespace(theta=v * 0, phi=v * 0, rho=v + 1.0, sigma_rho=v * 0 + 0.01,
                               confidence=v * 0 + 1.0)

    monkeypatch.setattr("impep.vision.cyclopean_depth", depth)
    return calls


def frame(value):
    img = np.full((4, 4), value, np.uint8)
    return SimpleNamespace(left=img, right=img, t=float(value))


def test_swap_returns_the_previous_frame_computed_on_the_worker_thread(fake_depth):
    w = DepthWorker(_Rig(), nice=0)
    try:
        assert w.swap(frame(1), 0.1, 0.0) is None            # nothing in flight yet
        job = w.swap(frame(2), 0.2, 0.05)
        assert job.frame.t == 1.0 and job.pan == 0.1 and job.tilt == 0.0
        assert float(job.depth.rho[0, 0]) == 2.0              # depth of frame 1 (value 1)
        assert job.loglik is None and job.compute_ms >= 0.0
        job = w.swap(frame(3), 0.3, 0.0)
        assert job.frame.t == 2.0 and job.tilt == 0.05
        assert {name for name, _ in fake_depth} == {"depth-worker"}
        assert [v for _, v in fake_depth][:2] == [1, 2]
    finally:
        w.close()
    assert not w._thread.is_alive()


def test_an_error_in_the_worker_reaches_the_loop_at_the_next_swap(fake_depth):
    w = DepthWorker(_Rig(), nice=0)
    try:
        w.swap(frame(99), 0.0, 0.0)
        with pytest.raises(ValueError, match="matcher failed"):
            w.swap(frame(1), 0.0, 0.0)
    finally:
        w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.swap(frame(1), 0.0, 0.0)


def test_a_worker_that_never_finishes_times_out(monkeypatch):
    gate = threading.Event()

    def stuck(*a, **k):
        gate.wait(5.0)

    monkeypatch.setattr("impep.vision.cyclopean_depth", stuck)
    w = DepthWorker(_Rig(), nice=0, first_timeout=0.2)
    try:
        w.swap(frame(1), 0.0, 0.0)
        with pytest.raises(TimeoutError, match="longer than 0.2 s"):
            w.swap(frame(2), 0.0, 0.0, timeout=0.2)
    finally:
        gate.set()
        w.close()


def test_offer_leaves_the_frame_while_the_thread_is_busy_and_never_waits(monkeypatch):
    """The real-time loop's hand-over: a busy thread does not take the step's frame (the
    step goes on), a done one gives its evidence and takes the frame; a job stuck past the
    timeout is an error, not an endless stream of refusals."""
    gate = threading.Event()
    seen = []

    def gated(left, right, rig, full_resolution=True):
        seen.append(int(left[0, 0]))
        gate.wait(5.0)
        v = np.full((4, 4), float(left[0, 0]), np.float32)
        return SimpleNamespace(theta=v * 0, phi=v * 0, rho=v, sigma_rho=v * 0.01,
                               confidence=v)

    monkeypatch.setattr("impep.vision.cyclopean_depth", gated)
    w = DepthWorker(_Rig(), nice=0, first_timeout=0.0)
    try:
        assert w.offer(frame(1), 0.1, 0.0) == (None, True)     # nothing in flight: taken
        # busy: left out. The gate is still shut, so an offer that waited for the job could
        # not have come back with (None, False)
        assert w.offer(frame(2), 0.2, 0.0) == (None, False)
        gate.set()
        w._done.wait(5.0)
        job, taken = w.offer(frame(3), 0.3, 0.0)
        assert taken and job.frame.t == 1.0 and float(job.depth.rho[0, 0]) == 1.0
        w._done.wait(5.0)
        assert seen == [1, 3]                                 # frame 2 never computed
        gate.clear()
        w.offer(frame(4), 0.4, 0.0)                            # 3's evidence; 4 in flight
        # a bounded wait takes a job that finishes within it
        threading.Timer(0.1, gate.set).start()
        job, taken = w.offer(frame(5), 0.5, 0.0, wait=3.0)
        assert taken and job.frame.t == 4.0
        w._done.wait(5.0)
        gate.clear()
        w.offer(frame(6), 0.6, 0.0)                            # 5's evidence; 6 in flight
        assert w.offer(frame(7), 0.7, 0.0, wait=0.05) == (None, False)   # still busy
        with pytest.raises(TimeoutError, match="longer than 0.2 s"):
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                w.offer(frame(8), 0.8, 0.0, timeout=0.2)
                time.sleep(0.02)
    finally:
        gate.set()
        w.close()


def test_the_first_frame_may_take_longer_than_the_rest(monkeypatch):
    """The first frame can include compiling kernels (a fresh install): it gets
    ``first_timeout``; every later frame the step's ``timeout``."""
    def slow(left, right, rig, full_resolution=True):
        time.sleep(0.5)
        v = np.ones((4, 4), np.float32)
        return SimpleNamespace(theta=v * 0, phi=v * 0, rho=v, sigma_rho=v * 0.01,
                               confidence=v)

    monkeypatch.setattr("impep.vision.cyclopean_depth", slow)
    w = DepthWorker(_Rig(), nice=0, first_timeout=5.0)
    try:
        w.swap(frame(1), 0.0, 0.0)
        assert w.swap(frame(2), 0.0, 0.0, timeout=0.2) is not None    # the first: 0.5 s
        with pytest.raises(TimeoutError, match="longer than 0.2 s"):
            w.swap(frame(3), 0.0, 0.0, timeout=0.2)
    finally:
        w.close()


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="no per-thread nice here")
def test_the_worker_runs_below_the_loops_priority(monkeypatch):
    seen = []

    def depth(*a, **k):
        seen.append(os.getpriority(os.PRIO_PROCESS, 0))
        v = np.zeros((2, 2), np.float32)
        return SimpleNamespace(theta=v, phi=v, rho=v + 1, sigma_rho=v + 0.01, confidence=v + 1)

    monkeypatch.setattr("impep.vision.cyclopean_depth", depth)
    base = os.getpriority(os.PRIO_PROCESS, 0)
    w = DepthWorker(_Rig(), nice=3)
    try:
        w.swap(frame(1), 0.0, 0.0)
        w.swap(frame(2), 0.0, 0.0)
    finally:
        w.close()
    assert seen and seen[0] == min(19, base + 3)
    assert os.getpriority(os.PRIO_PROCESS, 0) == base       # the caller's is untouched


def test_split_cores_shares_the_cores_between_the_two_threads():
    from impep.bvm.live.depth_worker import split_cores, splits_cores, thread_counts
    assert thread_counts("auto", throughput_bound=True) == split_cores()
    assert thread_counts("auto", throughput_bound=False) == (None, None)
    assert thread_counts("never", True) == (None, None)
    assert splits_cores("auto", throughput_bound=True)
    assert not splits_cores("auto", throughput_bound=False)
    assert splits_cores("always", False) and not splits_cores("never", True)
    with pytest.raises(ValueError, match="auto, always or never"):
        splits_cores("yes", True)
    assert split_cores(2) == (1, 1)
    assert split_cores(1) == (1, 1)          # one core: both still run, one thread each
    assert split_cores(3) == (2, 1)
    assert split_cores(8) == (4, 4)


def test_the_worker_runs_its_kernels_on_its_threads_and_gives_opencvs_back(monkeypatch):
    import cv2
    import numba
    seen = []

    def depth(*a, **k):
        seen.append((numba.get_num_threads(), cv2.getNumThreads()))
        v = np.zeros((2, 2), np.float32)
        return SimpleNamespace(theta=v, phi=v, rho=v + 1, sigma_rho=v + 0.01, confidence=v + 1)

    monkeypatch.setattr("impep.vision.cyclopean_depth", depth)
    cv_before, nb_before = cv2.getNumThreads(), numba.get_num_threads()
    w = DepthWorker(_Rig(), nice=0, threads=1)
    try:
        w.swap(frame(1), 0.0, 0.0)
        w.swap(frame(2), 0.0, 0.0)
        assert numba.get_num_threads() == nb_before       # the caller's count is its own
    finally:
        w.close()
    # the second frame may or may not have been computed before close: every job on 1 thread
    assert seen and all(s == (1, 1) for s in seen)
    assert cv2.getNumThreads() == cv_before               # OpenCV's is the process's: back
    with pytest.raises(ValueError, match="threads must be at least 1"):
        DepthWorker(_Rig(), threads=0)
