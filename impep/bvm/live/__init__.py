"""The live loop (``impep-run``): the map run on a head's devices, in real time [1].

Contents
--------
:mod:`.loop`          :class:`Runtime`: egomotion, vision, audition, filter, exploration, gaze
:mod:`.rig`           :func:`open_rig`: the devices a rig file names, or the simulated rig
:mod:`.readers`       one thread per streaming device, keeping its newest output
:mod:`.depth_worker`  stereo and the vision model on their own thread, one step ahead
:mod:`.slots`         the real-time step grid: which slot the next step takes
:mod:`.audition`      a step's pooled cues and the voice's pull on the gaze
:mod:`.objects`       objects in the map and their tracks
:mod:`.summary`       ``summary.json``
:mod:`.recording`     Rerun recording (``--record``)

Timing and tuning keys: ``docs/live-loop.md``. The map's own modules (:mod:`impep.bvm`)
import nothing from here.

References
----------
[1] J. F. Ferreira, J. Lobo, J. Dias, "Bayesian real-time perception algorithms on GPU —
    Real-time implementation of Bayesian models for multimodal perception using CUDA",
    Journal of Real-Time Image Processing 6(3), 2011.
"""

from .loop import Runtime
from .rig import OpenRig, RigError, open_rig
from .summary import RunSummary

__all__ = ["OpenRig", "RigError", "RunSummary", "Runtime", "open_rig"]
