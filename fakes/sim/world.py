"""The simulated world that drives every fake at once: a clock, the head, a scene.

One :class:`World` is shared by the fake PTU, cameras, microphones and IMU, so when the fake PTU
pans, the cameras see the scene turn, the microphones hear the sources move and the IMU feels
the rotation. The world frame {W} is the pan-tilt base frame {PT} of :mod:`impep.geometry`
(X left, Y up, Z forward, origin where the pan and tilt axes cross); gravity is −Y.

Scenes are files (TOML, degrees and metres at this edge, see ``fakes/scenarios/``), loaded by
:func:`load_scenario`; the code holds no scene of its own.
"""

from __future__ import annotations

import math
import threading
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from impep.clock import Clock
from impep.config import ConfigError
from impep.geometry import (HeadGeometry, Transform, head_rotation, rot_x, rot_y,
                            spherical_to_cartesian)

from ..motor import Axis
from .room import Room, RoomError

GRAVITY = 9.80665  # m/s², standard gravity


class SimClock(Clock):
    """Simulated time: real time (``rate=1``), scaled (``rate=k``), or as fast as possible
    (``rate=inf``).

    With a finite rate, sim time runs at ``rate`` × wall time and every wait sleeps.
    With ``rate=inf`` time stands still until a *controller* waits: :meth:`sleep` and
    :meth:`advance_to` jump the clock forward at once; device emulators are *followers* that
    pace their output with :meth:`wait_until`, which blocks until someone else has advanced
    time. An emulator serving a blocking request of the controller (the PTU answering ``A``
    when its move ends) acts on the controller's behalf and advances time itself.

    A clock made ``held`` stands at ``start`` until :meth:`release`: the world, its devices
    and their streams can be set up (and the kernels loaded) without scripted time passing;
    the live loop releases it when it starts. Until then a follower's wait waits (bounded
    by its wall timeout) and a controller's sleep waits for the release.
    """

    def __init__(self, rate: float = math.inf, start: float = 0.0, held: bool = False) -> None:
        if not (rate > 0):
            raise ValueError(f"clock rate must be > 0 (inf for as fast as possible), got {rate}")
        self.rate = float(rate)
        self._t = float(start)
        self._wall0 = time.monotonic()
        self._cond = threading.Condition()
        self._released = threading.Event()
        if not held:
            self._released.set()

    @property
    def fast(self) -> bool:
        return math.isinf(self.rate)

    @property
    def held(self) -> bool:
        return not self._released.is_set()

    def begin(self) -> None:
        self.release()

    def release(self) -> None:
        """Start time (a no-op when it runs already): real time runs from ``start`` now."""
        with self._cond:
            if not self._released.is_set():
                self._wall0 = time.monotonic()
                self._released.set()
                self._cond.notify_all()

    def now(self) -> float:
        if self.fast or not self._released.is_set():
            return self._t
        return self._t + (time.monotonic() - self._wall0) * self.rate

    def sleep(self, dt: float) -> None:
        if dt <= 0:
            return
        if not self._released.is_set():
            self._released.wait()
        if self.fast:
            with self._cond:
                self._t += dt
                self._cond.notify_all()
        else:
            time.sleep(dt / self.rate)

    def advance_to(self, t: float) -> None:
        if self.fast:
            with self._cond:
                if t > self._t:
                    self._t = t
                    self._cond.notify_all()
        else:
            super().advance_to(t)

    def wait_until(self, t: float, wall_timeout: float | None = None) -> bool:
        if not self._released.is_set() and t > self._t:
            t_wall = time.monotonic()
            if not self._released.wait(wall_timeout):
                return False
            if wall_timeout is not None:
                wall_timeout = max(0.0, wall_timeout - (time.monotonic() - t_wall))
        if not self.fast:
            return super().wait_until(t, wall_timeout)
        deadline = None if wall_timeout is None else time.monotonic() + wall_timeout
        with self._cond:
            while self._t < t:
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._cond.wait(remaining)
        return True

    def __repr__(self) -> str:
        return (f"SimClock(rate={self.rate}, now={self.now():.6f}"
                f"{', held' if self.held else ''})")


# --------------------------------------------------------------------------------------------
# The head


class Head:
    """The head on its pan-tilt neck: joint angles over time → pose of every sensor frame.

    The two joints are :class:`~fakes.motor.Axis` objects in radians; the fake PTU drives them
    and every other fake reads them, at the clock's current time unless told otherwise.
    """

    def __init__(self, clock: Clock, geometry: HeadGeometry | None = None,
                 pan: float = 0.0, tilt: float = 0.0) -> None:
        self.clock = clock
        self.geometry = geometry or HeadGeometry()
        # generous defaults; the PTU emulator sets the unit's own speed and acceleration
        self.pan_axis = Axis(speed=math.radians(60), accel=math.radians(300), position0=pan)
        self.tilt_axis = Axis(speed=math.radians(60), accel=math.radians(300), position0=tilt)
        self._lock = threading.Lock()

    def _t(self, t: float | None) -> float:
        return self.clock.now() if t is None else t

    def joint_angles(self, t: float | None = None) -> tuple[float, float]:
        """(pan, tilt) in rad at time t."""
        t = self._t(t)
        with self._lock:
            return self.pan_axis.position(t), self.tilt_axis.position(t)

    def joint_rates(self, t: float | None = None) -> tuple[float, float]:
        t = self._t(t)
        with self._lock:
            return self.pan_axis.velocity(t), self.tilt_axis.velocity(t)

    def orientation(self, t: float | None = None) -> np.ndarray:
        """R_W,E: the head's rotation at time t."""
        return head_rotation(*self.joint_angles(t))

    def pose(self, frame: str = "E", t: float | None = None) -> Transform:
        """{W} ← {frame} at time t, frame in E, C1, C2, M1, M2, I."""
        pan, tilt = self.joint_angles(t)
        return self.geometry.frame(frame, pan, tilt)

    def angular_velocity(self, t: float | None = None, frame: str = "E") -> np.ndarray:
        """The head's angular velocity (rad/s) expressed in ``frame`` (W, E or I).

        For R = R_y(pan) R_x(−tilt): ω_W = ṗan·ŷ + R_y(pan)·(−ṫilt·x̂).
        """
        t = self._t(t)
        pan, tilt = self.joint_angles(t)
        dpan, dtilt = self.joint_rates(t)
        w_w = np.array([0.0, dpan, 0.0]) + rot_y(pan) @ np.array([-dtilt, 0.0, 0.0])
        if frame.upper() == "W":
            return w_w
        w_e = (rot_y(pan) @ rot_x(-tilt)).T @ w_w
        if frame.upper() == "E":
            return w_e
        if frame.upper() == "I":
            return np.asarray(self.geometry.R_E_I).T @ w_e
        raise ValueError(f"angular velocity frame must be W, E or I, got {frame!r}")

    def linear_acceleration(self, t: float | None = None, frame: str = "I",
                            dt: float = 1e-3) -> np.ndarray:
        """Acceleration of ``frame``'s origin in {W} (m/s²), by central differences of its
        position: the lever arm between the joint axes and the sensor makes it non-zero."""
        t = self._t(t)
        p = [self.pose(frame, t + k * dt).t for k in (-1, 0, 1)]
        return (p[2] - 2 * p[1] + p[0]) / (dt * dt)


# --------------------------------------------------------------------------------------------
# The scene


@dataclass(frozen=True)
class SceneObject:
    """A textured solid. position (3,) m in {W} at t = 0, velocity (3,) m/s; shape one of
    box, sphere, cylinder (vertical axis), plane (a wall: ``normal`` and extent ``size``)."""

    name: str
    shape: str
    position: np.ndarray
    size: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    texture: str = "noise"
    texture_scale: float = 0.02     # m per texture cell
    albedo: float = 0.6
    seed: int = 0

    def position_at(self, t: float) -> np.ndarray:
        return self.position + self.velocity * t


@dataclass(frozen=True)
class SoundSource:
    """A sound source: a point at ``position`` (or on ``attached_to``'s object, offset by
    ``offset``), emitting ``signal`` (speech, noise, tone, silence) at ``level_db`` dB SPL at
    1 m during the ``active`` intervals [(t0, t1), …] (s), always if empty."""

    name: str
    position: np.ndarray
    signal: str = "speech"
    level_db: float = 65.0
    active: tuple[tuple[float, float], ...] = ()
    attached_to: str | None = None
    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frequency: float = 1000.0
    seed: int = 0

    def is_active(self, t: float) -> bool:
        return not self.active or any(a <= t < b for a, b in self.active)


@dataclass(frozen=True)
class Scenario:
    """A scene and a start: what :func:`load_scenario` reads from a file."""

    name: str
    description: str
    duration: float
    seed: int
    pan0: float
    tilt0: float
    objects: tuple[SceneObject, ...]
    sources: tuple[SoundSource, ...]
    source_path: str = ""
    room: Room | None = None       # None: the free field (anechoic)
    #: the left and right cameras' imaging differences (``[cameras.left]``,
    #: ``[cameras.right]``; :class:`fakes.sim.camera_response.CameraResponse`, None neutral)
    cameras: tuple = (None, None)
    #: the head's responses (``head = "FILE.sofa"``: :class:`impep.calibration.sofa.SofaHead`);
    #: None: the rigid sphere through the microphones
    head: Any = None


class Scene:
    """The objects and sources of a scenario, with their motion."""

    def __init__(self, objects=(), sources=()) -> None:
        self.objects: list[SceneObject] = list(objects)
        self.sources: list[SoundSource] = list(sources)
        self._by_name = {o.name: o for o in self.objects}

    def object(self, name: str) -> SceneObject:
        return self._by_name[name]

    def source_position(self, src: SoundSource, t: float) -> np.ndarray:
        if src.attached_to:
            return self._by_name[src.attached_to].position_at(t) + src.offset
        return np.asarray(src.position, float)

    def active_sources(self, t: float) -> list[SoundSource]:
        return [s for s in self.sources if s.is_active(t)]


class World:
    """Clock + head + scene, seeded. Every fake takes one (``world=``) and reads from it."""

    def __init__(self, scenario: Scenario | None = None, *, clock: Clock | None = None,
                 geometry: HeadGeometry | None = None, seed: int | None = None,
                 samplerate: float | None = None) -> None:
        self.scenario = scenario or load_scenario("empty")
        check_head(self.scenario, samplerate)
        self.clock = clock if clock is not None else SimClock()
        self.seed = self.scenario.seed if seed is None else int(seed)
        self.head = Head(self.clock, geometry, self.scenario.pan0, self.scenario.tilt0)
        self.scene = Scene(self.scenario.objects, self.scenario.sources)
        self.gravity = np.array([0.0, -GRAVITY, 0.0])

    def rng(self, purpose: str) -> np.random.Generator:
        """A generator of its own for each consumer, seeded from the world's seed and the
        consumer's name, so adding a fake does not change another fake's noise."""
        tag = int.from_bytes(purpose.encode()[:8].ljust(8, b"\0"), "little")
        return np.random.default_rng([self.seed, tag])

    @classmethod
    def from_scenario(cls, name_or_path: str, *, rate: float = math.inf,
                      seed: int | None = None, geometry: HeadGeometry | None = None,
                      held: bool = False, samplerate: float | None = None) -> "World":
        """The world of a scenario; ``held``: its clock stands until released (the live
        loop releases it when it starts); ``samplerate``: the audio's (Hz), checked against a
        SOFA head's."""
        return cls(load_scenario(name_or_path), clock=SimClock(rate, held=held), seed=seed,
                   geometry=geometry, samplerate=samplerate)

    @classmethod
    def for_rig(cls, rig, scenario: str | None = None, *, rate: float = 1.0,
                seed: int | None = None) -> "World":
        """The simulated world a rig file describes: ``scenario`` (default the rig's
        ``devices.scenario``), the rig's head geometry; ``rate`` 1 runs in real time, so the
        fakes pace themselves on the clock as real devices do."""
        return cls.from_scenario(scenario or rig.devices.scenario, rate=rate, seed=seed,
                                 geometry=rig.head_geometry(),
                                 samplerate=rig.audio.samplerate)

    def __repr__(self) -> str:
        return f"World({self.scenario.name!r}, {self.clock!r})"


def check_head(scenario: Scenario, samplerate: float | None) -> None:
    """A SOFA head must be at the audio's sample rate (:class:`ScenarioError` naming both
    files otherwise); None: not known yet (the renderer checks again)."""
    if scenario.head is None or samplerate is None:
        return
    from impep.calibration.sofa import SofaError
    try:
        scenario.head.check_samplerate(samplerate)
    except SofaError as exc:
        raise ScenarioError(f"{scenario.source_path}: scenario.head: {exc}") from None


# --------------------------------------------------------------------------------------------
# Scenario files


class ScenarioError(ConfigError):
    """A scenario file that cannot be used; the message names the file and the key (a
    :class:`~impep.config.ConfigError`, so the commands exit 2 with that one line)."""


def scenario_names() -> list[str]:
    """The scenarios shipped in ``fakes/scenarios``."""
    folder = resources.files("impep.fakes") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _scenario_text(name_or_path: str) -> tuple[str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ScenarioError(f"{path}: no such scenario file")
        if path.is_dir():
            raise ScenarioError(f"{path}: is a directory; give a scenario .toml file")
        try:
            return path.read_text(), str(path)
        except OSError as exc:
            raise ScenarioError(f"{path}: cannot read the scenario ({exc.strerror})") from None
        except UnicodeDecodeError:
            raise ScenarioError(f"{path}: not a scenario (binary, not UTF-8 TOML text)"
                                ) from None
    res = resources.files("impep.fakes") / "scenarios" / f"{name_or_path}.toml"
    if not res.is_file():
        raise ScenarioError(f"unknown scenario {name_or_path!r}; shipped scenarios: "
                            f"{', '.join(scenario_names())}, or give a path to a .toml file")
    return res.read_text(), f"scenarios/{name_or_path}.toml"


def _vec(where: str, value: Any, n: int = 3) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ScenarioError(f"{where}: expected {n} finite numbers, got {value!r}")
    return arr


def _position(where: str, d: dict[str, Any]) -> np.ndarray:
    """``position = [x, y, z]`` (m, {W}) or ``azimuth``/``elevation`` (deg) + ``distance`` (m)."""
    if "position" in d:
        return _vec(f"{where}.position", d["position"])
    missing = [k for k in ("azimuth", "distance") if k not in d]
    if missing:
        raise ScenarioError(f"{where}: give position = [x, y, z] or azimuth, elevation and "
                            f"distance (missing {missing[0]})")
    az, el, dist = (_num(where, d, "azimuth", 0.0), _num(where, d, "elevation", 0.0),
                    _num(where, d, "distance", 1.0))
    if dist <= 0:
        raise ScenarioError(f"{where}.distance must be > 0 m, got {dist}")
    p = spherical_to_cartesian(dist, math.radians(az), math.radians(el))
    return p + np.array([0.0, _num(where, d, "height", 0.0), 0.0])


_SHAPES = {"box", "sphere", "cylinder", "plane"}
_SIGNALS = {"speech", "noise", "tone", "silence"}
#: the keys each table of a scenario file may hold (a typo is an error, not a default)
_KEYS = {
    "scenario": {"name", "description", "duration", "seed", "pan", "tilt", "head"},
    "object": {"name", "shape", "position", "azimuth", "elevation", "distance", "height",
               "size", "velocity", "normal", "texture", "texture_scale", "albedo", "seed"},
    "source": {"name", "signal", "position", "azimuth", "elevation", "distance", "height",
               "level_db", "active", "attached_to", "offset", "frequency", "seed"},
}


def _keys(where: str, table: Any, kind: str) -> dict[str, Any]:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where} must be a table ([{kind}] or [[{kind}]]), got "
                            f"{table!r}")
    unknown = sorted(set(table) - _KEYS[kind])
    if unknown:
        raise ScenarioError(f"{where}: unknown key {unknown[0]!r}; keys of [{kind}] are "
                            f"{', '.join(sorted(_KEYS[kind]))}")
    return table


def _num(where: str, d: dict[str, Any], key: str, default: float) -> float:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ScenarioError(f"{where}.{key} = {v!r} must be a finite number")
    return float(v)


def _int(where: str, d: dict[str, Any], key: str, default: int) -> int:
    v = d.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ScenarioError(f"{where}.{key} = {v!r} must be an integer")
    return v


def _str(where: str, d: dict[str, Any], key: str, default: str | None) -> str | None:
    v = d.get(key, default)
    if v is not None and not isinstance(v, str):
        raise ScenarioError(f"{where}.{key} = {v!r} must be a string")
    return v


def _tables(origin: str, doc: dict[str, Any], kind: str) -> list[dict[str, Any]]:
    v = doc.get(kind, [])
    if not isinstance(v, list):
        raise ScenarioError(f"{origin}: {kind} must be an array of tables ([[{kind}]])")
    return [_keys(f"{origin}: {kind}[{i}]", t, kind) for i, t in enumerate(v)]


def _camera_responses(origin: str, doc: dict[str, Any]) -> tuple:
    """``[cameras.left]`` and ``[cameras.right]``: each a table of
    :class:`fakes.sim.camera_response.CameraResponse`'s fields (numbers); None where absent."""
    from dataclasses import fields

    from .camera_response import CameraResponse
    table = doc.get("cameras", {})
    if not isinstance(table, dict):
        raise ScenarioError(f"{origin}: cameras must be a table ([cameras.left], "
                            f"[cameras.right])")
    for side in table:
        if side not in ("left", "right"):
            raise ScenarioError(f"{origin}: cameras.{side}: unknown camera; cameras are left "
                                f"and right")
    keys = [f.name for f in fields(CameraResponse)]
    out = []
    for side in ("left", "right"):
        t = table.get(side)
        if t is None:
            out.append(None)
            continue
        if not isinstance(t, dict):
            raise ScenarioError(f"{origin}: cameras.{side} must be a table of "
                                f"{', '.join(keys)}")
        values = {}
        for k, v in t.items():
            if k not in keys:
                raise ScenarioError(f"{origin}: cameras.{side}.{k}: unknown key; keys are "
                                    f"{', '.join(keys)}")
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ScenarioError(f"{origin}: cameras.{side}.{k} must be a finite number, "
                                    f"got {v!r}")
            values[k] = float(v)
        try:
            out.append(CameraResponse(**values))
        except ValueError:
            given = ", ".join(f"{k} = {v:g}" for k, v in values.items())
            raise ScenarioError(f"{origin}: cameras.{side}: out of range ({given}); need "
                                f"gain > 0, gamma > 0, 0 <= vignetting < 1, blur_px >= 0, "
                                f"noise_dn >= 0") from None
    return tuple(out)


def load_scenario(name_or_path: str) -> Scenario:
    """Read a scenario by shipped name (``two_speakers``) or path to a ``.toml`` file.
    :class:`ScenarioError` naming the file and the key when it cannot be used."""
    text, origin = _scenario_text(name_or_path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - set(_KEYS) - {"cameras", "room"})
    if unknown:
        raise ScenarioError(f"{origin}: unknown table [{unknown[0]}]; a scenario has "
                            f"[scenario], [[object]], [[source]], [cameras.left|right] and "
                            f"[room]")
    top = f"{origin}: scenario"
    head = _keys(top, doc.get("scenario", {}), "scenario")
    seed = _int(top, head, "seed", 0)
    duration = _num(top, head, "duration", 30.0)
    if not duration > 0:
        raise ScenarioError(f"{top}.duration = {duration:g} must be > 0 s")
    objects = []
    for i, o in enumerate(_tables(origin, doc, "object")):
        where = f"{origin}: object[{i}]"
        shape = _str(where, o, "shape", "box")
        if shape not in _SHAPES:
            raise ScenarioError(f"{where}.shape = {shape!r}; allowed: {', '.join(sorted(_SHAPES))}")
        size = _vec(f"{where}.size", o.get("size", [0.5, 0.5, 0.5]))
        if np.any(size <= 0):
            raise ScenarioError(f"{where}.size must be > 0 m in every axis, got {size.tolist()}")
        objects.append(SceneObject(
            name=_str(where, o, "name", f"object{i}"), shape=shape,
            position=_position(where, o), size=size,
            velocity=_vec(f"{where}.velocity", o.get("velocity", [0, 0, 0])),
            normal=_vec(f"{where}.normal", o.get("normal", [0, 0, -1])),
            texture=_str(where, o, "texture", "noise"),
            texture_scale=_num(where, o, "texture_scale", 0.02),
            albedo=_num(where, o, "albedo", 0.6), seed=_int(where, o, "seed", seed * 1000 + i)))
    names = {o.name for o in objects}
    sources = []
    for i, s in enumerate(_tables(origin, doc, "source")):
        where = f"{origin}: source[{i}]"
        signal = _str(where, s, "signal", "speech")
        if signal not in _SIGNALS:
            raise ScenarioError(f"{where}.signal = {signal!r}; allowed: "
                                f"{', '.join(sorted(_SIGNALS))}")
        attached = _str(where, s, "attached_to", None)
        if attached is not None and attached not in names:
            raise ScenarioError(f"{where}.attached_to = {attached!r} names no object; objects: "
                                f"{', '.join(sorted(names)) or 'none'}")
        pos = np.zeros(3) if attached else _position(where, s)
        spans = s.get("active", [])
        if not isinstance(spans, list) or not all(
                isinstance(x, list) and len(x) == 2 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in x)
                for x in spans):
            raise ScenarioError(f"{where}.active = {spans!r} must be a list of [start, end] "
                                f"pairs of seconds")
        active = tuple((float(a), float(b)) for a, b in spans)
        if any(b <= a for a, b in active):
            raise ScenarioError(f"{where}.active: each interval must be [start, end] with "
                                f"end > start, got {s.get('active')}")
        sources.append(SoundSource(
            name=_str(where, s, "name", f"source{i}"), position=pos, signal=signal,
            level_db=_num(where, s, "level_db", 65.0), active=active, attached_to=attached,
            offset=_vec(f"{where}.offset", s.get("offset", [0, 0, 0])),
            frequency=_num(where, s, "frequency", 1000.0),
            seed=_int(where, s, "seed", seed * 1000 + i)))
    room = _room(origin, doc.get("room"), objects, sources, duration)
    sofa_head = _head(origin, _str(top, head, "head", None))
    return Scenario(name=_str(top, head, "name", Path(origin).stem),
                    description=_str(top, head, "description", ""), duration=duration,
                    seed=seed, pan0=math.radians(_num(top, head, "pan", 0.0)),
                    tilt0=math.radians(_num(top, head, "tilt", 0.0)),
                    objects=tuple(objects), sources=tuple(sources), source_path=origin,
                    cameras=_camera_responses(origin, doc), room=room, head=sofa_head)


def _head(origin: str, value: str | None):
    """``head = "FILE.sofa"``: the head's responses from a SOFA ``SimpleFreeFieldHRIR``
    file (a relative path from the scenario file's folder), read now so that a bad file is
    refused before anything starts."""
    if value is None:
        return None
    from impep.calibration.sofa import SofaError, read_sofa_head

    p = Path(value).expanduser()
    if not p.is_absolute() and Path(origin).exists():
        p = Path(origin).parent / p
    try:
        return read_sofa_head(p)
    except SofaError as exc:
        raise ScenarioError(f"{origin}: scenario.head: {exc}") from None


_ROOM_KEYS = {"size", "head", "rt60", "absorption", "noise_db"}


def _room(origin: str, d: Any, objects: list, sources: list, duration: float) -> Room | None:
    """The ``[room]`` table: ``size`` (m, X Y Z), ``head`` (where the pan-tilt axes stand, m
    from the room's −X −Y −Z corner), ``rt60`` (s) or ``absorption`` (one value or six: x0 x1
    y0 y1 z0 z1), ``noise_db`` (diffuse background, dB SPL). Every source must be inside."""
    if d is None:
        return None
    where = f"{origin}: room"
    if not isinstance(d, dict):
        raise ScenarioError(f"{where}: expected a table [room] with keys "
                            f"{', '.join(sorted(_ROOM_KEYS))}")
    unknown = sorted(set(d) - _ROOM_KEYS)
    if unknown:
        raise ScenarioError(f"{where}.{unknown[0]}: unknown key; allowed: "
                            f"{', '.join(sorted(_ROOM_KEYS))}")
    for key in ("size", "head"):
        if key not in d:
            raise ScenarioError(f"{where}.{key}: missing (size = [x, y, z] m and head = "
                                f"[x, y, z] m from the room's corner)")
    for key in ("rt60", "noise_db"):
        if key in d and (isinstance(d[key], bool) or not isinstance(d[key], (int, float))):
            raise ScenarioError(f"{where}.{key} = {d[key]!r}: expected a number")
    try:
        room = Room.build(_vec(f"{where}.size", d["size"]), _vec(f"{where}.head", d["head"]),
                          rt60=d.get("rt60"), absorption=d.get("absorption"),
                          noise_spl=d.get("noise_db"))
    except RoomError as exc:
        key = str(exc).split(" ", 1)[0]
        raise ScenarioError(f"{where}.{exc}" if key in _ROOM_KEYS else f"{where}: {exc}"
                            ) from None
    by_name = {o.name: o for o in objects}
    for s in sources:
        ends = [0.0, duration]
        for t in ends:
            if s.attached_to:
                p = by_name[s.attached_to].position_at(t) + s.offset
            else:
                p = np.asarray(s.position, float)
            if not room.contains(p, 0.05):
                q = (p + room.origin).round(3).tolist()
                raise ScenarioError(
                    f"{where}: source {s.name!r} at {q} m (room coordinates, t = {t:g} s) is "
                    f"outside the room of size {room.size.tolist()} m; allowed: inside, 5 cm "
                    f"from every wall (move the source or room.head)")
    return room
