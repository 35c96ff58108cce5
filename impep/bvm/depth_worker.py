"""Stereo depth on its own thread, one step ahead of the map.

The seed's BVM consumed depth maps from a separate stereo module (seed 002 §4.2: a GPU matcher
producing left and right disparity maps), so matching and the map update ran side by side.
:class:`DepthWorker` does the same on the CPU: at step k the loop hands it frame k and takes
the depth map of frame k − 1, computed while the map absorbed step k − 1's evidence. OpenCV's
matcher and the filter's kernels release the GIL, so on two cores the two overlap; the price
is one step of latency on the visual evidence (100 ms at 10 Hz), whose lines of sight are
turned into the map's current frame with the pan the head had at that frame
(:func:`since_frame`).

The result depends only on the frame, never on the threads' timing: a run on a simulated
clock stays reproducible.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class DepthJob:
    """A frame handed to the worker, with the head's pose when it was taken (rad)."""

    frame: Any
    pan: float
    tilt: float
    depth: Any = None
    compute_ms: float = 0.0
    error: BaseException | None = None


class DepthWorker:
    """One frame in flight: :meth:`swap` waits for the previous frame's depth map and hands
    over the next frame.

    Parameters
    ----------
    rig : :class:`impep.vision.StereoRig` (used by this thread only: a rig caches its
        matchers, one per thread).
    full_resolution : passed to :func:`impep.vision.cyclopean_depth`.
    """

    def __init__(self, rig, *, full_resolution: bool = False) -> None:
        self.rig = rig
        self.full_resolution = bool(full_resolution)
        self._job: DepthJob | None = None        # submitted, maybe not done
        self._done = threading.Event()
        self._work = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="depth-worker", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from impep.vision import cyclopean_depth

        while True:
            self._work.wait()
            self._work.clear()
            if self._closed:
                return
            job = self._job
            t0 = time.perf_counter()
            try:
                job.depth = cyclopean_depth(job.frame.left, job.frame.right, self.rig,
                                            full_resolution=self.full_resolution)
            except BaseException as exc:        # handed to the loop at the next swap
                job.error = exc
            job.compute_ms = (time.perf_counter() - t0) * 1e3
            self._done.set()

    def swap(self, frame, pan: float, tilt: float, timeout: float = 10.0) -> DepthJob | None:
        """Hand over ``frame`` (taken at head pose ``pan``, ``tilt``) and return the previous
        job, its depth computed (None on the first call). Raises what the computation raised,
        or :class:`TimeoutError` after ``timeout`` s (a matcher that never returns)."""
        if self._closed:
            raise RuntimeError("DepthWorker: closed")
        prev = self._job
        if prev is not None:
            if not self._done.wait(timeout):
                raise TimeoutError(f"stereo depth took longer than {timeout:g} s")
            if prev.error is not None:
                raise prev.error
        self._done.clear()
        self._job = DepthJob(frame, float(pan), float(tilt))
        self._work.set()
        return prev

    def close(self) -> None:
        self._closed = True
        self._work.set()
        self._thread.join(timeout=5.0)


def since_frame(depth, dpan: float):
    """``depth`` (lines of sight θ, φ already in the map's frame at the frame's pan) turned to
    the map's frame now, after the head panned by ``dpan`` rad (positive left): a direction at
    map azimuth θ then is at θ − dpan now. Duck-types :class:`impep.vision.CyclopeanDepth`.
    The angles are not wrapped back to ]−π, π]: the vision model wraps them (once, so
    |dpan| < 2π), and numpy's float remainder would cost more than the model."""
    if dpan == 0.0:
        return depth
    if not abs(dpan) < 2 * math.pi:
        raise ValueError(f"since_frame: the head panned by {dpan!r} rad since the frame")
    return _Turned(depth, np.asarray(depth.theta, np.float32) - np.float32(dpan))


class _Turned:
    def __init__(self, depth, theta) -> None:
        self.theta = theta
        self.phi, self.rho = depth.phi, depth.rho
        self.sigma_rho, self.confidence = depth.sigma_rho, depth.confidence
