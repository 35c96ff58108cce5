"""impep.bvm — the Bayesian Volumetric Map (DESIGN §5; seed 002 §4.1.1).

- :class:`Grid`: the egocentric log-spherical grid (distance, azimuth, elevation).
- :class:`OccupancyFilter`: the Bayesian occupancy filter with local motion, egomotion shift.
- :class:`VisionModel` / :func:`vision_loglik`: the stereovision sensor model (cyclopean depth).
- :class:`AuditoryModel` / :func:`auditory_loglik`: the binaural sensor model (cue table).

``import impep.bvm`` does not import numba: the kernels (``*_kernels`` beside each model) are
compiled, or loaded from numba's cache, on first use.
"""

from impep.bvm.auditory_model import AuditoryModel, auditory_loglik
from impep.bvm.filter import OccupancyFilter, motion_set
from impep.bvm.grid import Grid
from impep.bvm.vision_model import VisionModel, vision_loglik

__all__ = ["Grid", "OccupancyFilter", "motion_set", "VisionModel", "vision_loglik",
           "AuditoryModel", "auditory_loglik"]
