"""The live loop (``impep-run``): the map run on a head's devices.

Modules: :mod:`.loop` (the :class:`Runtime` and its steps), :mod:`.rig` (opening the rig for
the loop), :mod:`.readers` (one thread per streaming device), :mod:`.depth_worker` (stereo
and the vision model on their own thread), :mod:`.slots` (the real-time step grid),
:mod:`.audition` (a step's cues and the voice's pull on the gaze), :mod:`.objects` (objects
in the map and their tracks), :mod:`.summary` (``summary.json``), :mod:`.recording` (Rerun).

The map's own modules (:mod:`impep.bvm`) import nothing from here.
"""

from .loop import Runtime
from .rig import OpenRig, RigError, open_rig
from .summary import RunSummary

__all__ = ["OpenRig", "RigError", "RunSummary", "Runtime", "open_rig"]
