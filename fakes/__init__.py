"""The simulated rig (installed as ``impep.fakes``): one world, and a fake for each device.

``world`` holds the clock, the head and the scene; each fake reads the same world, so the rig
behaves as one digital twin. Serial devices are emulated at the wire on a pseudo-terminal, so
the real drivers run against them unchanged.
"""
