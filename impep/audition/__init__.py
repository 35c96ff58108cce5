"""impep.audition: the cochlear and binaural units (seed 002 §3, seed 000 "Binaural Sensor
Description").

``binaural_cues(block, samplerate)`` is the one-call entry; :class:`CueStream` cuts a live
stream into 50 ms buffers with the cochlea's state kept between them. Light to import: numpy
(scipy.signal and numba load on first use).
"""

from .binaural import (DEFAULT_MAX_ITD, SPEED_OF_SOUND, BinauralCues, BinauralUnit, CueSettings,
                       CueStream, binaural_cues)
from .cochlea import Cochlea, erb, erb_number, erb_space, gammatone_sos

__all__ = ["BinauralCues", "BinauralUnit", "CueSettings", "CueStream", "binaural_cues",
           "Cochlea", "erb", "erb_number", "erb_space", "gammatone_sos", "DEFAULT_MAX_ITD",
           "SPEED_OF_SOUND"]
