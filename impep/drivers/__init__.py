"""Device drivers behind small interfaces; open them by URL.

    >>> from impep.drivers import open_pantilt
    >>> with open_pantilt("fake://") as ptu:        # or "/dev/ttyUSB0", "socket://host:4000"
    ...     ptu.move_to(0.2, 0.0)

Contents
--------
:mod:`.errors`        the error hierarchy (``DeviceError`` and its kinds)
:mod:`.samples`       what devices deliver (frames, samples, blocks, states)
:mod:`.interfaces`    the ABCs: ``PanTilt``, ``InertialSensor``, ``AudioDevice``, ``StereoCamera``
:mod:`.registry`      the kinds, their backends, ``open_*``
:mod:`.rig_devices`   a rig file's sections as driver options
:mod:`.ptu_codec`     Directed Perception ASCII protocol, pure codec [1]
:mod:`.ptu`           the PTU driver
:mod:`.xsens_codec`   Xsens MT binary protocol, pure codec [2], [3]
:mod:`.xsens`         the Xsens MTi driver
:mod:`.portaudio`     binaural audio through PortAudio (tested with the Edirol FA-66)
:mod:`.stereo`        the camera pair's backends (pairing, libdc1394, OpenCV, replay)

Backends are imported when a device is opened, never here.

References
----------
[1] Directed Perception, "Pan-Tilt Unit (Model PTU-D46) User's Manual", v2.14.
[2] Xsens Technologies, "MT Low-Level Communication Protocol Documentation", doc. MT0101P.
[3] Xsens Technologies, "MTi and MTx User Manual and Technical Documentation", doc. MT0100P.
"""

from .errors import (DeviceClosed, DeviceError, DeviceGone, DeviceLost, DeviceNotFound,
                     DeviceRefused, DeviceSilent, DeviceTimeout, EndOfRecording, LimitError,
                     MoveInterrupted, NotSupported, ProtocolError)
from .interfaces import AudioDevice, Device, InertialSensor, PanTilt, Recovery, StereoCamera
from .registry import (KINDS, SERIAL_SCHEMES, backend_present, open_audio, open_device,
                       open_imu, open_pantilt, open_stereo, scheme_of)
from .samples import AudioBlock, ImuSample, PanTiltState, StereoFrame, StreamStats

__all__ = ["AudioBlock", "AudioDevice", "Device", "DeviceClosed", "DeviceError", "DeviceGone",
           "DeviceLost", "DeviceNotFound", "DeviceRefused", "DeviceSilent", "DeviceTimeout",
           "EndOfRecording", "ImuSample", "InertialSensor", "KINDS", "LimitError",
           "MoveInterrupted", "NotSupported", "PanTilt", "PanTiltState", "ProtocolError",
           "Recovery", "SERIAL_SCHEMES", "StereoCamera", "StereoFrame", "StreamStats",
           "backend_present", "open_audio", "open_device", "open_imu", "open_pantilt",
           "open_stereo", "scheme_of"]
