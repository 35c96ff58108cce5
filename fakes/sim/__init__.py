"""The simulated world the fakes sense (installed as ``impep.fakes.sim``).

Contents
--------
:mod:`.world`            the clock, the head the fake PTU moves, the scene and its sound sources
:mod:`.camera_render`    left and right views by ray casting, with each pixel's truth
:mod:`.raycast_kernels`  the ray caster's numba kernels
:mod:`.textures`         procedural surface textures (what a stereo matcher matches)
:mod:`.binaural_render`  the sources at the head's two microphones
:mod:`.sphere_head`      the pressure on a rigid spherical head
:mod:`.sphere_kernels`   the rigid-sphere series, compiled
:mod:`.sound_signals`    what the sources emit (speech-like, noise, tones)

The default scene is that of Fig. 16 of [1]: two speakers talking in turns.

References
----------
[1] J. F. Ferreira, J. Lobo, J. Dias, "Bayesian real-time perception algorithms on GPU —
    Real-time implementation of Bayesian models for multimodal perception using CUDA",
    Journal of Real-Time Image Processing 6(3), 2011.
"""
