"""The errors every driver raises. Each names the device, its port and what to check.

::

    Exception
     ├── DeviceError                 a device failed (device, port, hint)
     │    ├── DeviceNotFound         nothing there: no port, no device, backend missing
     │    ├── DeviceTimeout          no answer in time
     │    ├── ProtocolError          an answer, but not in the device's protocol
     │    ├── DeviceRefused          the unit said no (``reply``: its own words)
     │    ├── DeviceClosed           used after ``close()``
     │    └── NotSupported           an optional capability this device does not have
     └── ValueError
          └── LimitError             a command outside the unit's limits, never sent
"""

from __future__ import annotations

from typing import Any


class DeviceError(Exception):
    """A device failed. Says which device, on which port, and what to check."""

    def __init__(self, message: str, *, device: str = "device", port: str | None = None,
                 hint: str | None = None) -> None:
        self.message = message
        self.device = device
        self.port = port
        self.hint = hint
        super().__init__(str(self))

    def __str__(self) -> str:
        where = f"{self.device} on {self.port}" if self.port else self.device
        text = f"{where}: {self.message}"
        if self.hint:
            text += f" ({self.hint})"
        return text


class DeviceNotFound(DeviceError):
    """Nothing there: no such port, no such device, backend library missing."""


class DeviceTimeout(DeviceError):
    """The device did not answer in time."""


class ProtocolError(DeviceError):
    """The device answered, but not in its protocol (garbage, bad checksum, wrong reply)."""


class DeviceRefused(DeviceError):
    """The unit said no. ``reply`` holds its own words."""

    def __init__(self, message: str, *, reply: str = "", **kw: Any) -> None:
        self.reply = reply
        super().__init__(message, **kw)


class DeviceClosed(DeviceError):
    """The device was used after ``close()``."""


class NotSupported(DeviceError):
    """An optional capability the device does not have (e.g. the true rig of real cameras)."""


class LimitError(ValueError):
    """A command outside the unit's limits, refused before anything was sent."""
