"""impep.bvm — the Bayesian Volumetric Map [1], [3].

An egocentric log-spherical map of occupancy and local motion, updated by a Bayesian
occupancy filter [6], fed by the stereovision [2], [7] and binaural [3], [4] sensor models,
and read by entropy-based active exploration [5]. Equations: ``docs/design.md``.

Contents
--------
:mod:`.grid`              :class:`Grid`, the log-spherical grid (distance, azimuth, elevation)
:mod:`.filter`            :class:`OccupancyFilter`: the filter with local motion and egomotion
:mod:`.vision_model`      :class:`VisionModel` / :func:`vision_loglik`: depth map → evidence
:mod:`.auditory_model`    :class:`AuditoryModel` / :func:`auditory_loglik`: binaural cues → evidence
:mod:`.exploration`       entropy, frontier, utility and the gaze chooser
:mod:`.snapshot`          map snapshots (``.npz``) and their pictures
:mod:`.filter_kernels`, :mod:`.vision_kernels`, :mod:`.auditory_kernels`, :mod:`.explore_kernels`
                          each model's numba kernels, beside it
:mod:`.live`              the live loop that runs the map on a head's devices

``import impep.bvm`` does not import numba: the kernels (``*_kernels`` beside each model) are
compiled, or loaded from numba's cache, on first use. The modules above import nothing from
:mod:`.live`, the drivers or the fakes.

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
"""

from impep.bvm.auditory_model import AuditoryModel, auditory_loglik
from impep.bvm.filter import OccupancyFilter, motion_set
from impep.bvm.grid import Grid
from impep.bvm.vision_model import VisionModel, vision_loglik

__all__ = ["Grid", "OccupancyFilter", "motion_set", "VisionModel", "vision_loglik",
           "AuditoryModel", "auditory_loglik"]
