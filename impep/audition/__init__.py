"""impep.audition: the cochlear and binaural units of the binaural system of Pinho, Ferreira,
Bessière & Dias, "A Bayesian binaural system for 3D sound-source localisation" (CogSys 2008).

``binaural_cues(block, samplerate)`` is the one-call entry; :class:`CueStream` cuts a live
stream into 50 ms buffers with the cochlea's state kept between them. Light to import: numpy
(scipy.signal and numba load on first use).
"""

from .binaural import (DEFAULT_MAX_ITD, SPEED_OF_SOUND, BinauralCues, BinauralUnit, CueSettings,
                       CueStream, binaural_cues, diffuse_coherence)
from .cochlea import Cochlea, erb, erb_number, erb_space, gammatone_sos

__all__ = ["BinauralCues", "BinauralUnit", "CueSettings", "CueStream", "binaural_cues", "diffuse_coherence",
           "Cochlea", "erb", "erb_number", "erb_space", "gammatone_sos", "DEFAULT_MAX_ITD",
           "SPEED_OF_SOUND"]
