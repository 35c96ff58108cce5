"""impep: active multimodal perception on the IMPEP robotic head.

Subpackages: ``drivers`` (devices behind interfaces, opened by URL), ``calibration``, ``vision``,
``audition``, ``inertial``, ``bvm`` (the Bayesian Volumetric Map), ``fakes`` (the simulated
rig), ``cli`` (``impep-calibrate``, ``impep-run``). This module imports none of them, so
``import impep`` stays light.
"""

import os as _os

__version__ = "0.1.0"

# numba's parallel kernels run on OpenMP (its "omp" threading layer) whose workers, by default,
# spin for a while after each kernel waiting for the next one, taking CPU from the depth thread
# and the devices (benchmarks/bench_runtime.py). Passive workers sleep at once. A value the user has set is kept; libgomp reads it when the
# first parallel kernel loads it, after this import.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
