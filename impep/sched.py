"""Thread scheduling priority: the live loop's thread first, helpers after it.

On two cores the live loop's step (the filter's kernels) shares the CPU with the reader
threads, the depth thread and, on the simulated rig, the devices' emulators. Linux schedules
threads by their nice value, per thread: a helper that lowers its own priority leaves the
cores to the step when both want them, and still gets them when the step waits (the helpers
have a whole step period, or a device buffer, of slack). Threads a helper starts afterwards
(OpenCV's and numba's worker pools) inherit its nice value.
"""

from __future__ import annotations

import logging
import os

log = logging.getLogger("impep")

#: nice added to the live loop's depth thread (the readers keep the loop's priority: lowered,
#: they delivered the frames late and the loop lost steps)
HELPER_NICE = 5
#: nice added to the simulated devices' threads (on a real rig they are hardware); the PTU's
#: emulator keeps the loop's priority: the gaze command waits for its answer (fakes/ptu.py)
DEVICE_NICE = 10


def lower_priority(nice: int) -> bool:
    """Add ``nice`` to the calling thread's nice value (on Linux ``setpriority`` with
    PRIO_PROCESS and 0 acts on the calling thread). Returns False where it cannot (another
    OS, a container refusing it); raising priority is never attempted."""
    if nice <= 0 or not hasattr(os, "setpriority"):
        return False
    try:
        os.setpriority(os.PRIO_PROCESS, 0, min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice))
        return True
    except OSError as exc:
        log.debug("could not lower this thread's priority: %s", exc)
        return False


def passive_openmp() -> None:
    """Make idle OpenMP worker threads sleep rather than spin (``OMP_WAIT_POLICY=PASSIVE``,
    unless the environment sets a policy): numba's parallel kernels run on GNU OpenMP, whose
    workers otherwise spin for a while after every parallel region, and with two teams on
    two shared cores the spinning takes the cores the other team's work needs
    (``benchmarks/bench_vision.py`` compares the matchers' CPU time under load). Takes
    effect only before the first parallel kernel runs (OpenMP reads it when it starts):
    the programs call it first thing."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
