"""The simulated rig (installed as ``impep.fakes``): device emulators, and the world they sense.

Serial devices are emulated at the wire on a pseudo-terminal, so the real drivers run against
them unchanged; the cameras and the audio are faked behind their interfaces. Every fake reads
one :class:`~impep.fakes.sim.world.World`, so the rig behaves as one digital twin.

Contents
--------
:mod:`.ptu`          the PTU-D46's side of the Directed Perception ASCII protocol [1]
:mod:`.xsens`        the Xsens MTi's side of the MT binary protocol [2]
:mod:`.serial_link`  the wire: a pseudo-terminal or a TCP socket
:mod:`.motor`        a stepper axis with a trapezoidal speed profile
:mod:`.audio`        the binaural audio device
:mod:`.cameras`      the stereo pair
:mod:`.sim`          the simulated world: scene, head, camera and sound rendering
``scenarios/``       scenes as TOML (``impep-run --fake --scenario NAME``)

References
----------
[1] Directed Perception, "Pan-Tilt Unit (Model PTU-D46) User's Manual", v2.14.
[2] Xsens Technologies, "MT Low-Level Communication Protocol Documentation", doc. MT0101P.
"""
