"""The device interfaces: small ABCs whose public methods do the shared work once.

After python-can's bus: each interface's *public* methods do the closed-state check, argument
and limit checks, default timeouts and logging, then call one *private* hook (``_move_to``,
``_read`` …) that a backend implements. Units inside: seconds, metres, radians, m/s², rad/s.

Recovery, done once here for every backend: a hook that finds its device gone (the port
vanished, the unit restarted, the camera left the bus, the stream stopped) raises
:class:`DeviceLost`. The public method then marks the device lost (logged once), and every
later call tries the backend's ``_reopen()`` — which opens the port again and re-runs the
device's start-up — at most once per back-off interval (doubling from
:attr:`Recovery.first_retry` to :attr:`Recovery.max_retry`). A call with a timeout (a read, a
grab, a wait) keeps trying within its timeout, one without (a move command, a position
query) tries once if an attempt is due and otherwise raises :class:`DeviceLost` at once, so
the caller decides what to do meanwhile. Once the device has been away longer than
:attr:`Recovery.max_outage`, calls raise :class:`DeviceGone` and no more attempts are made.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Callable, Iterator

import numpy as np

from impep.clock import Clock, WallClock

from .errors import DeviceClosed, DeviceError, DeviceGone, DeviceLost, LimitError, NotSupported
from .samples import AudioBlock, ImuSample, PanTiltState, StereoFrame, StreamStats


@dataclass(frozen=True)
class Recovery:
    """How a driver comes back after its device went away (the module's notes).

    max_outage : s the device may be away before the driver gives up (inf: never).
    first_retry : s before the first reconnection attempt; each failed attempt doubles it …
    max_retry : … up to this (s), which bounds how long after its port returns a device
        waits to be found again.
    """

    max_outage: float = 30.0
    first_retry: float = 0.05
    max_retry: float = 0.5

    def __post_init__(self) -> None:
        if not self.max_outage > 0:
            raise ValueError(f"max_outage must be > 0 s (inf: never give up), got "
                             f"{self.max_outage!r}")
        if not (0 < self.first_retry <= self.max_retry and math.isfinite(self.max_retry)):
            raise ValueError(f"retry back-off must satisfy 0 < first_retry <= max_retry "
                             f"(finite, s), got {self.first_retry!r}, {self.max_retry!r}")

    def delay(self, attempts: int) -> float:
        """Seconds to wait after ``attempts`` failed attempts."""
        return min(self.max_retry, self.first_retry * 2.0 ** min(attempts, 30))

    @classmethod
    def from_options(cls, max_outage: float | None = None,
                     max_retry: float | None = None) -> "Recovery":
        """The policy from the flat driver options ``max_outage`` and ``max_retry`` (None:
        the default of each)."""
        d = cls()
        mr = d.max_retry if max_retry is None else float(max_retry)
        return cls(max_outage=d.max_outage if max_outage is None else float(max_outage),
                   first_retry=min(d.first_retry, mr), max_retry=mr)


@dataclass
class Outage:
    """One time a device was away: when (monotonic s and the device's clock), why, how many
    reconnection attempts, and when it came back (None while away)."""

    since: float
    t_lost: float
    cause: str
    attempts: int = 0
    next_try: float = 0.0
    last_error: str = ""
    back: float | None = None
    t_back: float | None = None
    gone: bool = False
    kind: type = DeviceLost           # what the loss was raised as (the later raises too)

    @property
    def away_s(self) -> float:
        return (time.monotonic() if self.back is None else self.back) - self.since


class Device(ABC):
    """What every device has: a name, a port, a clock, a closed state, a context manager."""

    kind: str = "device"

    def __init__(self, *, port: str, clock: Clock | None = None,
                 timeout: float = 2.0, recovery: Recovery | None = None) -> None:
        self.port = port
        self.clock: Clock = clock if clock is not None else WallClock()
        self.timeout = float(timeout)
        self._closed = False
        self._close_hooks: list[Callable[[], None]] = []
        self.log = logging.getLogger(f"impep.drivers.{self.kind}")
        #: the reconnection policy (None: a loss is final, DeviceGone at once)
        self.recovery: Recovery | None = Recovery() if recovery is None else recovery
        #: the current outage (None while the device is there) and every one so far
        self.outage: Outage | None = None
        self.outages: list[Outage] = []
        self._recover_lock = threading.Lock()

    def set_recovery(self, recovery: Recovery | None) -> None:
        """Replace the reconnection policy (None: no reconnection)."""
        self.recovery = recovery

    def delivered_until(self) -> float:
        """The device time before which every item has been handed out and none will come:
        a replay knows it while it waits for its next recorded item (+inf after its last);
        a live device cannot (-inf), since its next item may be stamped earlier."""
        return -math.inf

    # -- recovery (the module's notes)
    @property
    def lost(self) -> bool:
        """True while the device is away (a call may bring it back)."""
        return self.outage is not None

    def _reopen(self) -> None:
        """Open the device again and re-run its start-up; raise if it is not back yet.
        A backend that can come back implements it."""
        raise self.error(DeviceGone, "this backend cannot reconnect", "close and open it again")

    def _guard(self, hook: Callable[..., Any], *args: Any, wait: float = 0.0) -> Any:
        """``hook(*args)`` under the recovery policy; ``wait``: s to keep trying to bring a
        lost device back before raising."""
        self._check_open()
        for _ in range(2):     # once more when it came back within ``wait``
            if self.outage is not None:
                self._recover(wait)
            try:
                return hook(*args)
            except DeviceLost as exc:
                if self._closed:
                    raise
                self._lose(exc)
        raise self._lost_error(self.outage or self.outages[-1])

    def _lose(self, exc: DeviceLost) -> None:
        with self._recover_lock:
            if self.outage is not None:
                return
            cause = exc.cause or exc.message
            now = time.monotonic()
            delay = self.recovery.first_retry if self.recovery is not None else 0.0
            self.outage = Outage(since=now, t_lost=self.clock.now(), cause=cause,
                                 next_try=now + delay, kind=type(exc))
            self.outages.append(self.outage)
        if self.recovery is None:
            self.outage.gone = True
            self.log.error("%s on %s lost: %s (no reconnection)", self.kind, self.port, cause)
        else:
            self.log.warning("%s on %s lost: %s; reconnecting (every %g s at most, for up "
                             "to %g s)", self.kind, self.port, cause, self.recovery.max_retry,
                             self.recovery.max_outage)

    def _lost_error(self, o: Outage) -> DeviceLost:
        cls = DeviceGone if o.gone else o.kind
        last = f"; last attempt: {o.last_error}" if o.last_error else ""
        msg = (f"away for {o.away_s:.2f} s ({o.cause}), "
               + ("given up" if o.gone else f"reconnecting, {o.attempts} attempt(s)") + last)
        hint = ("close and open it again, or raise max_outage" if o.gone else
                "it is back as soon as its port or device returns")
        return cls(msg, device=self.kind, port=self.port, hint=hint, since=o.since,
                   away_s=o.away_s, cause=o.cause, t_lost=o.t_lost)

    def _recover(self, wait: float) -> None:
        """Bring a lost device back (attempts on the back-off schedule) within ``wait``
        s, or raise :class:`DeviceLost` (:class:`DeviceGone` once given up)."""
        deadline = time.monotonic() + max(0.0, wait)
        while True:
            o = self.outage
            if o is None:
                return
            if o.gone or self.recovery is None:
                o.gone = True
                raise self._lost_error(o)
            now = time.monotonic()
            if now >= o.next_try and self._recover_lock.acquire(timeout=max(0.0, deadline - now)):
                try:
                    if self.outage is not o:      # another thread brought it back meanwhile
                        continue
                    self._attempt(o)
                finally:
                    self._recover_lock.release()
                if self.outage is None:
                    return
                if o.gone:
                    raise self._lost_error(o)
            now = time.monotonic()
            if now >= deadline or self._closed:
                raise self._lost_error(o)
            time.sleep(max(0.001, min(o.next_try, deadline) - now))

    def _attempt(self, o: Outage) -> None:
        """One reconnection attempt (lock held)."""
        if self._closed:
            return
        try:
            self._reopen()
        except Exception as exc:  # not back yet: whatever the backend saw, try again later
            o.attempts += 1
            # (its own words: the device, port and hint are this error's already)
            o.last_error = exc.message if isinstance(exc, DeviceError) else str(exc)
            now = time.monotonic()
            o.next_try = now + self.recovery.delay(o.attempts)
            if now - o.since > self.recovery.max_outage:
                o.gone = True
                self.log.error("%s on %s gone: away for %.1f s (more than max_outage %g s), "
                               "%d attempts, last: %s", self.kind, self.port, now - o.since,
                               self.recovery.max_outage, o.attempts, exc)
            return
        o.back = time.monotonic()
        o.t_back = self.clock.now()
        self.outage = None
        self.log.warning("%s on %s back after %.2f s (%d failed attempt(s))", self.kind,
                         self.port, o.back - o.since, o.attempts)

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
        # an attempt to reopen in another thread finishes first: no port opened after close
        lock = getattr(self, "_recover_lock", None)   # (None: a constructor that failed)
        locked = lock is not None and lock.acquire(timeout=5.0)
        try:
            self._close()
        finally:
            if locked:
                lock.release()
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
        sent = self._guard(self._move_to, pan, tilt)
        if wait:
            self.wait(timeout)
        return sent

    def wait(self, timeout: float | None = None) -> None:
        """Block until the commanded moves are done (DeviceTimeout after ``timeout``)."""
        t = None if timeout is None else self._timeout(timeout)
        self._guard(self._wait, t, wait=self.timeout if t is None else t)

    def position(self) -> tuple[float, float]:
        """(pan, tilt) in radians, measured by the unit."""
        return self._guard(self._position)

    def state(self) -> PanTiltState:
        pan, tilt = self._guard(self._position)
        return PanTiltState(self.clock.now(), pan, tilt, self._guard(self._is_moving))

    def is_moving(self) -> bool:
        return self._guard(self._is_moving)

    def halt(self) -> None:
        """Stop both axes now."""
        self._guard(self._halt)

    def set_speed(self, pan_speed: float, tilt_speed: float) -> None:
        """Set the slew speed of each axis (rad/s), refused outside the unit's bounds."""
        self._check_open()
        (plo, phi), (tlo, thi) = self.speed_limits
        for name, v, lo, hi in (("pan", pan_speed, plo, phi), ("tilt", tilt_speed, tlo, thi)):
            if not (math.isfinite(v) and lo <= v <= hi):
                raise LimitError(
                    f"{name} speed {math.degrees(v):.2f}°/s is outside the unit's bounds "
                    f"[{math.degrees(lo):.2f}, {math.degrees(hi):.2f}]°/s")
        self._guard(self._set_speed, pan_speed, tilt_speed)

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
        t = self._timeout(timeout)
        sample = self._guard(self._read, t, wait=t)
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
        t = self._timeout(timeout)
        return self._guard(self._read_block, n, t, wait=t)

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
        return self._guard(self._playrec, sig, limit)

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
        t = self._timeout(timeout)
        frame = self._guard(self._grab, t, wait=t)
        self.stats.samples += 1
        return frame

    @abstractmethod
    def _grab(self, timeout: float) -> StereoFrame: ...
