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

The system is the one of [1]; its models are those of [2]–[5], after [6]–[8].

References
----------
[1] J. F. Ferreira, J. Lobo, J. Dias, "Bayesian real-time perception algorithms on GPU —
    Real-time implementation of Bayesian models for multimodal perception using CUDA",
    Journal of Real-Time Image Processing 6(3), 2011.
[2] J. F. Ferreira, C. Pinho, J. Dias, "Bayesian sensor model for egocentric stereovision",
    ISR – University of Coimbra, 2008.
[3] J. F. Ferreira, P. Bessière, K. Mekhnacha, J. Lobo, J. Dias, C. Laugier, "Bayesian models
    for multimodal perception of 3D structure and motion", International Conference on
    Cognitive Systems (CogSys), Karlsruhe, 2008.
[4] C. Pinho, J. F. Ferreira, P. Bessière, J. Dias, "A Bayesian binaural system for 3D
    sound-source localisation", International Conference on Cognitive Systems (CogSys), 2008.
[5] J. F. Ferreira, C. Pinho, J. Dias, "Active exploration using Bayesian models for
    multimodal perception", ICIAR 2008, LNCS 5112, pp. 369–378.
[6] C. Tay, K. Mekhnacha, C. Chen, M. Yguel, C. Laugier, "An efficient formulation of the
    Bayesian occupation filter for target tracking in dynamic environments", International
    Journal of Autonomous Vehicles, 2008.
[7] M. Yguel, O. Aycard, C. Laugier, "Efficient GPU-based construction of occupancy grids
    using several laser range-finders", IEEE/RSJ IROS, 2006.
[8] J. Laurens, J. Droulez, "Bayesian processing of vestibular information", Biological
    Cybernetics 96, 2007.
"""

import os as _os

__version__ = "0.1.0"

# numba's parallel kernels run on OpenMP (its "omp" threading layer) whose workers, by default,
# spin for a while after each kernel waiting for the next one, taking CPU from the depth thread
# and the devices (benchmarks/bench_runtime.py). Passive workers sleep at once. A value the
# user has set is kept; libgomp reads it when the first parallel kernel loads it, after this
# import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
