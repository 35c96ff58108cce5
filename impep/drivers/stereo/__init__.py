"""The stereo pair: two Allied Vision Guppy cameras (IEEE 1394 IIDC) or any other pair.

Backends, by the URL's scheme (:func:`impep.drivers.open_stereo`):

=========================  ===================================================================
``dc1394://``              the first two IIDC cameras on the bus (GUID order: left, right)
``dc1394://GL,GR``         the cameras with these GUIDs (hex), left then right
``opencv://0,1``           two ``cv2.VideoCapture`` devices (V4L2 on Linux), left and right
``opencv://0``             one device delivering side-by-side pairs (split in the middle)
``replay://DIR``           a recording written by :func:`impep.drivers.stereo.replay.record`
=========================  ===================================================================

Modules: :mod:`.pairing` (frame sources, left/right pairing), :mod:`.libdc1394` (the ctypes
binding), :mod:`.dc1394` (the IIDC backend), :mod:`.opencv`, :mod:`.replay`. Nothing here is
imported until a backend is opened.
"""
