"""Stereovision: rectification, disparity with confidence, and the cyclopean depth map.

``cyclopean_depth(left, right, rig)`` turns a stereo pair into per-pixel lines of sight
(θ, φ) in the egocentric frame {E}, distances ρ̂ and their σρ (Ferreira, Lobo and Dias,
"Bayesian real-time perception algorithms on GPU", J. Real-Time Image Processing 2011), the
input of the BVM's vision sensor model.
Importing this package does not import cv2 (the functions do, when called).
"""

from .stereo import (CyclopeanDepth, Disparity, StereoRig, compute_disparity,
                     cyclopean_depth, cyclopean_points, depth_from_disparity)

__all__ = ["StereoRig", "cyclopean_depth", "CyclopeanDepth", "Disparity", "compute_disparity",
           "cyclopean_points", "depth_from_disparity"]
