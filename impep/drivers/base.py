"""Device interfaces, samples, errors and the ``open_*`` factories.

The pattern follows python-can's bus: each interface is a small ABC whose *public* methods do
the shared work once (closed-state check, argument and limit checks, default timeouts,
logging) and call one *private* hook (``_move_to``, ``_read`` …) that a backend implements.

Backends are found by the URL's scheme and imported only when opened, so ``import impep``
never pulls in cv2, sounddevice or numba:

=================  ==============================================================
URL                backend
=================  ==============================================================
``fake://``        the simulated device of :mod:`impep.fakes` (a digital twin)
``/dev/ttyUSB0``   the real driver on that serial port
``socket://h:p``   the real driver over any pyserial URL (``rfc2217://``, ``loop://`` …)
``zenoh://h/ptu``  a device served by another machine (:mod:`impep.drivers.zenoh_remote`)
=================  ==============================================================

Units inside: seconds, metres, radians, m/s², rad/s. Degrees only at the user's edge.
"""

from __future__ import annotations

import importlib
import logging
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator

import numpy as np

from impep.clock import Clock, WallClock

log = logging.getLogger("impep.drivers")


# --------------------------------------------------------------------------------------------
# Errors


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


class LimitError(ValueError):
    """A command outside the unit's limits, refused before anything was sent."""


# --------------------------------------------------------------------------------------------
# Samples


@dataclass(frozen=True)
class ImuSample:
    """One inertial measurement, in the sensor frame {I}.

    t: host monotonic time of arrival (s); acc (3,) m/s²; gyr (3,) rad/s; mag (3,) in units
    of the earth field (arbitrary scale); quat (4,) w, x, y, z sensor → world as the unit
    estimates it, or None; counter: the unit's sample counter, or None; t_device: the unit's
    own time stamp (s), or None.
    """

    t: float
    acc: np.ndarray
    gyr: np.ndarray
    mag: np.ndarray | None = None
    quat: np.ndarray | None = None
    counter: int | None = None
    t_device: float | None = None


@dataclass(frozen=True)
class StereoFrame:
    """A left/right image pair exposed together.

    t: capture time (s, the clock of the capturing machine); left, right: (H, W) uint8 mono
    or (H, W, 3) uint8 BGR; index: frame number since the stream started.
    """

    t: float
    left: np.ndarray
    right: np.ndarray
    index: int = 0


@dataclass(frozen=True)
class AudioBlock:
    """Binaural samples: data (n, 2) float32 in [-1, 1], left then right; t: capture time of
    the first sample (s); samplerate (Hz)."""

    t: float
    data: np.ndarray
    samplerate: float


@dataclass(frozen=True)
class PanTiltState:
    """Where the head is: pan, tilt (rad) measured by the unit, and whether it is moving."""

    t: float
    pan: float
    tilt: float
    moving: bool = False


@dataclass
class StreamStats:
    """Counters a stream keeps so that nothing is lost silently."""

    samples: int = 0
    gaps: int = 0          # samples the unit skipped (counter jumps)
    wraps: int = 0         # counter wrap-arounds
    dropped: int = 0       # frames dropped by the host (checksum, overrun, unpaired)
    overruns: int = 0
    extra: dict[str, int] = field(default_factory=dict)


# --------------------------------------------------------------------------------------------
# Base device


class Device(ABC):
    """What every device has: a name, a port, a clock, a closed state, a context manager."""

    kind: str = "device"

    def __init__(self, *, port: str, clock: Clock | None = None,
                 timeout: float = 2.0) -> None:
        self.port = port
        self.clock: Clock = clock if clock is not None else WallClock()
        self.timeout = float(timeout)
        self._closed = False
        self._close_hooks: list[Callable[[], None]] = []
        self.log = logging.getLogger(f"impep.drivers.{self.kind}")

    def add_close_hook(self, hook: Callable[[], None]) -> None:
        """Run ``hook`` after this device closes (a fake stops its emulator this way)."""
        self._close_hooks.append(hook)

    # -- errors that name this device
    def error(self, cls: type[DeviceError], message: str, hint: str | None = None,
              **kw: Any) -> DeviceError:
        return cls(message, device=self.kind, port=self.port, hint=hint, **kw)

    def _check_open(self) -> None:
        if self._closed:
            raise self.error(DeviceClosed, "used after close()", "open it again")

    def _timeout(self, timeout: float | None) -> float:
        t = self.timeout if timeout is None else float(timeout)
        if not (t >= 0 and math.isfinite(t)):
            raise ValueError(f"timeout must be a finite number of seconds >= 0, got {timeout!r}")
        return t

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Release the device. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._close()
        finally:
            for hook in self._close_hooks:
                try:
                    hook()
                except Exception:  # a failing hook must not hide the others
                    self.log.exception("close hook failed")
            self.log.debug("closed %s", self.port)

    def _close(self) -> None:  # pragma: no cover - trivial default
        pass

    def info(self) -> dict[str, Any]:
        """What the device is (model, firmware, settings), for ``impep-run --check``."""
        return {"port": self.port}

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # close ports left open by a failing caller
        try:
            if not self._closed:
                self.close()
        except Exception:
            pass


# --------------------------------------------------------------------------------------------
# Pan-tilt


class PanTilt(Device):
    """A motorised pan-tilt neck. Angles in radians; pan positive turns the head left
    (counter-clockwise seen from above), tilt positive raises the gaze."""

    kind = "ptu"

    @property
    @abstractmethod
    def limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((pan_min, pan_max), (tilt_min, tilt_max)) in radians, as the unit reports them."""

    @property
    @abstractmethod
    def speed_limits(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((pan_lo, pan_hi), (tilt_lo, tilt_hi)) speed bounds in rad/s."""

    def check_target(self, pan: float, tilt: float, clamp: bool = True) -> tuple[float, float]:
        """Clamp (or refuse, ``clamp=False``) a target to the unit's limits."""
        for name, v in (("pan", pan), ("tilt", tilt)):
            if not math.isfinite(v):
                raise LimitError(f"{name} must be a finite angle in radians, got {v!r}")
        (p0, p1), (t0, t1) = self.limits
        inside = p0 <= pan <= p1 and t0 <= tilt <= t1
        if not inside and not clamp:
            raise LimitError(
                f"target pan {math.degrees(pan):.2f}°, tilt {math.degrees(tilt):.2f}° is outside "
                f"the unit's limits pan [{math.degrees(p0):.2f}°, {math.degrees(p1):.2f}°], "
                f"tilt [{math.degrees(t0):.2f}°, {math.degrees(t1):.2f}°]")
        return min(max(pan, p0), p1), min(max(tilt, t0), t1)

    def move_to(self, pan: float, tilt: float, wait: bool = True, *, clamp: bool = True,
                timeout: float | None = None) -> tuple[float, float]:
        """Command an absolute position (rad). Returns the target actually sent.

        ``clamp=True`` clamps to the limits, ``clamp=False`` raises :class:`LimitError`;
        nothing beyond the limits is ever sent. ``wait=False`` returns at once (the gaze loop's
        non-blocking move); ``wait=True`` returns when the move is done.
        """
        self._check_open()
        pan, tilt = self.check_target(float(pan), float(tilt), clamp)
        self.log.debug("move_to pan=%.5f tilt=%.5f wait=%s", pan, tilt, wait)
        sent = self._move_to(pan, tilt)
        if wait:
            self.wait(timeout)
        return sent

    def wait(self, timeout: float | None = None) -> None:
        """Block until the commanded moves are done (DeviceTimeout after ``timeout``)."""
        self._check_open()
        self._wait(None if timeout is None else self._timeout(timeout))

    def position(self) -> tuple[float, float]:
        """(pan, tilt) in radians, measured by the unit."""
        self._check_open()
        return self._position()

    def state(self) -> PanTiltState:
        self._check_open()
        pan, tilt = self._position()
        return PanTiltState(self.clock.now(), pan, tilt, self._is_moving())

    def is_moving(self) -> bool:
        self._check_open()
        return self._is_moving()

    def halt(self) -> None:
        """Stop both axes now."""
        self._check_open()
        self._halt()

    def set_speed(self, pan_speed: float, tilt_speed: float) -> None:
        """Set the slew speed of each axis (rad/s), refused outside the unit's bounds."""
        self._check_open()
        (plo, phi), (tlo, thi) = self.speed_limits
        for name, v, lo, hi in (("pan", pan_speed, plo, phi), ("tilt", tilt_speed, tlo, thi)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise LimitError(
                    f"{name} speed {math.degrees(v):.2f}°/s is outside the unit's bounds "
                    f"[{math.degrees(lo):.2f}, {math.degrees(hi):.2f}]°/s")
        self._set_speed(pan_speed, tilt_speed)

    @abstractmethod
    def _move_to(self, pan: float, tilt: float) -> tuple[float, float]: ...

    @abstractmethod
    def _wait(self, timeout: float | None) -> None: ...

    @abstractmethod
    def _position(self) -> tuple[float, float]: ...

    @abstractmethod
    def _is_moving(self) -> bool: ...

    @abstractmethod
    def _halt(self) -> None: ...

    @abstractmethod
    def _set_speed(self, pan_speed: float, tilt_speed: float) -> None: ...


# --------------------------------------------------------------------------------------------
# Inertial


class InertialSensor(Device):
    """A stream of :class:`ImuSample`. Iterating yields samples until closed."""

    kind = "imu"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.stats = StreamStats()

    @property
    def rate_hz(self) -> float:
        """The output rate the unit was configured to (Hz)."""
        return self._rate_hz()

    def read(self, timeout: float | None = None) -> ImuSample:
        """The next sample; :class:`DeviceTimeout` if none arrives within ``timeout`` s."""
        self._check_open()
        sample = self._read(self._timeout(timeout))
        self.stats.samples += 1
        return sample

    def __iter__(self) -> Iterator[ImuSample]:
        while not self._closed:
            yield self.read()

    @abstractmethod
    def _read(self, timeout: float) -> ImuSample: ...

    @abstractmethod
    def _rate_hz(self) -> float: ...


# --------------------------------------------------------------------------------------------
# Audio


class AudioDevice(Device):
    """Binaural input (two channels, left then right) and a stimulus output."""

    kind = "audio"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.stats = StreamStats()

    @property
    def samplerate(self) -> float:
        return self._samplerate()

    def read(self, n_frames: int, timeout: float | None = None) -> np.ndarray:
        """The next ``n_frames`` captured frames, float32 (n, 2)."""
        return self.read_block(n_frames, timeout).data

    def read_block(self, n_frames: int, timeout: float | None = None) -> AudioBlock:
        """Like :meth:`read`, with the capture time of the first frame."""
        self._check_open()
        n = int(n_frames)
        if n <= 0:
            raise ValueError(f"n_frames must be a positive number of frames, got {n_frames!r}")
        return self._read_block(n, self._timeout(timeout))

    def playrec(self, signal: np.ndarray, timeout: float | None = None) -> np.ndarray:
        """Play ``signal`` (n,) or (n, 1|2) float on the output, record both inputs for the
        same n frames, aligned for the device's latency. Returns float32 (n, 2)."""
        self._check_open()
        sig = np.asarray(signal, dtype=np.float32)
        if sig.ndim == 2 and sig.shape[1] in (1, 2):
            pass
        elif sig.ndim == 1:
            sig = sig[:, None]
        else:
            raise ValueError(f"signal must be (n,) or (n, 1|2), got shape {sig.shape}")
        if not np.all(np.isfinite(sig)):
            raise ValueError("signal holds NaN or inf")
        limit = self._timeout(timeout) + self.clock.wall_seconds(len(sig) / self.samplerate)
        return self._playrec(sig, limit)

    @abstractmethod
    def _samplerate(self) -> float: ...

    @abstractmethod
    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock: ...

    @abstractmethod
    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray: ...


# --------------------------------------------------------------------------------------------
# Stereo camera


class StereoCamera(Device):
    """A synchronised stereo pair."""

    kind = "stereo"

    def __init__(self, **kw: Any) -> None:
        super().__init__(**kw)
        self.stats = StreamStats()

    def grab(self, timeout: float | None = None) -> StereoFrame:
        """The next left/right pair; :class:`DeviceTimeout` if none within ``timeout`` s."""
        self._check_open()
        frame = self._grab(self._timeout(timeout))
        self.stats.samples += 1
        return frame

    @abstractmethod
    def _grab(self, timeout: float) -> StereoFrame: ...


# --------------------------------------------------------------------------------------------
# Factories

# kind -> scheme -> "module:callable". "" is the default for serial paths and pyserial URLs.
_BACKENDS: dict[str, dict[str, str]] = {
    "ptu": {"fake": "impep.fakes.ptu:open_fake_pantilt", "": "impep.drivers.ptu:PtuDriver"},
    "imu": {"fake": "impep.fakes.xsens:open_fake_imu", "": "impep.drivers.xsens:XsensDriver"},
    "audio": {"fake": "impep.fakes.audio:open_fake_audio",
              "": "impep.drivers.edirol:EdirolAudio",
              "sounddevice": "impep.drivers.edirol:EdirolAudio"},
    "stereo": {"fake": "impep.fakes.cameras:open_fake_stereo",
               "dc1394": "impep.drivers.guppy:open_dc1394",
               "opencv": "impep.drivers.guppy:open_opencv",
               "replay": "impep.drivers.guppy:open_replay"},
}
# served by another machine (impep-run --serve): zenoh://HOST[:PORT]/KIND
_BACKENDS["ptu"]["zenoh"] = "impep.drivers.zenoh_remote:open_remote_pantilt"
_BACKENDS["imu"]["zenoh"] = "impep.drivers.zenoh_remote:open_remote_imu"
_BACKENDS["audio"]["zenoh"] = "impep.drivers.zenoh_remote:open_remote_audio"
_BACKENDS["stereo"]["zenoh"] = "impep.drivers.zenoh_remote:open_remote_stereo"

# schemes that are pyserial URLs, passed through to serial.serial_for_url unchanged
SERIAL_SCHEMES = {"socket", "rfc2217", "loop", "spy", "alt", "hwgrep", "cp2110"}


def scheme_of(url: str) -> str:
    """``'fake'`` for ``fake://…``, ``''`` for a device path or a pyserial URL."""
    if "://" not in url:
        return ""
    scheme = url.split("://", 1)[0].lower()
    return "" if scheme in SERIAL_SCHEMES else scheme


def _backend(kind: str, url: str) -> Callable[..., Any]:
    if not isinstance(url, str) or not url:
        raise ValueError(f"{kind} URL must be a non-empty string, got {url!r}")
    table = _BACKENDS[kind]
    scheme = scheme_of(url)
    if scheme not in table:
        known = ", ".join(f"{s}://" for s in table if s) + (", a serial path or pyserial URL"
                                                          if "" in table else "")
        raise ValueError(f"unknown {kind} URL scheme {scheme!r} in {url!r}; use {known}")
    module_name, attr = table[scheme].split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DeviceNotFound(f"backend {module_name} cannot be imported: {exc}", device=kind,
                             port=url, hint="install the package it names") from exc
    return getattr(module, attr)


def open_pantilt(url: str, **opts: Any) -> PanTilt:
    """Open a pan-tilt unit: ``/dev/ttyUSB0``, ``socket://host:4000`` or ``fake://``."""
    return _backend("ptu", url)(url, **opts)


def open_imu(url: str, **opts: Any) -> InertialSensor:
    """Open an inertial unit: ``/dev/ttyUSB1``, any pyserial URL, or ``fake://``."""
    return _backend("imu", url)(url, **opts)


def open_audio(url: str, **opts: Any) -> AudioDevice:
    """Open the binaural audio: a PortAudio device name (``FA-66``) or ``fake://``."""
    return _backend("audio", url)(url, **opts)


def open_stereo(url: str, **opts: Any) -> StereoCamera:
    """Open a stereo pair: ``dc1394://GUID``, ``opencv://INDEX``, ``replay://DIR``, ``fake://``."""
    return _backend("stereo", url)(url, **opts)
