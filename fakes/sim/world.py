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
from impep.geometry import (HeadGeometry, Transform, head_rotation, rot_x, rot_y,
                            spherical_to_cartesian)

from ..motor import Axis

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
    """

    def __init__(self, rate: float = math.inf, start: float = 0.0) -> None:
        if not (rate > 0):
            raise ValueError(f"clock rate must be > 0 (inf for as fast as possible), got {rate}")
        self.rate = float(rate)
        self._t = float(start)
        self._wall0 = time.monotonic()
        self._cond = threading.Condition()

    @property
    def fast(self) -> bool:
        return math.isinf(self.rate)

    def now(self) -> float:
        if self.fast:
            return self._t
        return self._t + (time.monotonic() - self._wall0) * self.rate

    def sleep(self, dt: float) -> None:
        if dt <= 0:
            return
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
        return f"SimClock(rate={self.rate}, now={self.now():.6f})"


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
    #: the left and right cameras' imaging differences (``[cameras.left]``,
    #: ``[cameras.right]``; :class:`fakes.sim.camera_response.CameraResponse`, None neutral)
    cameras: tuple = (None, None)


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
                 geometry: HeadGeometry | None = None, seed: int | None = None) -> None:
        self.scenario = scenario or load_scenario("empty")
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
                      seed: int | None = None, geometry: HeadGeometry | None = None) -> "World":
        return cls(load_scenario(name_or_path), clock=SimClock(rate), seed=seed,
                   geometry=geometry)

    @classmethod
    def for_rig(cls, rig, scenario: str | None = None, *, rate: float = 1.0,
                seed: int | None = None) -> "World":
        """The simulated world a rig file describes: ``scenario`` (default the rig's
        ``devices.scenario``), the rig's head geometry; ``rate`` 1 runs in real time, so the
        fakes pace themselves on the clock as real devices do."""
        return cls.from_scenario(scenario or rig.devices.scenario, rate=rate, seed=seed,
                                 geometry=rig.head_geometry())

    def __repr__(self) -> str:
        return f"World({self.scenario.name!r}, {self.clock!r})"


# --------------------------------------------------------------------------------------------
# Scenario files


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names the file and the key."""


def scenario_names() -> list[str]:
    """The scenarios shipped in ``fakes/scenarios``."""
    folder = resources.files("impep.fakes") / "scenarios"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def _scenario_text(name_or_path: str) -> tuple[str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        if not path.exists():
            raise ScenarioError(f"{path}: no such scenario file")
        return path.read_text(), str(path)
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
    try:
        az, el, dist = (float(d["azimuth"]), float(d.get("elevation", 0.0)),
                        float(d["distance"]))
    except KeyError as exc:
        raise ScenarioError(f"{where}: give position = [x, y, z] or azimuth, elevation and "
                            f"distance (missing {exc.args[0]})") from None
    if dist <= 0:
        raise ScenarioError(f"{where}.distance must be > 0 m, got {dist}")
    p = spherical_to_cartesian(dist, math.radians(az), math.radians(el))
    return p + _vec(f"{where}.height", [0.0, float(d.get("height", 0.0)), 0.0])


_SHAPES = {"box", "sphere", "cylinder", "plane"}
_SIGNALS = {"speech", "noise", "tone", "silence"}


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
    """Read a scenario by shipped name (``two_speakers``) or path to a ``.toml`` file."""
    text, origin = _scenario_text(name_or_path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{origin}: not valid TOML: {exc}") from None
    head = doc.get("scenario", {})
    seed = int(head.get("seed", 0))
    objects = []
    for i, o in enumerate(doc.get("object", [])):
        where = f"{origin}: object[{i}]"
        shape = o.get("shape", "box")
        if shape not in _SHAPES:
            raise ScenarioError(f"{where}.shape = {shape!r}; allowed: {', '.join(sorted(_SHAPES))}")
        size = _vec(f"{where}.size", o.get("size", [0.5, 0.5, 0.5]))
        if np.any(size <= 0):
            raise ScenarioError(f"{where}.size must be > 0 m in every axis, got {size.tolist()}")
        objects.append(SceneObject(
            name=o.get("name", f"object{i}"), shape=shape, position=_position(where, o),
            size=size, velocity=_vec(f"{where}.velocity", o.get("velocity", [0, 0, 0])),
            normal=_vec(f"{where}.normal", o.get("normal", [0, 0, -1])),
            texture=o.get("texture", "noise"), texture_scale=float(o.get("texture_scale", 0.02)),
            albedo=float(o.get("albedo", 0.6)), seed=int(o.get("seed", seed * 1000 + i))))
    names = {o.name for o in objects}
    sources = []
    for i, s in enumerate(doc.get("source", [])):
        where = f"{origin}: source[{i}]"
        signal = s.get("signal", "speech")
        if signal not in _SIGNALS:
            raise ScenarioError(f"{where}.signal = {signal!r}; allowed: "
                                f"{', '.join(sorted(_SIGNALS))}")
        attached = s.get("attached_to")
        if attached is not None and attached not in names:
            raise ScenarioError(f"{where}.attached_to = {attached!r} names no object; objects: "
                                f"{', '.join(sorted(names)) or 'none'}")
        pos = np.zeros(3) if attached else _position(where, s)
        active = tuple((float(a), float(b)) for a, b in s.get("active", []))
        if any(b <= a for a, b in active):
            raise ScenarioError(f"{where}.active: each interval must be [start, end] with "
                                f"end > start, got {s.get('active')}")
        sources.append(SoundSource(
            name=s.get("name", f"source{i}"), position=pos, signal=signal,
            level_db=float(s.get("level_db", 65.0)), active=active, attached_to=attached,
            offset=_vec(f"{where}.offset", s.get("offset", [0, 0, 0])),
            frequency=float(s.get("frequency", 1000.0)), seed=int(s.get("seed", seed * 1000 + i))))
    return Scenario(name=head.get("name", Path(origin).stem), description=head.get(
        "description", ""), duration=float(head.get("duration", 30.0)), seed=seed,
        pan0=math.radians(float(head.get("pan", 0.0))),
        tilt0=math.radians(float(head.get("tilt", 0.0))),
        objects=tuple(objects), sources=tuple(sources), source_path=origin,
        cameras=_camera_responses(origin, doc))
