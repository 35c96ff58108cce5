"""impep.inertial: the vestibular particle filter (attitude from gyro and accelerometer, after
Laurens & Droulez, "Bayesian processing of vestibular information", Biological Cybernetics
2007). numba is imported only when a filter is built."""

from .metrics import heading_error, inclination_error, rms_deg
from .particle import FilterParams, InertialEstimate, VestibularFilter, level_attitude, track

__all__ = ["FilterParams", "InertialEstimate", "VestibularFilter", "heading_error",
           "inclination_error", "level_attitude", "rms_deg", "track"]
