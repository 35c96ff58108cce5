"""Devices served over Zenoh: the head's machine serves them, any other opens them by URL.

The two-PC split of [1] (one PC for sensing and the map, one for the head's motors), on
Zenoh. Usage, TLS and the wire format: ``docs/network.md``.

Contents
--------
:mod:`.wire`     the wire format: preamble, JSON header, raw little-endian arrays (no pickle)
:mod:`.keys`     the key scheme shared by host and clients
:mod:`.session`  Zenoh sessions: explicit endpoints, no scouting, TLS
:mod:`.client`   ``zenoh://HOST[:PORT]/KIND`` backends behind the usual interfaces
:mod:`.host`     the device host (``impep-run --serve``): watchdog, limits

Nothing here imports ``zenoh`` until a session is opened.

References
----------
[1] J. F. Ferreira, J. Lobo, J. Dias, "Bayesian real-time perception algorithms on GPU —
    Real-time implementation of Bayesian models for multimodal perception using CUDA",
    Journal of Real-Time Image Processing 6(3), 2011.
"""
