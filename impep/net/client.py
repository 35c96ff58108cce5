"""Devices served by another machine over Zenoh: ``zenoh://HOST[:PORT]/KIND``.

The head of Ferreira et al. 2011 (sec. 4.2, Fig. 8) ran on two PCs; here the machine the devices
are plugged into runs ``impep-run --serve`` (:mod:`impep.net.host`) and every other machine opens
them as one more backend behind the usual interfaces::

    open_pantilt("zenoh://127.0.0.1:7447/ptu")       # a PanTilt
    open_imu("zenoh://lab-head:7447/imu")             # an InertialSensor
    open_audio("zenoh://lab-head/audio")              # an AudioDevice (port 7447 by default)
    open_stereo("zenoh://lab-head/stereo?ca=ca.pem&cert=me.pem&key=me.key")   # TLS

Query parameters: ``prefix`` (key prefix the host serves under, default ``impep``), ``ca``,
``cert``, ``key`` (PEM files: TLS with mutual authentication, the endpoint becomes
``tls/HOST:PORT``), ``config`` (a Zenoh JSON5 configuration file, applied first; see
``docs/network.md``), ``host_timeout`` (seconds without the host's heartbeat before the
device is declared gone, default 1; the host beats at 4 Hz).

Each device opens its own Zenoh session in peer mode with an explicit endpoint and no
multicast scouting. Streams arrive on a subscriber and wait in a bounded queue (the oldest
dropped first, counted in ``stats.dropped``); commands are Zenoh queries answered by the host.
The remote PTU sends a heartbeat (4 per host watchdog timeout) so that the host halts the
head when this side dies or the network goes. The times in samples are the capturing
machine's; ``clock`` is this machine's wall clock.

Errors: no host answering → :class:`DeviceNotFound`; the host's heartbeat stopping, or the
host saying its device is away (its driver reconnecting) → :class:`DeviceLost`, and the
recovery policy of :mod:`impep.drivers.interfaces` opens the link again (same client id, so
the host still knows this PTU client) and asks the host for the device's info again
(``_reopen``) until the host and its device are back; the host reporting the device failed
for good → :class:`DeviceNotFound`; a command not answered in time → :class:`DeviceTimeout`;
limits refused by the host → :class:`LimitError`; a PTU controlled by another client →
:class:`DeviceRefused`; a blocking move cut short by a halt that did not come from this
client (the host's watchdog, another client) or ending short of its target →
:class:`MoveInterrupted`, never a silent return.
"""

from __future__ import annotations

import collections
import itertools
import logging
import math
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable
from urllib.parse import parse_qs, urlparse

import numpy as np

from impep.net import wire
from impep.drivers.errors import (DeviceError, DeviceLost, DeviceNotFound, DeviceRefused,
                                  DeviceSilent, DeviceTimeout, EndOfRecording, LimitError,
                                  MoveInterrupted, NotSupported, ProtocolError)
from impep.drivers.interfaces import (AudioDevice, InertialSensor, PanTilt, Recovery,
                                      StereoCamera)
from impep.drivers.samples import AudioBlock, ImuSample, StereoFrame

from .keys import DEFAULT_PORT, DEFAULT_PREFIX, alive_key, keys
from .session import open_session, zenoh_config

log = logging.getLogger("impep.net.client")

# --------------------------------------------------------------------------------------------
# URL


@dataclass(frozen=True)
class RemoteAddress:
    """What ``zenoh://HOST[:PORT]/KIND?…`` names."""

    host: str
    port: int
    kind: str
    prefix: str = DEFAULT_PREFIX
    config_file: str | None = None
    tls: dict[str, Any] = field(default_factory=dict)
    host_timeout: float = 1.0

    @property
    def endpoint(self) -> str:
        proto = "tls" if self.tls else "tcp"
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{proto}/{host}:{self.port}"


def parse_url(url: str, kind: str) -> RemoteAddress:
    """Parse a device URL; :class:`ValueError` saying what to fix."""
    u = urlparse(url)
    if u.scheme != "zenoh":
        raise ValueError(f"{url!r} is not a zenoh:// URL")
    path = u.path.strip("/")
    if path != kind:
        raise ValueError(f"{url!r} names device {path or '(none)'!r}; a {kind} URL is "
                         f"zenoh://HOST[:PORT]/{kind}")
    try:
        port = u.port or DEFAULT_PORT
    except ValueError:
        raise ValueError(f"{url!r}: the port must be a number 1..65535") from None
    q = {k: v[-1] for k, v in parse_qs(u.query).items()}
    allowed = {"prefix", "ca", "cert", "key", "config", "host_timeout"}
    unknown = set(q) - allowed
    if unknown:
        raise ValueError(f"{url!r}: unknown parameter(s) {sorted(unknown)}; allowed: "
                         f"{sorted(allowed)}")
    tls: dict[str, Any] = {}
    if "ca" in q:
        tls["root_ca_certificate"] = q["ca"]
    if "cert" in q or "key" in q:
        if not ("cert" in q and "key" in q):
            raise ValueError(f"{url!r}: give both cert= and key= (the client's certificate "
                             f"and private key, PEM)")
        tls.update(connect_certificate=q["cert"], connect_private_key=q["key"],
                   enable_mtls=True)
    if tls and "root_ca_certificate" not in tls:
        raise ValueError(f"{url!r}: TLS needs ca= (the lab's CA certificate, PEM)")
    for k in ("root_ca_certificate", "connect_certificate", "connect_private_key"):
        if k in tls and not os.path.isfile(tls[k]):
            raise ValueError(f"{url!r}: {tls[k]} does not exist")
    try:
        host_timeout = float(q.get("host_timeout", 1.0))
    except ValueError:
        host_timeout = -1.0
    if not (host_timeout > 0 and math.isfinite(host_timeout)):
        raise ValueError(f"{url!r}: host_timeout must be a number of seconds > 0")
    return RemoteAddress(u.hostname or "127.0.0.1", port, kind, q.get("prefix", DEFAULT_PREFIX),
                         q.get("config"), tls, host_timeout)


# --------------------------------------------------------------------------------------------
# The link: one Zenoh session to one served device


class RemoteError(Exception):
    """Raised inside the link; converted to the device's own errors by the caller.
    ``lost``: the host or its device is away for now (it may come back)."""

    def __init__(self, message: str, lost: bool = True) -> None:
        self.lost = lost
        super().__init__(message)


class Link:
    """A Zenoh session to the host serving one device: commands, a stream, the host's
    heartbeat."""

    def __init__(self, addr: RemoteAddress, timeout: float, client: str | None = None) -> None:
        self.addr = addr
        self.port = f"zenoh://{addr.host}:{addr.port}/{addr.kind}"
        self.keys = keys(addr.prefix, addr.kind)
        self.client = client or uuid.uuid4().hex[:12]
        self._seq = itertools.count()
        self._alive_t = -math.inf          # local monotonic time of the host's last heartbeat
        self._alive: dict[str, Any] = {}
        self._lock = threading.Lock()
        conf = zenoh_config(connect=[addr.endpoint], config_file=addr.config_file, tls=addr.tls)
        self.session = open_session(conf, addr.kind)
        self._subs: list[Any] = []
        try:
            self._subs.append(self.session.declare_subscriber(alive_key(addr.prefix),
                                                              self._on_alive))
        except BaseException:
            self.session.close()
            raise

    def _on_alive(self, sample) -> None:
        try:
            m = wire.expect(wire.decode(sample.payload.to_bytes()), "alive")
        except wire.WireError as exc:
            log.warning("%s: bad heartbeat from the host: %s", self.port, exc)
            return
        with self._lock:
            self._alive_t = time.monotonic()
            self._alive = m.fields

    def host_state(self) -> tuple[float, dict[str, Any]]:
        """(seconds since the host's last heartbeat, its fields)."""
        with self._lock:
            return time.monotonic() - self._alive_t, dict(self._alive)

    def check_host(self) -> None:
        """Raise :class:`RemoteError` when the host stopped beating or reports the device
        failed."""
        age, fields = self.host_state()
        if math.isinf(age):
            return   # not heard yet (just connected)
        if age > self.addr.host_timeout and not self._ping():
            raise RemoteError(f"the device host at {self.addr.endpoint} fell silent (no "
                              f"heartbeat for {age:.1f} s): it stopped, or the network is down")
        failed = (fields.get("failed") or {}).get(self.addr.kind)
        if failed:
            raise RemoteError(f"failed on the device host: {failed}", lost=False)
        lost = (fields.get("lost") or {}).get(self.addr.kind)
        if lost:
            raise RemoteError(f"away on the device host (its driver is reconnecting): {lost}")

    def _ping(self, timeout: float = 0.3) -> bool:
        """Ask the host directly before declaring it gone: a heartbeat may be late only
        because this process was busy (its callbacks wait for the interpreter)."""
        payload = wire.encode(wire.Message("cmd", {"op": "info", "client": self.client}))
        try:
            replies = list(self.session.get(self.keys["cmd"], payload=payload,
                                            timeout=timeout))
        except Exception:
            return False
        if any(r.ok is not None for r in replies):
            with self._lock:
                self._alive_t = time.monotonic()
            return True
        return False

    def request(self, op: str, timeout: float, arrays: dict[str, np.ndarray] | None = None,
                **args: Any) -> wire.Message:
        """Send a command and return the host's reply (``ok`` true). ``TimeoutError`` if no
        reply within ``timeout``; :class:`RemoteError` if the host is gone."""
        self.check_host()
        msg = wire.Message("cmd", {"op": op, "client": self.client, "seq": next(self._seq),
                                   **args}, arrays or {})
        payload = wire.encode(msg)
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            replies = list(self.session.get(self.keys["cmd"], payload=payload,
                                            timeout=max(left, 0.01)))
            for r in replies:
                if r.ok is None:
                    raise RemoteError(f"the host answered with an error: "
                                      f"{r.err.payload.to_bytes()!r}")
                return wire.expect(wire.decode(r.ok.payload.to_bytes()), "reply")
            # nothing answered: no queryable there (yet), or the answer came too late
            if time.monotonic() >= end:
                raise TimeoutError(f"no answer to {op!r} within {timeout:g} s")
            self.check_host()
            time.sleep(0.02)

    def subscribe(self, key: str, callback: Callable[[bytes], None]) -> None:
        self._subs.append(self.session.declare_subscriber(
            key, lambda sample: callback(sample.payload.to_bytes())))

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:
                pass
        self._subs.clear()
        try:
            self.session.close()
        except Exception:
            pass


class StreamQueue:
    """Decoded stream items in arrival order, at most ``maxlen`` (the oldest dropped)."""

    def __init__(self, decode: Callable[[wire.Message], Any], maxlen: int) -> None:
        self._decode = decode
        self._items: collections.deque = collections.deque()
        self.maxlen = int(maxlen)
        self.dropped = 0
        self.bad = 0
        self._cond = threading.Condition()

    def push(self, payload: bytes) -> None:
        try:
            item = self._decode(wire.decode(payload))
        except wire.WireError as exc:
            self.bad += 1
            log.warning("bad stream message: %s", exc)
            return
        with self._cond:
            if len(self._items) >= self.maxlen:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify_all()

    def pop(self, timeout: float, check: Callable[[], None]) -> Any:
        """The oldest item; ``TimeoutError`` after ``timeout`` s; ``check()`` runs every
        0.1 s so a dead host is noticed before the timeout."""
        end = time.monotonic() + timeout
        with self._cond:
            while not self._items:
                left = end - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(min(left, 0.1))
                if not self._items:
                    self._cond.release()
                    try:
                        check()
                    finally:
                        self._cond.acquire()
            if self._items:
                return self._items.popleft()
        check()
        raise TimeoutError


# --------------------------------------------------------------------------------------------
# The four remote devices


_ERRORS: dict[str, type[DeviceError]] = {"DeviceTimeout": DeviceTimeout,
                                         "DeviceNotFound": DeviceNotFound,
                                         "DeviceLost": DeviceLost,
                                         "DeviceSilent": DeviceSilent,
                                         "DeviceGone": DeviceNotFound,   # final on the host
                                         "DeviceRefused": DeviceRefused,
                                         "MoveInterrupted": MoveInterrupted,
                                         "EndOfRecording": EndOfRecording,
                                         "ProtocolError": ProtocolError}


class _Remote:
    """What the four remote devices share: the link, commands, and turning the host's
    answers into this side's errors."""

    kind: str
    port: str
    timeout: float

    def _connect(self, url: str, opts: dict[str, Any]) -> None:
        try:
            addr = parse_url(url, self.kind)
        except ValueError as exc:
            raise ValueError(str(exc)) from None
        self.set_recovery(Recovery.from_options(opts.pop("max_outage", None),  # type: ignore
                                                opts.pop("max_retry", None)))
        self.address = addr
        self._opts = dict(opts)
        self._link = Link(addr, self.timeout)
        try:
            self._info = self._call("info", timeout=max(self.timeout, 0.5), connecting=True)
        except BaseException:
            self._link.close()
            raise
        self._check_options(opts)

    def _subscribe(self) -> None:
        """The device's stream into its queue (a streaming device; none for the PTU)."""
        queue = getattr(self, "_queue", None)
        if queue is not None:
            self._link.subscribe(self._link.keys["stream"], queue.push)

    def _reopen(self) -> None:
        """A new link to the host (the same client id), the stream subscribed again and the
        device's info asked again."""
        old = self._link
        link = Link(self.address, self.timeout, client=old.client)
        self._link = link
        try:
            old.close()
            self._subscribe()
            # short: an attempt holds its caller (a reader, the loop) while the host is away
            info = self._call("info", timeout=min(self.timeout, 0.5), connecting=True)
            link.check_host()
        except RemoteError as exc:
            raise self.error(DeviceNotFound, str(exc)) from None
        self._info = info
        self._check_options(dict(self._opts))

    def _check_options(self, opts: dict[str, Any]) -> None:
        """The rig's driver options (baud rates, …) belong to the host's rig file; options
        that change what this side receives are compared with what the host serves."""

    def _call(self, op: str, timeout: float | None = None, *, connecting: bool = False,
              arrays: dict[str, np.ndarray] | None = None, **args: Any) -> Any:
        t = self.timeout if timeout is None else timeout
        try:
            reply = self._link.request(op, t, arrays, **args)
        except RemoteError as exc:
            raise self._remote_error(exc) from None
        except TimeoutError:
            if connecting:
                raise self.error(DeviceNotFound, f"no device host serving {self.kind} at "
                                 f"{self.address.endpoint} (prefix "
                                 f"{self.address.prefix!r}) answered within {t:g} s",
                                 f"start impep-run --serve {self.kind} on that machine, check "
                                 f"the address, the port and the TLS certificates") from None
            raise self.error(DeviceTimeout, f"the host did not answer {op!r} within {t:g} s",
                             "the host or the network is overloaded or gone") from None
        except wire.WireError as exc:
            raise self.error(ProtocolError, f"bad reply to {op!r}: {exc}") from None
        f = reply.fields
        if f.get("ok"):
            if reply.arrays:
                return f.get("result"), reply.arrays
            return f.get("result")
        err, text = f.get("error", "DeviceError"), f.get("message", "")
        if err == "LimitError":
            raise LimitError(f"refused by the device host: {text}")
        if err == "ValueError":
            raise ValueError(f"refused by the device host: {text}")
        cls = _ERRORS.get(err, DeviceError)
        if issubclass(cls, DeviceLost):
            raise self.error(DeviceLost, f"on the device host: {text}", cause=text)
        raise self.error(cls, f"on the device host: {text}")

    def _remote_error(self, exc: RemoteError) -> DeviceError:
        if exc.lost:
            return self.error(DeviceLost, str(exc), "is impep-run --serve still running there?",
                              cause=str(exc))
        return self.error(DeviceNotFound, str(exc), "is impep-run --serve still running there?")

    def _stream_read(self, queue: StreamQueue, timeout: float) -> Any:
        def check() -> None:
            try:
                self._link.check_host()
            except RemoteError as exc:
                raise self._remote_error(exc) from None
        try:
            item = queue.pop(timeout, check)
        except TimeoutError:
            raise self.error(DeviceTimeout, f"nothing from the host within {timeout:g} s",
                             "the host's device or the network is slow") from None
        self.stats.dropped = queue.dropped  # type: ignore[attr-defined]
        return item

    def info(self) -> dict[str, Any]:
        out = {"port": self.port, "served": self.address.endpoint}
        out.update({f"host {k}": v for k, v in self._info.get("info", {}).items()
                    if k != "port"})
        return out

    def _close(self) -> None:
        self._link.close()


class RemotePanTilt(_Remote, PanTilt):
    """A :class:`PanTilt` served by a device host. Limits and speed bounds are the unit's
    (queried by the host at open); the host checks them again on every command."""

    def __init__(self, url: str, *, timeout: float = 2.0, clock=None,
                 heartbeat: float | None = None, **opts: Any) -> None:
        PanTilt.__init__(self, port=url, clock=clock, timeout=timeout)
        self.clamp = bool(opts.pop("clamp", True))
        self._connect(url, opts)
        self._limits = tuple(tuple(map(float, ax)) for ax in self._info["limits"])
        self._speed_limits = tuple(tuple(map(float, ax)) for ax in self._info["speed_limits"])
        host_timeout = float(self._info.get("heartbeat_timeout", 1.0))
        self.heartbeat_period = float(heartbeat) if heartbeat else host_timeout / 4
        self._hb_stop = threading.Event()
        self._hb = threading.Thread(target=self._beat, name="ptu-heartbeat", daemon=True)
        self._hb.start()

    def _beat(self) -> None:
        while not self._hb_stop.is_set():
            link = self._link
            try:
                link.put(link.keys["heartbeat"], wire.encode(wire.Message(
                    "heartbeat", {"client": link.client, "t": time.monotonic()})))
            except Exception as exc:  # a link being replaced: beat on the next one
                log.debug("heartbeat not sent: %s", exc)
            self._hb_stop.wait(self.heartbeat_period)

    @property
    def limits(self):
        return self._limits

    @property
    def speed_limits(self):
        return self._speed_limits

    def _move_to(self, pan: float, tilt: float) -> tuple[float, float]:
        sent = self._call("move_to", pan=pan, tilt=tilt)
        target = (float(sent[0]), float(sent[1]))
        self._last_move = (target, int(sent[2]) if len(sent) > 2 else 0)
        return target

    def _tolerance(self) -> float:
        """How far from its target (rad) a finished move may stop: a few of the unit's
        steps (what the host reports), else 0.2°."""
        res = self._info.get("info", {}).get("resolution_arcsec")
        if res:
            return 3.0 * math.radians(max(float(r) for r in res) / 3600.0)
        return math.radians(0.2)

    def _wait(self, timeout: float | None) -> None:
        limit = 30.0 if timeout is None else timeout
        end = time.monotonic() + limit
        target, epoch = getattr(self, "_last_move", (None, 0))
        while True:
            st = self._call("move_status", since=epoch)
            if st["interrupted"]:
                pan, tilt = st["position"]
                raise self.error(MoveInterrupted, f"the move was cut short at pan "
                                 f"{math.degrees(pan):.2f}°, tilt {math.degrees(tilt):.2f}°: "
                                 f"{'; '.join(st['interrupted'])}",
                                 "the head is not where it was sent: command it again")
            if not st["moving"]:
                break
            if time.monotonic() > end:
                raise self.error(DeviceTimeout, f"move not done within {limit:g} s")
            time.sleep(0.02)
        if target is not None:
            pan, tilt = st["position"]
            off = max(abs(pan - target[0]), abs(tilt - target[1]))
            if off > self._tolerance():
                raise self.error(MoveInterrupted, f"the head stopped at pan "
                                 f"{math.degrees(pan):.2f}°, tilt {math.degrees(tilt):.2f}°, "
                                 f"{math.degrees(off):.2f}° short of the target (pan "
                                 f"{math.degrees(target[0]):.2f}°, tilt "
                                 f"{math.degrees(target[1]):.2f}°)",
                                 "something else stopped it: command it again")

    def _position(self) -> tuple[float, float]:
        p = self._call("position")
        return float(p[0]), float(p[1])

    def _is_moving(self) -> bool:
        return bool(self._call("is_moving"))

    def _halt(self) -> None:
        self._call("halt")

    def _set_speed(self, pan_speed: float, tilt_speed: float) -> None:
        self._call("set_speed", pan_speed=pan_speed, tilt_speed=tilt_speed)

    def _close(self) -> None:
        self._hb_stop.set()
        self._hb.join(timeout=1.0)
        try:   # a clean goodbye: the host's watchdog stands down for this client
            self._call("release", timeout=min(self.timeout, 0.5))
        except (DeviceError, ValueError):
            pass
        super()._close()


class RemoteImu(_Remote, InertialSensor):
    """An :class:`InertialSensor` served by a device host. Samples keep the host's times."""

    def __init__(self, url: str, *, timeout: float = 1.0, clock=None, rate_hz: float | None
                 = None, queue: int = 4096, **opts: Any) -> None:
        InertialSensor.__init__(self, port=url, clock=clock, timeout=timeout)
        self._connect(url, dict(opts, rate_hz=rate_hz))
        self._queue = StreamQueue(wire.to_imu, queue)
        self._subscribe()

    def _check_options(self, opts):
        want, have = opts.get("rate_hz"), float(self._info["rate_hz"])
        if want is not None and abs(float(want) - have) > 1e-6:
            log.warning("%s: the host serves the IMU at %g Hz, not %g Hz (set imu.rate_hz in "
                        "the host's rig file)", self.port, have, float(want))

    def _rate_hz(self) -> float:
        return float(self._info["rate_hz"])

    def _read(self, timeout: float) -> ImuSample:
        return self._stream_read(self._queue, timeout)


class RemoteAudio(_Remote, AudioDevice):
    """An :class:`AudioDevice` served by a device host: blocks re-cut to any ``n_frames``,
    the capture time of the first frame kept; ``playrec`` runs on the host."""

    def __init__(self, url: str, *, timeout: float = 2.0, clock=None,
                 samplerate: float | None = None, queue: int = 256, **opts: Any) -> None:
        AudioDevice.__init__(self, port=url, clock=clock, timeout=timeout)
        self._connect(url, dict(opts, samplerate=samplerate))
        self._queue = StreamQueue(wire.to_audio, queue)
        self._pending: np.ndarray = np.zeros((0, 2), np.float32)
        self._pending_t = 0.0
        self._subscribe()

    def _check_options(self, opts):
        want, have = opts.get("samplerate"), float(self._info["samplerate"])
        if want is not None and abs(float(want) - have) > 1e-6:
            self._link.close()
            raise self.error(DeviceRefused, f"the host captures at {have:g} Hz, the rig asks "
                             f"{float(want):g} Hz", "make audio.samplerate the same on both "
                             "machines")

    def _samplerate(self) -> float:
        return float(self._info["samplerate"])

    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock:
        sr = self._samplerate()
        end = time.monotonic() + timeout
        while len(self._pending) < n_frames:
            block = self._stream_read(self._queue, max(end - time.monotonic(), 0.0))
            expected = self._pending_t + len(self._pending) / sr
            if len(self._pending) and abs(block.t - expected) > 0.5 / sr:
                # the host lost blocks (or this side dropped them): start again at this one
                self.stats.gaps += 1
                self._pending = self._pending[:0]
            if not len(self._pending):
                self._pending_t = block.t
            self._pending = np.concatenate([self._pending, block.data])
        out = self._pending[:n_frames]
        t = self._pending_t
        self._pending = self._pending[n_frames:]
        self._pending_t = t + n_frames / sr
        self.stats.samples += n_frames
        return AudioBlock(t, out, sr)

    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray:
        _, arrays = self._call("playrec", timeout=timeout + self.timeout, arrays={
            "signal": signal}, timeout_s=timeout)
        return arrays["data"]


class RemoteStereo(_Remote, StereoCamera):
    """A :class:`StereoCamera` served by a device host. Frames keep the host's capture times
    and indices; ``fps`` is the host's."""

    def __init__(self, url: str, *, timeout: float = 2.0, clock=None, fps: float | None = None,
                 queue: int = 4, **opts: Any) -> None:
        StereoCamera.__init__(self, port=url, clock=clock, timeout=timeout)
        self._connect(url, dict(opts, fps=fps))
        self.fps = float(self._info["fps"])
        self._queue = StreamQueue(wire.to_frame, queue)
        self._subscribe()

    def _check_options(self, opts):
        want, have = opts.get("fps"), float(self._info["fps"])
        if want is not None and abs(float(want) - have) > 1e-6:
            log.warning("%s: the host's cameras run at %g frames/s, not %g", self.port, have,
                        float(want))

    def _grab(self, timeout: float) -> StereoFrame:
        return self._stream_read(self._queue, timeout)

    def true_rig(self, **kw):
        """The simulated cameras' rig when the host serves the fake pair (its fields travel
        in the device's info); :class:`NotSupported` for real cameras. Keywords override
        pipeline settings, as in :meth:`impep.vision.StereoRig.load`."""
        fields_ = self._info.get("true_rig")
        if not fields_:
            raise self.error(NotSupported, "the host serves real cameras: no true rig",
                             "use the stereo calibration (cameras.calibration)")
        from impep.vision import StereoRig
        values = {k: np.asarray(v, float) if isinstance(v, list) else v
                  for k, v in fields_.items()}
        values.update(kw)
        values["source"] = f"true rig served by {self.address.endpoint}"
        return StereoRig(**values)


def open_remote_pantilt(url: str, **opts: Any) -> RemotePanTilt:
    return RemotePanTilt(url, **_drop_serial(opts))


def open_remote_imu(url: str, **opts: Any) -> RemoteImu:
    return RemoteImu(url, **_drop_serial(opts))


def open_remote_audio(url: str, **opts: Any) -> RemoteAudio:
    return RemoteAudio(url, **_drop_serial(opts))


def open_remote_stereo(url: str, **opts: Any) -> RemoteStereo:
    return RemoteStereo(url, **_drop_serial(opts))


#: driver options of the local backends that mean nothing on this side (the host's rig file
#: sets them for the real driver)
_HOST_SIDE = ("baudrate", "stopbits", "pan_sign", "tilt_sign", "speed", "pair_tolerance", "block",
              "width", "height",
              "channels_in", "world", "config", "mode", "transport")


def _drop_serial(opts: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in opts.items() if k not in _HOST_SIDE}
