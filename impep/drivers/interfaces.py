"""The device interfaces: small ABCs whose public methods do the shared work once.

After python-can's bus: each interface's *public* methods do the closed-state check, argument
and limit checks, default timeouts and logging, then call one *private* hook (``_move_to``,
``_read`` …) that a backend implements. Units inside: seconds, metres, radians, m/s², rad/s.
"""

from __future__ import annotations

import logging
import math
from abc import ABC, abstractmethod
from typing import Any, Callable, Iterator

import numpy as np

from impep.clock import Clock, WallClock

from .errors import DeviceClosed, DeviceError, LimitError, NotSupported
from .samples import AudioBlock, ImuSample, PanTiltState, StereoFrame, StreamStats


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
    #: targets beyond the limits are clamped (True) or refused with LimitError (False) by
    #: default; a driver's ``clamp`` option sets it for its unit
    clamp: bool = True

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

    def move_to(self, pan: float, tilt: float, wait: bool = True, *, clamp: bool | None = None,
                timeout: float | None = None) -> tuple[float, float]:
        """Command an absolute position (rad). Returns the target actually sent.

        ``clamp=True`` clamps to the limits, ``clamp=False`` raises :class:`LimitError`
        (None: the unit's :attr:`clamp`); nothing beyond the limits is ever sent. ``wait=False`` returns at once (the gaze loop's
        non-blocking move); ``wait=True`` returns when the move is done.
        """
        self._check_open()
        clamp = self.clamp if clamp is None else clamp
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
    """A synchronised stereo pair.

    ``fps``: the pair's nominal frame rate (frames/s), or None where the backend cannot know
    it (a free-running webcam). :meth:`true_rig` is an optional capability.
    """

    kind = "stereo"

    def __init__(self, *, fps: float | None = None, **kw: Any) -> None:
        super().__init__(**kw)
        self.fps: float | None = None if fps is None else float(fps)
        self.stats = StreamStats()

    def true_rig(self):
        """The pair's exact :class:`impep.vision.StereoRig`, known only to a simulated pair.

        Raises :class:`NotSupported` on real cameras: calibrate them (``impep-calibrate
        stereo``) and give the rig file's ``cameras.calibration``.
        """
        raise self.error(NotSupported, "real cameras do not know their own rig",
                         "run impep-calibrate stereo and set cameras.calibration")

    def grab(self, timeout: float | None = None) -> StereoFrame:
        """The next left/right pair; :class:`DeviceTimeout` if none within ``timeout`` s."""
        self._check_open()
        frame = self._grab(self._timeout(timeout))
        self.stats.samples += 1
        return frame

    @abstractmethod
    def _grab(self, timeout: float) -> StereoFrame: ...
