"""impep.inertial: the vestibular particle filter of seed 002 §4.1.2 (attitude from gyro and
accelerometer). numba is imported only when a filter is built."""

from .metrics import heading_error, inclination_error, rms_deg
from .particle import FilterParams, InertialEstimate, VestibularFilter, level_attitude, track

__all__ = ["FilterParams", "InertialEstimate", "VestibularFilter", "heading_error",
           "inclination_error", "level_attitude", "rms_deg", "track"]
