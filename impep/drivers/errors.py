"""The errors every driver raises. Each names the device, its port and what to check.

::

    Exception
     ├── DeviceError                 a device failed (device, port, hint)
     │    ├── DeviceNotFound         nothing there: no port, no device, backend missing
     │    │    └── DeviceLost        it was there and went away; the driver is reconnecting
     │    │         ├── DeviceGone   away longer than the driver's ``max_outage``: given up
     │    │         └── DeviceSilent the unit stopped answering at all (also a DeviceTimeout)
     │    ├── DeviceTimeout          no answer in time
     │    ├── ProtocolError          an answer, but not in the device's protocol
     │    ├── DeviceRefused          the unit said no (``reply``: its own words)
     │    ├── DeviceClosed           used after ``close()``
     │    ├── MoveInterrupted        a move ended short of its target (a halt from elsewhere)
     │    ├── EndOfRecording         a replayed device has nothing more (the run ends there)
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


class DeviceLost(DeviceNotFound):
    """The device went away while in use (port vanished, unit restarted, camera off the bus).

    The driver is reconnecting with a bounded back-off: a later call succeeds once the device
    is back. ``since`` is the monotonic time the loss was seen, ``away_s`` how long it has
    been away, ``cause`` what the backend saw, ``t_lost`` when on the device's clock.
    """

    def __init__(self, message: str, *, since: float = 0.0, away_s: float = 0.0,
                 cause: str = "", t_lost: float | None = None, **kw: Any) -> None:
        self.since = since
        self.away_s = away_s
        self.cause = cause
        self.t_lost = t_lost      # on the device's clock (None: not known yet)
        super().__init__(message, **kw)


class DeviceGone(DeviceLost):
    """Away for longer than the driver's ``max_outage``: it stopped trying (close and
    open it again, or raise ``max_outage``)."""


class DeviceTimeout(DeviceError):
    """The device did not answer in time."""


class DeviceSilent(DeviceLost, DeviceTimeout):
    """The unit stopped answering altogether (not even a resynchronisation): a loss for the
    recovery policy, and still the timeout it was for a caller that handles timeouts."""


class MoveInterrupted(DeviceError):
    """A blocking move ended short of its target: something else halted the head (another
    client's watchdog, a halt from another client, the unit restarting)."""


class ProtocolError(DeviceError):
    """The device answered, but not in its protocol (garbage, bad checksum, wrong reply)."""


class DeviceRefused(DeviceError):
    """The unit said no. ``reply`` holds its own words."""

    def __init__(self, message: str, *, reply: str = "", **kw: Any) -> None:
        self.reply = reply
        super().__init__(message, **kw)


class DeviceClosed(DeviceError):
    """The device was used after ``close()``."""


class EndOfRecording(DeviceError):
    """A replayed device has nothing more: the clock passed the recording's end. A loop ends
    its run on it as on reaching its duration, not as a failure."""


class NotSupported(DeviceError):
    """An optional capability the device does not have (e.g. the true rig of real cameras)."""


class LimitError(ValueError):
    """A command outside the unit's limits, refused before anything was sent."""
