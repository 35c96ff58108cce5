"""The device host: serve opened devices over Zenoh (``impep-run --serve``).

The machine the devices are plugged into opens them with their usual drivers and serves
them; other machines open ``zenoh://HOST/KIND`` (:mod:`impep.net.client`). This
is the two-PC split of Ferreira et al. 2011 (sec. 4.2, Fig. 8: one PC for sensing and the BVM, one
for the head's motors, over Carmen IPC), on Zenoh instead of Carmen.

Keys under ``PREFIX`` (default ``impep``): :mod:`impep.net.keys`; wire format:
:mod:`impep.net.wire`.

Safety (the host's own, whatever a client sends):

* **watchdog**: once a client has moved the PTU or set its speed, its silence (no heartbeat,
  no command) for longer than ``heartbeat_timeout`` halts both axes (counted in
  ``watchdog_halts`` of the PTU state); each such client is watched on its own, another
  one still beating does not cover for it; a client that closes cleanly says ``release``.
* **limits**: moves are passed to the driver with ``clamp=False`` and speeds through
  :meth:`PanTilt.set_speed`, so a target or speed outside the unit's limits is refused with
  :class:`LimitError` and never sent to the unit.
* **loopback only by default**: a listen endpoint on another address needs TLS (a ``tls/``
  endpoint with certificates) or an explicit ``insecure=True``.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import logging
import math
import queue
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from impep.net import wire
from impep.drivers.errors import DeviceError, DeviceTimeout, LimitError, NotSupported
from impep.drivers.interfaces import AudioDevice, InertialSensor, PanTilt, StereoCamera
from impep.net.client import (DEFAULT_PORT, DEFAULT_PREFIX, alive_key, keys,
                                        open_session, zenoh_config)

log = logging.getLogger("impep.net.host")

DEFAULT_LISTEN = f"tcp/127.0.0.1:{DEFAULT_PORT}"


class ServeError(ValueError):
    """A host that cannot be started as asked (the message says what to fix)."""


@dataclass
class HostConfig:
    """How the host serves.

    listen: Zenoh endpoints (``tcp/127.0.0.1:7447``, ``tls/0.0.0.0:7447`` …);
    heartbeat_timeout: seconds of silence from the controlling side before the PTU halts;
    tls: keys of Zenoh's ``transport/link/tls`` (``root_ca_certificate``,
    ``listen_certificate``, ``listen_private_key``, ``enable_mtls``);
    config_file: a Zenoh JSON5 file applied first; insecure: allow a plain ``tcp/`` endpoint
    off loopback; alive_period: seconds between the host's own heartbeats;
    state_period: seconds between PTU state publications (also the watchdog's tick).
    """

    listen: list[str] = field(default_factory=lambda: [DEFAULT_LISTEN])
    prefix: str = DEFAULT_PREFIX
    heartbeat_timeout: float = 1.0
    tls: dict[str, Any] = field(default_factory=dict)
    config_file: str | None = None
    insecure: bool = False
    alive_period: float = 0.25
    state_period: float = 0.05

    def validate(self) -> None:
        if not (self.heartbeat_timeout > 0 and math.isfinite(self.heartbeat_timeout)):
            raise ServeError(f"heartbeat timeout must be a number of seconds > 0, got "
                             f"{self.heartbeat_timeout!r}")
        if not self.listen:
            raise ServeError("give at least one listen endpoint (tcp/127.0.0.1:7447)")
        for ep in self.listen:
            proto, _, rest = ep.partition("/")
            if proto not in ("tcp", "tls", "udp", "quic") or not rest:
                raise ServeError(f"listen endpoint {ep!r}: write PROTO/ADDRESS:PORT, e.g. "
                                 f"tcp/127.0.0.1:7447 or tls/0.0.0.0:7447")
            host = rest.rsplit(":", 1)[0].strip("[]")
            if proto == "tls":
                if not (self.config_file or ("listen_certificate" in self.tls
                                             and "listen_private_key" in self.tls)):
                    raise ServeError(f"listen endpoint {ep!r} is TLS: give the host's "
                                     f"certificate and key (--tls-cert, --tls-key)")
            elif not _loopback(host) and not self.insecure:
                raise ServeError(f"listen endpoint {ep!r} is off loopback without TLS: anyone "
                                 f"on that network could move the head. Use a tls/ endpoint "
                                 f"with certificates (docs/network.md), or --insecure on a "
                                 f"closed lab network")


def _loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


# --------------------------------------------------------------------------------------------


def _reply_ok(result: Any = None, arrays: dict[str, np.ndarray] | None = None) -> bytes:
    return wire.encode(wire.Message("reply", {"ok": True, "result": result}, arrays or {}))


def _reply_err(exc: BaseException) -> bytes:
    name = ("LimitError" if isinstance(exc, LimitError) else
            "ValueError" if isinstance(exc, (ValueError, TypeError, KeyError)) else
            type(exc).__name__)
    return wire.encode(wire.Message("reply", {"ok": False, "error": name, "message": str(exc)}))


def _jsonable(v: Any) -> Any:
    """``v`` with numbers, strings, lists and dicts kept and anything else as its text."""
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    return str(v)


class _Served:
    """One served device: its command queue and worker, its stream pump."""

    def __init__(self, host: "DeviceHost", kind: str, device: Any) -> None:
        self.host = host
        self.kind = kind
        self.device = device
        self.keys = keys(host.config.prefix, kind)
        self.lock = threading.Lock()      # one user of the driver at a time
        self.commands: queue.Queue = queue.Queue()
        self.failed: str | None = None
        self.threads: list[threading.Thread] = []
        self.info = self._info()

    def _info(self) -> dict[str, Any]:
        dev = self.device
        try:
            base = _jsonable(dev.info())
        except DeviceError as exc:
            base = {"error": str(exc)}
        info: dict[str, Any] = {"info": base}
        if isinstance(dev, PanTilt):
            info.update(limits=[list(a) for a in dev.limits],
                        speed_limits=[list(a) for a in dev.speed_limits],
                        heartbeat_timeout=self.host.config.heartbeat_timeout)
        elif isinstance(dev, InertialSensor):
            info.update(rate_hz=float(dev.rate_hz))
        elif isinstance(dev, AudioDevice):
            info.update(samplerate=float(dev.samplerate))
        elif isinstance(dev, StereoCamera):
            info.update(fps=float(dev.fps or 0.0))
            try:
                info["true_rig"] = _rig_fields(dev.true_rig())
            except NotSupported as exc:   # real cameras have none
                log.debug("no true rig: %s", exc)
        return info

    def start(self) -> None:
        s = self.host.session
        self.queryable = s.declare_queryable(self.keys["cmd"], self.commands.put)
        self.publisher = s.declare_publisher(self.keys["stream"])
        self._spawn(self._work, "cmd")
        if not isinstance(self.device, PanTilt):
            self._spawn(self._pump, "stream")

    def _spawn(self, target: Callable[[], None], what: str) -> None:
        t = threading.Thread(target=target, name=f"serve-{self.kind}-{what}", daemon=True)
        t.start()
        self.threads.append(t)

    # -- commands
    def _work(self) -> None:
        while not self.host.stopping.is_set():
            try:
                q = self.commands.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                try:
                    msg = wire.expect(wire.decode(q.payload.to_bytes()
                                                  if q.payload is not None else b""), "cmd")
                    payload = self.handle(msg)
                except Exception as exc:
                    payload = _reply_err(exc)
                q.reply(q.key_expr, payload)
            except Exception as exc:   # the client went away meanwhile
                log.debug("%s: reply failed: %s", self.kind, exc)
            finally:
                q.drop()

    def handle(self, msg: wire.Message) -> bytes:
        op = msg.get("op")
        if op == "info":
            return _reply_ok(self.info)
        if isinstance(self.device, PanTilt):
            return self.host.watchdog.handle(self, msg)
        if op == "playrec" and isinstance(self.device, AudioDevice):
            signal = msg.arrays.get("signal")
            if signal is None:
                raise ValueError("playrec needs a signal array")
            with self.lock:
                data = self.device.playrec(signal, timeout=float(msg.get("timeout_s", 2.0)))
            return _reply_ok(None, {"data": np.asarray(data, np.float32)})
        raise ValueError(f"the {self.kind} host does not know the command {op!r}")

    # -- streams
    def _pump(self) -> None:
        dev = self.device
        block = int(self.host.audio_block)
        while not self.host.stopping.is_set():
            try:
                with self.lock:
                    if isinstance(dev, StereoCamera):
                        msg = wire.from_frame(dev.grab(0.5))
                    elif isinstance(dev, InertialSensor):
                        msg = wire.from_imu(dev.read(0.5))
                    else:
                        msg = wire.from_audio(dev.read_block(block, 0.5))
            except DeviceTimeout:
                continue
            except Exception as exc:   # the device failed (or its driver broke): say so
                if not self.host.stopping.is_set():
                    self.failed = (str(exc) if isinstance(exc, DeviceError) else
                                   f"{self.kind} driver broke: {type(exc).__name__}: {exc}")
                    self.host.say(f"{self.kind} failed: {exc}")
                return
            msg.fields["t_pub"] = time.monotonic()   # the host's wall clock at publication
            try:
                self.publisher.put(wire.encode(msg))
            except Exception as exc:
                if not self.host.stopping.is_set():
                    log.warning("%s: publish failed: %s", self.kind, exc)
                return

    def close(self) -> None:
        for t in self.threads:
            t.join(timeout=2.0)
        for ent in ("queryable", "publisher"):
            obj = getattr(self, ent, None)
            if obj is not None:
                try:
                    obj.undeclare()
                except Exception:
                    pass


def _rig_fields(rig) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(rig):
        if f.name.startswith("_") or f.name == "source":
            continue
        v = getattr(rig, f.name)
        if isinstance(v, np.ndarray):
            v = v.tolist()
        elif isinstance(v, np.generic):
            v = v.item()
        if v is None or isinstance(v, (bool, int, float, str, list)):
            out[f.name] = v
    return out


class Watchdog:
    """The PTU's commands and the motor-side safety: limits refused, a silent controller
    halts the head.

    A client becomes a *controller* when it moves the head or sets its speed; each
    controller is watched on its own (its heartbeats and commands carry its id), so one
    client still beating does not cover for another that died mid-move. A clean
    ``release`` (the client's close) takes it off the list.
    """

    def __init__(self, host: "DeviceHost", timeout: float) -> None:
        self.host = host
        self.timeout = float(timeout)
        self.controllers: dict[str, float] = {}   # client id -> host time of last contact
        self.halts = 0
        self._lock = threading.Lock()

    def contact(self, client: Any, command: bool) -> None:
        """A heartbeat (``command=False``) or a motion command from ``client``."""
        key = str(client)
        with self._lock:
            if command or key in self.controllers:
                self.controllers[key] = time.monotonic()

    def release(self, client: Any) -> None:
        with self._lock:
            self.controllers.pop(str(client), None)

    def on_heartbeat(self, sample) -> None:
        try:
            m = wire.expect(wire.decode(sample.payload.to_bytes()), "heartbeat")
        except wire.WireError as exc:
            log.warning("bad PTU heartbeat: %s", exc)
            return
        self.contact(m.get("client"), command=False)

    def handle(self, served: _Served, msg: wire.Message) -> bytes:
        ptu: PanTilt = served.device
        op = msg.get("op")
        with served.lock:
            client = msg.get("client")
            if op == "move_to":
                self.contact(client, command=True)
                # clamp=False: beyond the limits is refused here, whatever the client checked
                sent = ptu.move_to(float(msg.get("pan")), float(msg.get("tilt")), wait=False,
                                   clamp=False)
                return _reply_ok(list(sent))
            if op == "set_speed":
                self.contact(client, command=True)
                ptu.set_speed(float(msg.get("pan_speed")), float(msg.get("tilt_speed")))
                return _reply_ok()
            if op == "halt":
                ptu.halt()
                return _reply_ok()
            if op == "position":
                return _reply_ok(list(ptu.position()))
            if op == "is_moving":
                return _reply_ok(bool(ptu.is_moving()))
            if op == "release":
                self.release(client)
                return _reply_ok()
        raise ValueError(f"the PTU host does not know the command {op!r}")

    def tick(self, served: _Served) -> None:
        """Publish the PTU's state and halt it if the controller fell silent."""
        ptu: PanTilt = served.device
        now = time.monotonic()
        with self._lock:
            silent = {c: now - t for c, t in self.controllers.items() if now - t > self.timeout}
            for c in silent:
                del self.controllers[c]
        age = max(silent.values(), default=0.0)
        with served.lock:
            if silent:
                try:
                    ptu.halt()
                    self.halts += 1
                    self.host.say(f"controller silent for {age:.2f} s (timeout "
                                  f"{self.timeout:g} s): PTU halted")
                except DeviceError as exc:
                    self.host.say(f"controller silent, and halting the PTU FAILED: {exc}")
            state = ptu.state()
        served.publisher.put(wire.encode(wire.from_ptu_state(state, self.halts)))


class DeviceHost:
    """Serves ``devices`` ({kind: opened device}) until :meth:`close`.

    The devices stay the caller's: :meth:`close` stops serving, it does not close them.
    ``say`` receives the host's one-line notices (watchdog halts, failing devices).
    """

    def __init__(self, devices: dict[str, Any], config: HostConfig | None = None, *,
                 audio_block: int = 2048, say: Callable[[str], None] | None = None) -> None:
        self.config = config or HostConfig()
        self.config.validate()
        unknown = set(devices) - {"ptu", "imu", "audio", "stereo"}
        if unknown:
            raise ServeError(f"cannot serve {sorted(unknown)}: the kinds are ptu, imu, audio, "
                             f"stereo")
        if not devices:
            raise ServeError("nothing to serve: give at least one device")
        self.devices = devices
        self.audio_block = audio_block
        self._say = say or (lambda line: print(f"impep-serve: {line}", file=sys.stderr,
                                               flush=True))
        self.stopping = threading.Event()
        self.watchdog = Watchdog(self, self.config.heartbeat_timeout)
        self.session = None
        self.served: dict[str, _Served] = {}
        self._threads: list[threading.Thread] = []
        self._subs: list[Any] = []

    def say(self, line: str) -> None:
        log.warning(line)
        self._say(line)

    def start(self) -> "DeviceHost":
        c = self.config
        conf = zenoh_config(listen=c.listen, config_file=c.config_file, tls=c.tls)
        self.session = open_session(conf, "device host")
        try:
            for kind, dev in self.devices.items():
                self.served[kind] = _Served(self, kind, dev)
            for kind, s in self.served.items():
                s.start()
            if "ptu" in self.served:
                self._subs.append(self.session.declare_subscriber(
                    keys(c.prefix, "ptu")["heartbeat"], self.watchdog.on_heartbeat))
            self._alive_pub = self.session.declare_publisher(alive_key(c.prefix))
            t = threading.Thread(target=self._beat, name="serve-alive", daemon=True)
            t.start()
            self._threads.append(t)
        except BaseException:
            self.close()
            raise
        return self

    def _beat(self) -> None:
        seq = 0
        next_alive = 0.0
        ptu = self.served.get("ptu")
        period = min(self.config.alive_period, self.config.state_period)
        while not self.stopping.is_set():
            now = time.monotonic()
            try:
                if ptu is not None:
                    self.watchdog.tick(ptu)
                if now >= next_alive:
                    next_alive = now + self.config.alive_period
                    self._alive_pub.put(wire.encode(wire.Message("alive", {
                        "t": now, "seq": seq, "devices": sorted(self.served),
                        "failed": {k: s.failed for k, s in self.served.items() if s.failed},
                        "heartbeat_timeout": self.config.heartbeat_timeout})))
                    seq += 1
            except DeviceError as exc:
                if ptu is not None and not ptu.failed:
                    ptu.failed = str(exc)
                    self.say(f"ptu failed: {exc}")
            except Exception as exc:
                if not self.stopping.is_set():
                    log.warning("heartbeat: %s", exc)
            self.stopping.wait(period)

    def failed(self) -> dict[str, str]:
        return {k: s.failed for k, s in self.served.items() if s.failed}

    def close(self) -> None:
        """Stop serving (the PTU halted first). Safe to call twice."""
        if self.stopping.is_set() and self.session is None:
            return
        self.stopping.set()
        ptu = self.devices.get("ptu")
        if ptu is not None and not ptu.closed:
            try:
                ptu.halt()
            except DeviceError as exc:
                log.warning("could not halt the PTU: %s", exc)
        for t in self._threads:
            t.join(timeout=2.0)
        for s in self.served.values():
            s.close()
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                pass
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
            self.session = None

    def __enter__(self) -> "DeviceHost":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
