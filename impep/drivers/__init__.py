"""Device drivers behind small interfaces; open them by URL.

    >>> from impep.drivers import open_pantilt
    >>> with open_pantilt("fake://") as ptu:        # or "/dev/ttyUSB0", "socket://host:4000"
    ...     ptu.move_to(0.2, 0.0)

Modules: :mod:`.errors` (the error hierarchy), :mod:`.samples` (what devices deliver),
:mod:`.interfaces` (the ABCs), :mod:`.registry` (the kinds, their backends, ``open_*``),
:mod:`.rig_devices` (a rig file's sections as driver options); one module per protocol:
:mod:`.ptu_codec` + :mod:`.ptu` (Directed Perception ASCII), :mod:`.xsens_codec` +
:mod:`.xsens` (Xsens MT binary), :mod:`.portaudio` (binaural audio), :mod:`.stereo` (the
camera pair's backends). Backends are imported when a device is opened, never here.
"""

from .errors import (DeviceClosed, DeviceError, DeviceGone, DeviceLost, DeviceNotFound,
                     DeviceRefused, DeviceTimeout, LimitError, MoveInterrupted, NotSupported,
                     ProtocolError)
from .interfaces import AudioDevice, Device, InertialSensor, PanTilt, Recovery, StereoCamera
from .registry import (KINDS, SERIAL_SCHEMES, backend_present, open_audio, open_device,
                       open_imu, open_pantilt, open_stereo, scheme_of)
from .samples import AudioBlock, ImuSample, PanTiltState, StereoFrame, StreamStats

__all__ = ["AudioBlock", "AudioDevice", "Device", "DeviceClosed", "DeviceError",
           "DeviceGone", "DeviceLost", "MoveInterrupted", "Recovery", "DeviceNotFound", "DeviceRefused", "DeviceTimeout", "ImuSample", "InertialSensor",
           "KINDS", "LimitError", "NotSupported", "PanTilt", "PanTiltState", "ProtocolError",
           "SERIAL_SCHEMES", "StereoCamera", "StereoFrame", "StreamStats", "backend_present",
           "open_audio", "open_device", "open_imu", "open_pantilt", "open_stereo",
           "scheme_of"]
