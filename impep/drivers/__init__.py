"""Device drivers behind small interfaces; open them by URL (DESIGN §3, §8).

    >>> from impep.drivers import open_pantilt
    >>> with open_pantilt("fake://") as ptu:        # or "/dev/ttyUSB0", "socket://host:4000"
    ...     ptu.move_to(0.2, 0.0)

Backends are imported when a device is opened, never here.
"""

from .base import (AudioBlock, AudioDevice, Device, DeviceClosed, DeviceError, DeviceNotFound,
                   DeviceRefused, DeviceTimeout, ImuSample, InertialSensor, LimitError, PanTilt,
                   PanTiltState, ProtocolError, StereoCamera, StereoFrame, StreamStats,
                   open_audio, open_imu, open_pantilt, open_stereo)

__all__ = ["AudioBlock", "AudioDevice", "Device", "DeviceClosed", "DeviceError",
           "DeviceNotFound", "DeviceRefused", "DeviceTimeout", "ImuSample", "InertialSensor",
           "LimitError", "PanTilt", "PanTiltState", "ProtocolError", "StereoCamera",
           "StereoFrame", "StreamStats", "open_audio", "open_imu", "open_pantilt",
           "open_stereo"]
