"""impep: active multimodal perception on the IMPEP robotic head.

Contents
--------
:mod:`impep.drivers`      the head's devices behind small interfaces, opened by URL
:mod:`impep.net`          devices served over Zenoh to another machine
:mod:`impep.vision`       rectification, disparity and the cyclopean depth map
:mod:`impep.audition`     cochlear filterbank and binaural cues (ITD, ILDs)
:mod:`impep.inertial`     the vestibular particle filter (attitude from gyro and accelerometer)
:mod:`impep.calibration`  stereo calibration and the binaural sweep
:mod:`impep.bvm`          the Bayesian Volumetric Map; :mod:`impep.bvm.live`, its live loop
:mod:`impep.config`       the rig file → validated dataclasses
:mod:`impep.geometry`     the head's frames, rotations, spherical coordinates
:mod:`impep.clock`        wall and simulated clocks
:mod:`impep.sched`        thread scheduling priority
:mod:`impep.kernel_math`  float32 maths shared by the numba kernels
:mod:`impep.fakes`        the simulated rig (installed from ``fakes/``)
:mod:`impep.cli`          ``impep-run`` and ``impep-calibrate`` (installed from ``cli/``)

This module imports none of them, so ``import impep`` stays light. The design, in the
repository's own words: ``docs/design.md``; the live loop's timing: ``docs/live-loop.md``.

The system is the one of Ferreira, Lobo and Dias, "Bayesian real-time perception algorithms
on GPU", Journal of Real-Time Image Processing 6(3), 2011; each package's docstring lists the
papers its models follow, and ``docs/design.md`` all of them.
"""

import os as _os

__version__ = "0.1.0"

# numba's parallel kernels run on OpenMP (its "omp" threading layer) whose workers, by default,
# spin for a while after each kernel waiting for the next one, taking CPU from the depth thread
# and the devices (benchmarks/bench_runtime.py). Passive workers sleep at once. A value the
# user has set is kept; libgomp reads it when the first parallel kernel loads it, after this
# import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
