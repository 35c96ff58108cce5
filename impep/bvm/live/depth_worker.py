"""Stereo depth and the vision sensor model on their own thread, one step ahead of the map.

The paper's BVM took depth maps from a separate stereo module (Ferreira et al. 2011, sec. 4.2:
a GPU matcher producing left and right disparity maps), so matching and the map update ran side
by side.
:class:`DepthWorker` does the same on the CPU: at step k the loop hands it frame k (with the
head's pose then) and takes the vision evidence of frame k − 1, computed while the map absorbed
step k − 1: the cyclopean depth map, its lines of sight put in the map's frame of that step
(:func:`untilt`) and the vision model's log-likelihoods there. The loop moves those by the
whole cells the map has turned since, as the filter moves its own cells.
OpenCV's matcher and the numba kernels release the GIL, so on two cores the two overlap; the
price is one step of latency on the visual evidence (100 ms at 10 Hz). A real-time loop uses
:meth:`DepthWorker.offer`, which waits only a bounded time: when the worker is still busy the
loop's frame is left out and the evidence comes at a later step (more than one step late).

The worker's thread runs at a lower scheduling priority (:mod:`impep.sched`; the threads it
starts inherit it): when both want the cores the map update goes first, and the worker has
about a step period to finish.

With ``threads`` the worker runs its numba kernels and OpenCV on that many threads, and the
loop its own kernels on the rest of the cores (:func:`split_cores`; ``rig.runtime.split_cores``).
Left to themselves both would use every core: on two cores the filter's two numba threads,
the matcher's two OpenCV threads and the worker's two numba threads then contend for two
cores, and every switch costs cache (``benchmarks/bench_runtime.py`` measures both).

The result depends only on the frame and the pose, never on the threads' timing: a run on a
simulated clock stays reproducible.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from impep.sched import HELPER_NICE, lower_priority


@dataclass
class DepthJob:
    """A frame handed to the worker with the head's pose when it was taken (rad), and what
    the worker made of it: ``depth`` (in the head frame), ``loglik`` (occupied, free) in the
    map's frame of the step the frame was handed over at (None without a vision model).

    ``compute_ms`` is the whole job; ``read_ms`` getting the frame's pixels (a simulated
    camera renders them then; a real one has them in memory), ``stereo_ms`` the depth map
    and ``model_ms`` the vision model's log-likelihoods, its parts."""

    frame: Any
    pan: float
    tilt: float
    depth: Any = None
    loglik: tuple[np.ndarray, np.ndarray] | None = None
    compute_ms: float = 0.0
    read_ms: float = 0.0
    stereo_ms: float = 0.0
    model_ms: float = 0.0
    error: BaseException | None = None


#: how long the first frame's depth may take (s): it can include compiling kernels
FIRST_JOB_TIMEOUT_S = 300.0


def splits_cores(setting: str, throughput_bound: bool) -> bool:
    """Whether the loop and the depth thread split the cores (``rig.runtime.split_cores``):
    ``"always"``, ``"never"``, or ``"auto"``: when the loop is ``throughput_bound`` (it runs
    as fast as it can). In real time a step has slack and the other core is often idle, so
    the loop's kernels finish sooner on all of them (measured: benchmarks/bench_runtime.py)."""
    if setting not in ("auto", "always", "never"):
        raise ValueError(f"split_cores must be auto, always or never, got {setting!r}")
    return setting == "always" or (setting == "auto" and throughput_bound)


def split_cores(total: int | None = None) -> tuple[int, int]:
    """(loop thread, depth thread): how many threads each runs its parallel work on when
    the two overlap — the ``total`` cores (numba's thread count by default) shared, the
    larger half to the loop; at least one each."""
    if total is None:
        import numba
        total = numba.config.NUMBA_NUM_THREADS
    loop = max(1, (int(total) + 1) // 2)
    return loop, max(1, int(total) - loop)


def thread_counts(setting: str, throughput_bound: bool) -> tuple[int | None, int | None]:
    """(loop thread, depth thread) thread counts for ``rig.runtime.split_cores`` (see
    :func:`splits_cores`): :func:`split_cores` when the cores are split, else (None, None),
    each thread on all of them."""
    return split_cores() if splits_cores(setting, throughput_bound) else (None, None)


class ParallelThreads:
    """Sets the calling thread's numba thread count (numba keeps one per thread) and, with
    ``opencv``, OpenCV's (one for the process) for a while; :meth:`restore` puts them back."""

    def __init__(self, n: int, opencv: bool) -> None:
        import numba
        self._numba = numba.get_num_threads()
        numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))
        self._cv = None
        if opencv:
            import cv2
            self._cv = cv2.getNumThreads()
            cv2.setNumThreads(int(n))

    def restore(self, numba_too: bool = True) -> None:
        """Put the counts back; ``numba_too`` only from the thread that set them."""
        if numba_too:
            import numba
            numba.set_num_threads(self._numba)
        if self._cv is not None:
            import cv2
            cv2.setNumThreads(self._cv)


class DepthWorker:
    """One frame in flight: :meth:`swap` waits for the previous frame's evidence and hands
    over the next frame; :meth:`offer` does so only if that evidence is ready.

    Parameters
    ----------
    rig : :class:`impep.vision.StereoRig` (used by this thread only: a rig caches its
        matchers, one per thread).
    vision : :class:`impep.bvm.VisionModel` or None; owned by this thread from now on.
    full_resolution : passed to :func:`impep.vision.cyclopean_depth`.
    nice : added to the thread's nice value (0: same priority as the loop).
    first_timeout : s the first frame's depth may take (it can include compiling kernels);
        later frames get the ``timeout`` of :meth:`swap` or :meth:`offer`.
    threads : the number of threads this worker's numba kernels and OpenCV run on (None:
        all); OpenCV's count is the process's, put back by :meth:`close`.
    """

    def __init__(self, rig, *, vision=None, full_resolution: bool = False,
                 nice: int = HELPER_NICE, first_timeout: float = FIRST_JOB_TIMEOUT_S,
                 threads: int | None = None) -> None:
        if threads is not None and int(threads) < 1:
            raise ValueError(f"DepthWorker: threads must be at least 1, got {threads}")
        self.rig = rig
        self.threads = None if threads is None else int(threads)
        self._counts: ParallelThreads | None = None
        self.vision = vision
        self.full_resolution = bool(full_resolution)
        self.nice = int(nice)
        self._job: DepthJob | None = None        # submitted, maybe not done
        self._jobs_done = 0
        self._submitted = 0.0                     # time.monotonic() of the job in flight
        self.first_timeout = float(first_timeout)
        self._done = threading.Event()
        self._work = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="depth-worker", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from impep.vision import cyclopean_depth

        lower_priority(self.nice)
        if self.threads is not None:
            self._counts = ParallelThreads(self.threads, opencv=True)
        while True:
            self._work.wait()
            self._work.clear()
            if self._closed:
                return
            job = self._job
            t0 = time.perf_counter()
            t1 = t2 = None
            try:
                left, right = job.frame.left, job.frame.right
                t1 = time.perf_counter()
                job.depth = cyclopean_depth(left, right, self.rig,
                                            full_resolution=self.full_resolution)
                t2 = time.perf_counter()
                if self.vision is not None:
                    l1, l0 = self.vision.loglik(untilt(job.depth, job.tilt))
                    # the model's arrays are fresh each call (a copy costs page faults)
                    job.loglik = (np.asarray(l1, np.float32), np.asarray(l0, np.float32))
            except BaseException as exc:        # handed to the loop at the next swap
                job.error = exc
            t3 = time.perf_counter()
            t1 = t3 if t1 is None else t1      # a part that failed ran until the failure
            t2 = t3 if t2 is None else t2
            job.read_ms, job.stereo_ms = (t1 - t0) * 1e3, (t2 - t1) * 1e3
            job.model_ms = (t3 - t2) * 1e3
            job.compute_ms = (t3 - t0) * 1e3
            self._done.set()

    def swap(self, frame, pan: float, tilt: float, timeout: float = 10.0) -> DepthJob | None:
        """Hand over ``frame`` (taken at head pose ``pan``, ``tilt``) and return the previous
        job, computed (None on the first call). Raises what the computation raised, or
        :class:`TimeoutError` after ``timeout`` s (a matcher that never returns)."""
        if self._closed:
            raise RuntimeError("DepthWorker: closed")
        prev = self._job
        if prev is not None:
            limit = self._limit(timeout)
            if not self._done.wait(limit):
                raise TimeoutError(f"stereo depth took longer than {limit:g} s")
            self._jobs_done += 1
            if prev.error is not None:
                raise prev.error
        self._done.clear()
        self._submitted = time.monotonic()
        self._job = DepthJob(frame, float(pan), float(tilt))
        self._work.set()
        return prev

    def _limit(self, timeout: float) -> float:
        # the first frame may compile kernels in this thread (a fresh install: numba's cache
        # is empty; the simulated cameras render on first read): its own limit
        return timeout if self._jobs_done else max(timeout, self.first_timeout)

    def offer(self, frame, pan: float, tilt: float, wait: float = 0.0,
              timeout: float = 10.0) -> tuple[DepthJob | None, bool]:
        """:meth:`swap` with a bounded wait, for a loop on a real-time grid: when the previous
        job is computed within ``wait`` s (or there is none), hand over ``frame`` and return
        ``(previous job, True)``; while it is still being computed, return ``(None, False)``
        and leave ``frame`` (the thread is a frame behind: the step goes on without it).
        Raises what the computation raised, or :class:`TimeoutError` once the job in flight
        has taken longer than ``timeout`` s (the first job: at least ``first_timeout``)."""
        if self._closed:
            raise RuntimeError("DepthWorker: closed")
        if self._job is not None and not self._done.wait(max(0.0, wait)):
            limit = self._limit(timeout)
            if time.monotonic() - self._submitted > limit:
                raise TimeoutError(f"stereo depth took longer than {limit:g} s")
            return None, False
        return self.swap(frame, pan, tilt, timeout), True

    def close(self) -> None:
        self._closed = True
        self._work.set()
        self._thread.join(timeout=5.0)
        if self._counts is not None and not self._thread.is_alive():
            self._counts.restore(numba_too=False)   # the worker's numba count went with it
            self._counts = None


class _Depth:
    """A cyclopean depth map with its lines of sight in another frame (duck-types
    :class:`impep.vision.CyclopeanDepth` for the vision model)."""

    def __init__(self, depth, theta, phi, beyond=None):
        self.theta, self.phi = theta, phi
        self.rho, self.sigma_rho, self.confidence = depth.rho, depth.sigma_rho, depth.confidence
        self.pixels_per_match = getattr(depth, "pixels_per_match", 1.0)
        self.beyond = beyond


def untilt(depth, tilt: float):
    """The depth map's lines of sight (θ, φ in the tilted head frame {E}) in the map's frame,
    which turns with the pan only: rotation by R_x(−tilt) (see geometry.head_rotation); its
    clear lines of sight (``beyond``) too."""
    if tilt == 0.0:
        return depth
    far = getattr(depth, "beyond", None)
    th, ph = _untilt_angles(depth, tilt)
    return _Depth(depth, th, ph, None if far is None else _Depth(far, *_untilt_angles(far, tilt)))


def _untilt_angles(depth, tilt: float) -> tuple[np.ndarray, np.ndarray]:
    """(θ, φ) of ``depth``'s lines of sight rotated by R_x(−tilt)."""
    th = np.asarray(depth.theta, np.float32)
    ph = np.asarray(depth.phi, np.float32)
    c = np.cos(ph)
    x, y, z = c * np.sin(th), np.sin(ph), c * np.cos(th)
    ct, st = np.float32(math.cos(tilt)), np.float32(math.sin(tilt))
    # R_x(−t) = [[1, 0, 0], [0, cos t, sin t], [0, −sin t, cos t]]
    y2 = ct * y + st * z
    z2 = -st * y + ct * z
    return np.arctan2(x, z2), np.arcsin(np.clip(y2, -1.0, 1.0))
