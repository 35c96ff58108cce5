"""impep: active multimodal perception on the IMPEP robotic head.

Subpackages: ``drivers`` (devices behind interfaces, opened by URL), ``calibration``, ``vision``,
``audition``, ``inertial``, ``bvm`` (the Bayesian Volumetric Map), ``fakes`` (the simulated
rig), ``cli`` (``impep-calibrate``, ``impep-run``). This module imports none of them, so
``import impep`` stays light.
"""

__version__ = "0.1.0"
