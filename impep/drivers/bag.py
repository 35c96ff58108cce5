"""``bag://DIR``: the devices of a recording made by ``impep-run --bag DIR``, replayed.

Each kind opens from the same directory: the stereo pair (``/impep/left|right/image_raw``,
paired by capture time), the IMU (``/impep/imu``), the audio (``/impep/audio``, served in
blocks of any size) and the PTU (``/impep/ptu``). Every item is delivered at its recorded
capture time (the bag's log time) on a :class:`ReplayClock`: at the recording's pace
(``rate=1``), scaled, or as fast as possible (``rate=inf``). As fast as possible the loop is
the clock's controller and every replayed stream a follower: :meth:`ReplayClock.advance_to`
returns only once each stream has delivered everything up to the new time and come back for
more, so the loop sees exactly the items recorded up to each step, whatever the machine's
load: a replay is reproducible.

The replayed PTU **follows the recording's gaze**: it reports the recorded pose (exact at
each recorded measurement, linear between them) and accepts commands without moving, counting
those that differ from the recorded ones (``info()['diverged_commands']``): a replay with
other map settings sees the head go where the recording went.

A bag directory that is missing, is not a rosbag2 MCAP bag, holds none of the topics a
device needs, or whose time stamps go backwards raises :class:`BagError` (one line: which
file, which topic, what to do). A file cut short (the recording killed) is read up to its
last complete chunk, with a note in ``BagRecording.notes``.
"""

from __future__ import annotations

import json
import logging
import math
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from impep.clock import Clock

from .errors import DeviceNotFound, DeviceTimeout, EndOfRecording, NotSupported
from .interfaces import AudioDevice, InertialSensor, PanTilt, StereoCamera
from .samples import AudioBlock, ImuSample, StereoFrame

log = logging.getLogger("impep.drivers.bag")

#: what each device kind reads, and the type it must have
NEEDS = {"stereo": {"/impep/left/image_raw": "sensor_msgs/msg/Image",
                    "/impep/right/image_raw": "sensor_msgs/msg/Image"},
         "imu": {"/impep/imu": "sensor_msgs/msg/Imu"},
         "audio": {"/impep/audio": "impep_msgs/msg/AudioBlock"},
         "ptu": {"/impep/ptu": "sensor_msgs/msg/JointState"}}
COMMAND_TOPIC = "/impep/ptu/command"
#: a command within this of the recorded one is the same (rad): the recording holds the
#: target the unit was sent, rounded to its encoder steps (PTU-46: 185.1429 arc s = 0.9 mrad)
STEP_TOLERANCE = 1e-3
META_RECORD = "impep"


class BagError(DeviceNotFound):
    """A bag directory that cannot be replayed; the message says what to fix."""


def ns(t: float) -> int:
    return int(round(float(t) * 1e9))


def bag_dir(url: str) -> Path:
    """The directory of ``bag://DIR`` (``bag:///abs/path`` and ``bag://rel/path``)."""
    if not url.lower().startswith("bag://") or len(url) <= len("bag://"):
        raise BagError(f"{url!r} is not bag://DIR", device="bag", port=url,
                       hint="name the directory impep-run --bag wrote")
    return Path(url[len("bag://"):])


def replays(rig) -> bool:
    """Whether the rig file's devices are a replayed bag (any of them ``bag://``)."""
    return any(str(getattr(rig.devices, k)).lower().startswith("bag://")
               for k in NEEDS)


# --------------------------------------------------------------------------------------------
# The clock


@dataclass
class _Follower:
    name: str
    waiting_for: float = -math.inf    # the time of the item it waits for; -inf: busy
    done: bool = False                # at the end of its stream, or closed
    ignored: bool = False             # never read while the clock advanced: not waited for
    holds: bool = True                # the clock waits for it (False: it may lag behind)
    lead: float = 0.0                 # handed items up to this far ahead of the clock (s)
    busy_with: float = -math.inf      # the time of the item it is busy with

    def delivered_until(self, waiting_since: float | None = None) -> float:
        """Before this time every item was handed out (see Device.delivered_until): the
        item waited for (or ``waiting_since``, where the wait's item starts earlier)."""
        if self.done:
            return math.inf
        if self.waiting_for == -math.inf:
            return -math.inf
        return self.waiting_for if waiting_since is None else waiting_since


class ReplayClock(Clock):
    """The replay's time: ``rate`` recorded seconds per wall second, or as fast as possible
    (``rate=inf``): time then moves only when the controller advances it, and
    :meth:`advance_to` waits (wall time, at most ``catch_up_s``) until every follower has
    taken everything up to the new time."""

    def __init__(self, rate: float = math.inf, start: float = 0.0,
                 catch_up_s: float = 10.0) -> None:
        if not rate > 0:
            raise ValueError(f"clock rate must be > 0 (inf: as fast as possible), got {rate}")
        self.rate = float(rate)
        self._t = float(start)
        self._wall0: float | None = None   # paced: time runs from the first read or wait
        self._cond = threading.Condition()
        self._followers: list[_Follower] = []
        self.catch_up_s = float(catch_up_s)

    @property
    def fast(self) -> bool:
        return math.isinf(self.rate)

    def now(self) -> float:
        if self.fast or self._wall0 is None:
            return self._t
        return self._t + (time.monotonic() - self._wall0) * self.rate

    def _run(self) -> None:
        """At the recording's pace, start the time running (once): opening the devices and
        loading the loop's kernels must not use up the recording."""
        if self._wall0 is None:
            self._wall0 = time.monotonic()

    def sleep(self, dt: float) -> None:
        if dt > 0:
            if self.fast:
                self.advance_to(self.now() + dt)
            else:
                self._run()
                time.sleep(dt / self.rate)

    def advance_to(self, t: float) -> None:
        if not self.fast:
            self._run()
            super().advance_to(t)
            return
        deadline = time.monotonic() + self.catch_up_s
        with self._cond:
            if t > self._t:
                self._t = float(t)
                self._cond.notify_all()
            while True:
                # late: waiting for, or busy with, an item the clock has reached (a
                # leading stream busy with a later one has done everything up to it)
                late = [f for f in self._followers if f.holds and not (f.done or f.ignored)
                        and max(f.waiting_for, f.busy_with) <= self._t]
                if not late:
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    for f in late:
                        f.ignored = True
                        log.warning("replay: the %s stream was not read for %g s; the "
                                    "clock no longer waits for it", f.name, self.catch_up_s)
                    return
                self._cond.wait(left)

    def follower(self, name: str, holds: bool = True, lead: float = 0.0) -> _Follower:
        """A stream's place on the clock; ``holds=False``: :meth:`advance_to` does not wait
        for it (a stream whose consumer need not keep up step by step). ``lead`` (s, as fast
        as possible only): its items are handed out up to this far ahead of the clock, so
        its consumer works on the next step's while the controller runs this one;
        :meth:`advance_to` still waits until it has finished every item up to the new time."""
        if not lead >= 0:
            raise ValueError(f"a stream's lead must be >= 0 s, got {lead}")
        f = _Follower(name, holds=bool(holds), lead=float(lead) if self.fast else 0.0)
        with self._cond:
            self._followers.append(f)
        return f

    def holds(self, name: str) -> bool:
        """Whether the stream ``name`` holds this clock (False for a loose one)."""
        with self._cond:
            return all(f.holds for f in self._followers if f.name == name)

    def lead(self, name: str) -> float:
        """How far ahead of this clock the stream ``name`` is handed its items (s)."""
        with self._cond:
            return max((f.lead for f in self._followers if f.name == name), default=0.0)

    def release(self, f: _Follower) -> None:
        """``f`` will read no more (its end, or closed)."""
        with self._cond:
            f.done = True
            self._cond.notify_all()

    def wait_for_item(self, f: _Follower, t: float, wall_timeout: float) -> bool:
        """A follower's wait for its next item, recorded at ``t``: until the clock reads
        ``t`` (False after ``wall_timeout`` wall seconds)."""
        if not self.fast:
            self._run()
            f.waiting_for = t
            ok = self.wait_until(t, wall_timeout)
            f.waiting_for = -math.inf
            return ok
        deadline = time.monotonic() + wall_timeout
        with self._cond:
            f.waiting_for, f.busy_with, f.ignored = t, -math.inf, False
            self._cond.notify_all()           # the controller may be waiting for this one
            while self._t + f.lead < t:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            f.waiting_for = -math.inf         # busy with the item until it comes back
            f.busy_with = t
            return True

    def __repr__(self) -> str:
        return f"ReplayClock(rate={self.rate}, now={self.now():.6f})"


# --------------------------------------------------------------------------------------------
# The recording


@dataclass
class _Topic:
    name: str
    type: str
    times: list[int] = field(default_factory=list)


class BagRecording:
    """One bag directory, checked: its MCAP file, topics (type, log times), the impep
    metadata; iterators of decoded messages per topic."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.notes: list[str] = []
        where = str(self.path)
        if not self.path.is_dir():
            raise BagError(f"no bag directory {where}" if not self.path.exists() else
                           f"{where} is a file, not a bag directory", device="bag", port=where,
                           hint="give the directory impep-run --bag wrote")
        meta_yaml = self.path / "metadata.yaml"
        if not meta_yaml.is_file():
            raise BagError(f"{where} holds no metadata.yaml: not a rosbag2 bag", device="bag",
                           port=where, hint="give the directory impep-run --bag wrote")
        text = meta_yaml.read_text(errors="replace")
        m = re.search(r"storage_identifier:\s*(\S+)", text)
        if m is None or m.group(1).strip("'\"") != "mcap":
            raise BagError(f"{meta_yaml}: storage {m.group(1) if m else 'unknown'}, not mcap",
                           device="bag", port=where, hint="convert it with ros2 bag convert "
                           "to MCAP storage")
        files = re.findall(r"^\s*-\s*(\S+\.mcap)\s*$", text, flags=re.M)
        files = list(dict.fromkeys(files)) or [p.name for p in sorted(self.path.glob("*.mcap"))]
        if len(files) != 1:
            raise BagError(f"{where} holds {len(files)} MCAP files; the replay reads a bag of "
                           f"one", device="bag", port=where,
                           hint="record without splitting" if files else
                           "the recording's MCAP file is missing")
        self.file = self.path / files[0]
        if not self.file.is_file():
            raise BagError(f"{self.file} is missing", device="bag", port=where,
                           hint="copy the whole bag directory")
        self.topics: dict[str, _Topic] = {}
        self.meta: dict[str, Any] = {}
        self.truncated = False
        self._scan()

    def _records(self) -> Iterator[Any]:
        """The file's records in order; a file cut short ends at its last whole record
        (``self.truncated``)."""
        from mcap.exceptions import InvalidMagic
        from mcap.stream_reader import StreamReader
        with open(self.file, "rb") as fh:
            reader = StreamReader(fh, skip_magic=False)
            started = False
            try:
                for rec in reader.records:
                    started = True
                    yield rec
            except InvalidMagic:
                if not started:
                    raise
                self._cut(ValueError("bad end magic"))
            except Exception as exc:     # EndOfFile, struct.error and kin: a torn record
                self._cut(exc)

    def _cut(self, exc: Exception) -> None:
        if not self.truncated:
            self.truncated = True
            self._cut_reason = f"{type(exc).__name__}: {exc}"

    def _scan(self) -> None:
        from mcap.records import Channel, Footer, Message, Metadata, Schema
        schemas: dict[int, str] = {}
        channels: dict[int, _Topic] = {}
        footer = False
        first = True
        try:
            for rec in self._records():
                first = False
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    top = self.topics.setdefault(rec.topic, _Topic(rec.topic, schemas.get(
                        rec.schema_id, "?")))
                    channels[rec.id] = top
                elif isinstance(rec, Message):
                    top = channels.get(rec.channel_id)
                    if top is not None:
                        top.times.append(rec.log_time)
                elif isinstance(rec, Metadata) and rec.name == META_RECORD:
                    self.meta = json.loads(rec.metadata.get("json", "{}"))
                elif isinstance(rec, Footer):
                    footer = True
        except Exception as exc:  # not MCAP at all
            raise BagError(f"{self.file} is not a readable MCAP file ({exc})", device="bag",
                           port=str(self.path), hint="give the directory impep-run --bag "
                           "wrote") from None
        if first or (self.truncated and not self.topics):
            raise BagError(f"{self.file} is cut short before any message "
                           f"({getattr(self, '_cut_reason', 'empty file')})", device="bag",
                           port=str(self.path), hint="the recording was stopped at once: "
                           "record again")
        if not footer:
            self.truncated = True
        if self.truncated:
            n = sum(len(t.times) for t in self.topics.values())
            self.notes.append(f"{self.file.name} was not closed (the recording was killed): "
                              f"replaying its {n} messages up to the last complete chunk")
        for top in self.topics.values():
            times = np.asarray(top.times, np.int64)
            back = np.flatnonzero(np.diff(times) < 0)
            if len(back):
                k = int(back[0])
                raise BagError(f"{self.file}: time stamps go backwards on {top.name} "
                               f"({times[k] / 1e9:.6f} s then {times[k + 1] / 1e9:.6f} s, "
                               f"message {k + 1})", device="bag", port=str(self.path),
                               hint="the replay needs each topic in capture order")

    # ------------------------------------------------------------------ for the devices
    def check(self, kind: str) -> None:
        """Raise BagError unless the bag has what a ``kind`` device reads."""
        for topic, typ in NEEDS[kind].items():
            top = self.topics.get(topic)
            if top is None or not top.times:
                have = ", ".join(sorted(t for t, v in self.topics.items() if v.times)) or \
                    "no messages"
                raise BagError(f"{self.path} has no {topic} for the {kind} (it holds {have})",
                               device=kind, port=f"bag://{self.path}",
                               hint="record with impep-run --bag, or open this device "
                                    "from elsewhere")
            if top.type != typ:
                raise BagError(f"{self.path}: {topic} is {top.type}, not {typ}", device=kind,
                               port=f"bag://{self.path}", hint="record with impep-run --bag")

    @property
    def start(self) -> float:
        """The clock's reading when the recording started (s)."""
        if "clock_start" in self.meta:
            return float(self.meta["clock_start"])
        firsts = [t.times[0] for t in self.topics.values() if t.times]
        return min(firsts) / 1e9 if firsts else 0.0

    @property
    def end(self) -> float:
        """The last log time of any message (s)."""
        lasts = [t.times[-1] for t in self.topics.values() if t.times]
        return max(lasts) / 1e9 if lasts else self.start

    def messages(self, topics: set[str]) -> Iterator[tuple[str, int, Any]]:
        """(topic, log time ns, decoded message) of ``topics`` in file order."""
        from mcap.records import Channel, Message, Schema
        from mcap_ros2.decoder import DecoderFactory
        factory = DecoderFactory()
        schemas: dict[int, Any] = {}
        channels: dict[int, tuple[str, Any]] = {}
        for rec in self._records():
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.topic in topics and rec.id not in channels:
                    channels[rec.id] = (rec.topic, factory.decoder_for(
                        rec.message_encoding, schemas.get(rec.schema_id)))
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is not None:
                    yield ch[0], rec.log_time, ch[1](rec.data)


class ReplaySession:
    """A recording and the clock its replayed devices share. The streams of the device
    kinds in ``loose`` do not hold the clock as fast as possible (they may lag behind it):
    for a consumer that does not read them step by step. ``lead`` {kind: s}: as fast as
    possible, those streams are handed their items that far ahead of the clock (see
    :meth:`ReplayClock.follower`)."""

    def __init__(self, path: str | Path, rate: float = math.inf,
                 loose: tuple[str, ...] = (), lead: dict[str, float] | None = None) -> None:
        self.recording = BagRecording(path)
        self.clock = ReplayClock(rate, start=self.recording.start)
        self.loose = frozenset(loose)
        self.lead = dict(lead or {})

    def device_facts(self, kind: str) -> dict:
        return dict(self.recording.meta.get("devices", {}).get(kind, {}))

    def recorded_run(self) -> tuple[str | None, float | None]:
        """(scenario, duration s) of the recorded run (the duration: as asked, else the
        recording's length)."""
        m = self.recording.meta
        d = m.get("duration")
        return m.get("scenario"), float(d) if d else self.recording.end - self.recording.start


def replay_options(rig, rate: float, loose: tuple[str, ...] = (),
                   lead: dict[str, float] | None = None) -> dict[str, dict]:
    """The options that make the rig file's ``bag://`` devices share one
    :class:`ReplaySession` (one recording, one clock at ``rate``; ``loose``, ``lead``: see
    there):
    {kind: {"session": …}}. Every device must then be ``bag://`` the same directory
    (BagError otherwise)."""
    if not replays(rig):
        return {}
    urls = {k: str(getattr(rig.devices, k)) for k in NEEDS}
    others = [k for k, u in urls.items() if not u.lower().startswith("bag://")]
    dirs = {bag_dir(u).resolve() for u in urls.values() if u.lower().startswith("bag://")}
    if others or len(dirs) > 1:
        raise BagError(f"{rig.source}: a replay runs on the recording's clock: give every "
                       f"device (ptu, imu, audio, stereo) as bag:// the same directory "
                       f"(got {', '.join(f'{k} {u}' for k, u in urls.items())})",
                       device="bag", port=", ".join(sorted(map(str, dirs))),
                       hint="edit the rig file's [devices]")
    session = ReplaySession(dirs.pop(), rate, loose=loose, lead=lead)
    return {k: {"session": session} for k in NEEDS}


def _session(url: str, session: ReplaySession | None, rate: float | None) -> ReplaySession:
    if session is not None:
        return session
    return ReplaySession(bag_dir(url), math.inf if rate is None else rate)


# --------------------------------------------------------------------------------------------
# The devices


class _Stream:
    """One replayed stream: items in capture order, each handed out when the clock reaches
    it; after the end, timeouts until the clock passes the recording's end, then an error."""

    def __init__(self, session: ReplaySession, name: str, items: Iterator[tuple[float, Any]],
                 device) -> None:
        self.session = session
        self.clock = session.clock
        self.follower = self.clock.follower(name, holds=name not in session.loose)
        self._items = items
        self._next: tuple[float, Any] | None = None
        self._device = device
        self.ended = False

    def next(self, timeout: float) -> tuple[float, Any]:
        if self._next is None and not self.ended:
            self._next = next(self._items, None)
            if self._next is None:
                self.ended = True
                self.clock.release(self.follower)
        if self.ended:
            end = self.session.recording.end
            if self.clock.now() > end:
                raise self._device.error(EndOfRecording,
                                         f"the recording ended at t = {end:.3f} s")
            time.sleep(min(timeout, 0.02))
            raise self._device.error(DeviceTimeout, "no more data in the recording yet")
        t, item = self._next
        if not self.clock.wait_for_item(self.follower, t, timeout):
            raise self._device.error(DeviceTimeout, f"nothing within {timeout:g} s (next "
                                     f"item at t = {t:.3f} s, clock at {self.clock.now():.3f} "
                                     f"s)", "the replay's clock is not advancing")
        self._next = None
        return t, item

    def close(self) -> None:
        self.clock.release(self.follower)


def _image(msg) -> np.ndarray:
    ch = {"mono8": 1, "bgr8": 3, "rgb8": 3}.get(msg.encoding)
    if ch is None:
        raise ValueError(f"image encoding {msg.encoding!r} (the replay reads mono8 or bgr8)")
    a = np.frombuffer(msg.data, np.uint8).reshape(msg.height, msg.step)[:, :msg.width * ch]
    a = a.reshape(msg.height, msg.width, ch) if ch == 3 else a
    return a[..., ::-1] if msg.encoding == "rgb8" else a


def _stamp_s(h) -> float:
    return h.stamp.sec + h.stamp.nanosec * 1e-9


class BagStereo(StereoCamera):
    """The recorded pair: frames whose left and right images share a capture time."""

    def __init__(self, session: ReplaySession, *, port: str, timeout: float = 2.0) -> None:
        session.recording.check("stereo")
        facts = session.device_facts("stereo")
        super().__init__(port=port, clock=session.clock, timeout=timeout,
                         fps=facts.get("fps") or self._rate(session))
        self.session = session
        self._stream = _Stream(session, "stereo", self._pairs(), self)

    @staticmethod
    def _rate(session: ReplaySession) -> float:
        t = np.asarray(session.recording.topics["/impep/left/image_raw"].times, float)
        return float(1e9 / np.median(np.diff(t))) if len(t) > 1 else 15.0

    def _pairs(self) -> Iterator[tuple[float, StereoFrame]]:
        left: dict[int, Any] = {}
        right: dict[int, Any] = {}
        index = 0
        for topic, t, msg in self.session.recording.messages(set(NEEDS["stereo"])):
            (left if topic.endswith("left/image_raw") else right)[t] = msg
            if t in left and t in right:
                for old in [k for k in left if k < t] + [k for k in right if k < t]:
                    left.pop(old, None), right.pop(old, None)
                    self.stats.dropped += 1            # a side without its partner
                frame = StereoFrame(t / 1e9, _image(left.pop(t)), _image(right.pop(t)), index)
                index += 1
                yield t / 1e9, frame

    def _grab(self, timeout: float) -> StereoFrame:
        return self._stream.next(timeout)[1]

    def delivered_until(self) -> float:
        return self._stream.follower.delivered_until()

    def true_rig(self, **kw):
        """The stereo rig the recorded run used (stored in the bag)."""
        d = self.session.recording.meta.get("stereo_rig")
        if not d:
            raise self.error(NotSupported, "the bag holds no stereo rig",
                             "set cameras.calibration in the rig file")
        from impep.vision import StereoRig
        args = {k: (np.asarray(v, float) if isinstance(v, list) else v) for k, v in d.items()}
        args.update(kw)
        return StereoRig(**args)

    def recorded_run(self) -> tuple[str | None, float | None]:
        return self.session.recorded_run()

    def info(self) -> dict:
        rec = self.session.recording
        return {"port": self.port, "model": "recorded stereo pair",
                "frames": len(rec.topics["/impep/left/image_raw"].times), "fps": self.fps,
                "span_s": round(rec.end - rec.start, 3), "truncated": rec.truncated,
                "rate": self.clock.rate}

    def _close(self) -> None:
        self._stream.close()


class BagImu(InertialSensor):
    """The recorded inertial samples (t: the host's arrival time; t_device: capture)."""

    def __init__(self, session: ReplaySession, *, port: str, timeout: float = 2.0) -> None:
        session.recording.check("imu")
        super().__init__(port=port, clock=session.clock, timeout=timeout)
        self.session = session
        self._stream = _Stream(session, "imu", self._samples(), self)

    def _samples(self) -> Iterator[tuple[float, ImuSample]]:
        for _, t, m in self.session.recording.messages(set(NEEDS["imu"])):
            q = m.orientation
            quat = None if m.orientation_covariance[0] == -1 else np.array([q.w, q.x, q.y, q.z])
            av, la = m.angular_velocity, m.linear_acceleration
            yield t / 1e9, ImuSample(_stamp_s(m.header), np.array([la.x, la.y, la.z]),
                                     np.array([av.x, av.y, av.z]), quat=quat,
                                     t_device=t / 1e9)

    def _read(self, timeout: float) -> ImuSample:
        return self._stream.next(timeout)[1]

    def delivered_until(self) -> float:
        return self._stream.follower.delivered_until()

    def _rate_hz(self) -> float:
        r = self.session.device_facts("imu").get("rate_hz")
        if r:
            return float(r)
        t = np.asarray(self.session.recording.topics["/impep/imu"].times, float)
        return float(1e9 / np.median(np.diff(t))) if len(t) > 1 else 100.0

    def info(self) -> dict:
        return {"port": self.port, "model": "recorded inertial unit",
                "samples": len(self.session.recording.topics["/impep/imu"].times),
                "rate_hz": self.rate_hz}

    def _close(self) -> None:
        self._stream.close()


class BagAudio(AudioDevice):
    """The recorded microphones, served in blocks of any size: a block is handed out when
    the clock reaches its last frame's capture time, as a device delivers it; a gap in the
    recording (frames the capture lost) starts a new run of blocks."""

    def __init__(self, session: ReplaySession, *, port: str, timeout: float = 2.0) -> None:
        session.recording.check("audio")
        super().__init__(port=port, clock=session.clock, timeout=timeout)
        self.session = session
        self._fs = None
        self._blocks = self._recorded()
        first = next(self._blocks, None)
        if first is None:
            raise BagError(f"{session.recording.path}: /impep/audio holds no samples",
                           device="audio", port=port)
        self._fs = float(first[2])
        self._pending: list[tuple[float, np.ndarray]] = [(first[0], first[1])]
        self._buf = np.zeros((0, first[1].shape[1]), np.float32)
        self._t0 = first[0]                       # capture time of self._buf[0]
        self._exhausted = False
        self._clock_follower = session.clock.follower("audio",
                                                      lead=session.lead.get("audio", 0.0))

    def _recorded(self) -> Iterator[tuple[float, np.ndarray, float]]:
        for _, t, m in self.session.recording.messages(set(NEEDS["audio"])):
            if m.encoding != "float32le":
                raise BagError(f"/impep/audio encoding {m.encoding!r} (the replay reads "
                               f"float32le)", device="audio", port=self.port)
            data = np.frombuffer(m.data, "<f4").reshape(m.frames, m.channels)
            yield t / 1e9, data, m.sample_rate

    def _samplerate(self) -> float:
        return self._fs

    def _fill(self, n: int) -> bool:
        """At least n contiguous frames in the buffer; False at the end of the recording."""
        while len(self._buf) < n:
            if not self._pending:
                nxt = next(self._blocks, None)
                if nxt is None:
                    self._exhausted = True
                    return False
                self._pending.append((nxt[0], nxt[1]))
            t, data = self._pending.pop(0)
            expected = self._t0 + len(self._buf) / self._fs
            if len(self._buf) and abs(t - expected) > 0.5 / self._fs:
                self.stats.dropped += len(self._buf)       # a gap: the partial block goes
                self.stats.gaps += 1
                self._buf = self._buf[:0]
            if not len(self._buf):
                self._t0 = t
            self._buf = np.concatenate([self._buf, data.astype(np.float32)])
        return True

    def _read_block(self, n_frames: int, timeout: float) -> AudioBlock:
        f = self._clock_follower
        if not self._fill(n_frames):
            self.session.clock.release(f)
            end = self.session.recording.end
            if self.clock.now() > end:
                raise self.error(EndOfRecording, f"the recording ended at t = {end:.3f} s")
            time.sleep(min(timeout, 0.02))
            raise self.error(DeviceTimeout, "no more audio in the recording yet")
        t0 = self._t0
        t_end = t0 + n_frames / self._fs
        if not self.session.clock.wait_for_item(f, t_end, timeout):
            raise self.error(DeviceTimeout, f"no {n_frames} frames within {timeout:g} s",
                             "the replay's clock is not advancing")
        data, self._buf = self._buf[:n_frames], self._buf[n_frames:]
        self._t0 = t0 + n_frames / self._fs
        self.stats.samples += n_frames
        return AudioBlock(t0, data, self._fs)

    def delivered_until(self) -> float:
        # a block waits for its last frame; its first frame's time is what was handed out
        return self._clock_follower.delivered_until(self._t0)

    def _playrec(self, signal: np.ndarray, timeout: float) -> np.ndarray:
        raise self.error(NotSupported, "a recording cannot play a stimulus",
                         "run the calibration on the head or on fake://")

    def info(self) -> dict:
        return {"port": self.port, "model": "recorded binaural microphones",
                "samplerate": self._fs,
                "blocks": len(self.session.recording.topics["/impep/audio"].times)}

    def _close(self) -> None:
        self.session.clock.release(self._clock_follower)


class BagPanTilt(PanTilt):
    """The recorded head pose; follows the recording's gaze (see the module's docstring)."""

    def __init__(self, session: ReplaySession, *, port: str, timeout: float = 2.0,
                 clamp: bool | None = None) -> None:
        session.recording.check("ptu")
        super().__init__(port=port, clock=session.clock, timeout=timeout)
        self.session = session
        t, pan, tilt = [], [], []
        cmds: list[tuple[int, float, float]] = []
        for topic, n, m in session.recording.messages({"/impep/ptu", COMMAND_TOPIC}):
            pos = dict(zip(m.name, m.position))
            if "pan" not in pos or "tilt" not in pos:
                raise BagError(f"{session.recording.path}: {topic} names {list(m.name)}, not "
                               f"pan and tilt", device="ptu", port=port)
            if topic == COMMAND_TOPIC:
                cmds.append((n, pos["pan"], pos["tilt"]))
            else:
                t.append(n), pan.append(pos["pan"]), tilt.append(pos["tilt"])
        self._t = np.asarray(t, np.int64)
        self._pan, self._tilt = np.asarray(pan, float), np.asarray(tilt, float)
        self._commands = {n: (p, q) for n, p, q in cmds}
        facts = session.device_facts("ptu")
        wide = ((-math.pi, math.pi), (-math.pi / 2, math.pi / 2))
        self._limits = tuple(tuple(a) for a in facts.get("limits", wide))
        self._speed_limits = tuple(tuple(a) for a in facts.get("speed_limits",
                                                               ((0.0, 10.0), (0.0, 10.0))))
        self.clamp = bool(facts.get("clamp", True)) if clamp is None else bool(clamp)
        self.commands = 0
        self.diverged = 0

    @property
    def limits(self):
        return self._limits

    @property
    def speed_limits(self):
        return self._speed_limits

    def _at(self, t: float) -> tuple[float, float]:
        n = ns(t)
        k = int(np.searchsorted(self._t, n, side="right")) - 1
        if k < 0:
            return float(self._pan[0]), float(self._tilt[0])
        if self._t[k] == n or k == len(self._t) - 1:
            return float(self._pan[k]), float(self._tilt[k])
        w = (n - self._t[k]) / (self._t[k + 1] - self._t[k])
        return (float(self._pan[k] + w * (self._pan[k + 1] - self._pan[k])),
                float(self._tilt[k] + w * (self._tilt[k + 1] - self._tilt[k])))

    def _position(self) -> tuple[float, float]:
        return self._at(self.clock.now())

    def pose_at(self, t: float) -> tuple[float, float]:
        """The recorded pose (pan, tilt) rad at clock time ``t``: what :meth:`position`
        reports when the clock reads ``t``, asked ahead of it."""
        return self._at(t)

    def command_times(self) -> np.ndarray:
        """Clock times (s) of the recording's gaze commands, ascending."""
        return np.array(sorted(self._commands), np.float64) / 1e9

    def _move_to(self, pan: float, tilt: float) -> tuple[float, float]:
        self.commands += 1
        rec = self._commands.get(ns(self.clock.now()))
        if rec is None or max(abs(rec[0] - pan), abs(rec[1] - tilt)) > STEP_TOLERANCE:
            self.diverged += 1
            if self.diverged == 1:
                log.warning("replay: a gaze command differs from the recording's; the "
                            "replayed head follows the recording")
        return pan, tilt

    def _wait(self, timeout: float | None) -> None:
        pass                                    # the recorded head is where it was

    def _is_moving(self) -> bool:
        now = self.clock.now()
        return self._at(now) != self._at(now + 1e-3)

    def _halt(self) -> None:
        pass

    def _set_speed(self, pan_speed: float, tilt_speed: float) -> None:
        pass

    def info(self) -> dict:
        return {"port": self.port, "model": "recorded pan-tilt (follows the recording)",
                "measurements": len(self._t), "commands": self.commands,
                "diverged_commands": self.diverged}


# --------------------------------------------------------------------------------------------
# The registry's openers (extra rig options of the live drivers are accepted and unused: the
# recording fixes rates, sizes and limits)


def open_bag_stereo(url: str, *, session: ReplaySession | None = None,
                    rate: float | None = None, timeout: float = 2.0, **_rig: Any) -> BagStereo:
    return BagStereo(_session(url, session, rate), port=url, timeout=timeout)


def open_bag_imu(url: str, *, session: ReplaySession | None = None, rate: float | None = None,
                 timeout: float = 2.0, **_rig: Any) -> BagImu:
    return BagImu(_session(url, session, rate), port=url, timeout=min(timeout, 2.0))


def open_bag_audio(url: str, *, session: ReplaySession | None = None,
                   rate: float | None = None, timeout: float = 2.0, **_rig: Any) -> BagAudio:
    return BagAudio(_session(url, session, rate), port=url, timeout=timeout)


def open_bag_pantilt(url: str, *, session: ReplaySession | None = None,
                     rate: float | None = None, timeout: float = 2.0, clamp: bool | None = None,
                     **_rig: Any) -> BagPanTilt:
    return BagPanTilt(_session(url, session, rate), port=url, timeout=timeout, clamp=clamp)
