"""The rig file: TOML → frozen, validated dataclasses.

Every key is documented in ``rig.example.toml`` (shipped beside this module; printed by
``impep-run --example-config``). Angles are degrees in the file (keys ending in ``_deg``) and
radians in the dataclasses; lengths are metres. A bad file raises one :class:`ConfigError`
naming the file, the key, the value and what is allowed; an unknown key is an error too, so
a typo never silently falls back to a default.

    >>> rig = load_rig("rig.toml")          # or RigConfig() for the simulated rig's defaults
    >>> rig.bvm.dtheta                        # radians
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import MISSING, dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import Any, Callable


class ConfigError(ValueError):
    """A rig file that cannot be used. The message is the one line to show the user."""


# --------------------------------------------------------------------------------------------
# Field helpers: the TOML key, the unit conversion and the check live in the field's metadata.

Check = tuple[Callable[[Any], bool], str]


def _f(default: Any, *, deg: bool = False, check: Check | None = None, doc: str = "",
       key: str | None = None) -> Any:
    meta = {"deg": deg, "check": check, "doc": doc, "key": key}
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


def _positive() -> Check:
    return (lambda v: v > 0, "a number > 0")


def _url() -> Check:
    return (lambda v: isinstance(v, str) and len(v) > 0,
            "a device path (/dev/ttyUSB0), a pyserial URL (socket://host:port) or fake://")


def _sign() -> Check:
    return (lambda v: v in (1, -1), "1 or -1")


def _vec3() -> Check:
    return (lambda v: isinstance(v, (list, tuple)) and len(v) == 3
            and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v),
            "a list of 3 numbers")


def _prob() -> Check:
    return (lambda v: 0 < v < 1, "a probability strictly between 0 and 1")


# --------------------------------------------------------------------------------------------
# Sections


@dataclass(frozen=True)
class DevicesConfig:
    """Where the four devices are."""
    ptu: str = _f("fake://", check=_url(), doc="pan-tilt unit")
    imu: str = _f("fake://", check=_url(), doc="Xsens MTi")
    audio: str = _f("fake://", check=_url(), doc="Edirol FA-66 (PortAudio name) or fake://")
    stereo: str = _f("fake://", check=_url(),
                     doc="dc1394://GUID, opencv://INDEX, replay://DIR or fake://")
    scenario: str = _f("two_speakers", doc="scenario of the simulated rig")
    max_outage: float = _f(60.0, check=_positive(), key="max_outage_s",
                           doc="seconds a device may be away (unplugged, restarting) while "
                               "its driver keeps reconnecting; then it gives up")
    retry_max: float = _f(0.5, check=(lambda v: 0 < v <= 10, "]0, 10] s"), key="retry_max_s",
                          doc="the longest back-off between reconnection attempts: a device "
                              "is found again within about this of its port returning")


@dataclass(frozen=True)
class PtuConfig:
    baudrate: int = _f(9600, check=(lambda v: v in (600, 1200, 2400, 4800, 9600, 19200, 38400,
                                                    57600, 115200), "a standard baud rate"))
    timeout: float = _f(2.0, check=_positive(), doc="seconds to wait for any reply")
    pan_sign: int = _f(1, check=_sign(), doc="1 if the unit's positive pan turns left")
    tilt_sign: int = _f(1, check=_sign(), doc="1 if the unit's positive tilt looks up")
    speed: float = _f(math.radians(60.0), deg=True, check=_positive(), key="speed_deg_s")
    clamp: bool = _f(True, doc="clamp targets to the limits (false: refuse them)")


@dataclass(frozen=True)
class ImuConfig:
    baudrate: int = _f(0, check=(lambda v: v == 0 or v in (9600, 19200, 38400, 57600, 115200,
                                                           230400, 460800, 921600),
                                 "0 (detect) or a standard Xsens baud rate"))
    rate_hz: float = _f(100.0, check=(lambda v: 0 < v <= 512, "a rate in ]0, 512] Hz"))
    stopbits: int = _f(1, check=(lambda v: v in (1, 2), "1, or 2 for units made before 2008"))
    timeout: float = _f(1.0, check=_positive())


@dataclass(frozen=True)
class HeadConfig:
    """Sensor placement on the head, metres in {E} (X left, Y up, Z forward)."""
    baseline: float = _f(0.30, check=_positive(), key="baseline_m")
    tilt_axis_to_eyes: list = _f([0.0, 0.10, 0.05], check=_vec3(), key="tilt_axis_to_eyes_m")
    mic_left: list = _f([0.075, 0.02, -0.03], check=_vec3(), key="mic_left_m")
    mic_right: list = _f([-0.075, 0.02, -0.03], check=_vec3(), key="mic_right_m")
    imu_position: list = _f([0.0, 0.05, -0.05], check=_vec3(), key="imu_position_m")


@dataclass(frozen=True)
class CameraConfig:
    width: int = _f(640, check=(lambda v: 16 <= v <= 8192, "16..8192 pixels"))
    height: int = _f(480, check=(lambda v: 16 <= v <= 8192, "16..8192 pixels"))
    fps: float = _f(15.0, check=(lambda v: 0 < v <= 240, "]0, 240] frames/s"))
    focal_px: float = _f(700.0, check=_positive(), doc="nominal focal length of the fake")
    pair_tolerance: float = _f(0.005, check=_positive(), doc="seconds between paired frames")
    calibration: str = _f("", doc="stereo calibration YAML written by impep-calibrate stereo")
    matcher: str = _f("c2f", check=(lambda v: v in ("c2f", "coarse"), "c2f or coarse"),
                      doc="the stereo matcher (docs/vision.md): c2f, coarse-to-fine to full "
                          "resolution; coarse, SGBM at half size")


@dataclass(frozen=True)
class AudioConfig:
    samplerate: int = _f(44100, check=(lambda v: v in (44100, 48000), "44100 or 48000"))
    block: int = _f(2048, check=(lambda v: 64 <= v <= 65536, "64..65536 frames"))
    channels_in: list = _f([0, 1], check=(lambda v: isinstance(v, list) and len(v) == 2,
                                          "two input channel indices [left, right]"))
    calibration: str = _f("", doc="binaural cue table written by impep-calibrate binaural")


def _is_motion_prior(v: Any) -> bool:
    """Probabilities (finite, >= 0) summing to 1 (the rest motion's > 0: a cross-check)."""
    return (isinstance(v, list) and len(v) >= 1
            and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                    and math.isfinite(x) and x >= 0 for x in v)
            and abs(sum(v) - 1.0) <= 1e-6)


@dataclass(frozen=True)
class BvmConfig:
    """The log-spherical grid and its filter (docs/design.md; Ferreira et al. 2011 Fig. 16)."""
    n: int = _f(10, check=(lambda v: isinstance(v, int) and v >= 1, "an integer >= 1"))
    rho_min: float = _f(1.0, check=_positive(), key="rho_min_m")
    rho_max: float = _f(2.5, check=_positive(), key="rho_max_m")
    dtheta: float = _f(math.radians(1.0), deg=True, check=_positive(), key="dtheta_deg")
    dphi: float = _f(math.radians(2.0), deg=True, check=_positive(), key="dphi_deg")
    theta_min: float = _f(-math.pi, deg=True, key="theta_min_deg")
    theta_max: float = _f(math.pi, deg=True, key="theta_max_deg")
    phi_min: float = _f(-math.pi / 2, deg=True, key="phi_min_deg")
    phi_max: float = _f(math.pi / 2, deg=True, key="phi_max_deg")
    motions: int = _f(27, check=(lambda v: v in (1, 7, 9, 27), "1, 7, 9 or 27"))
    model: str = _f("memory", check=(lambda v: v in ("memory", "uniform"),
                                     "memory or uniform"),
                    doc="memory: free space and static objects stay in their cells and only "
                        "moving occupancy travels (docs/bvm.md); uniform: every cell's "
                        "content moves with a uniform motion prior (forgets in about a "
                        "second)")
    memory: float = _f(30.0, check=(lambda v: v > 0, "a number of seconds > 0"),
                       key="memory_s",
                       doc="memory model: time constant with which a cell with no evidence "
                           "relaxes towards P(O=1) = 0.5")
    motion_prior: list = _f([0.9, 0.1], check=(_is_motion_prior, "probabilities >= 0 summing "
                                                "to 1 with P(rest) > 0: [P(rest), P(moving)], "
                                                "or one per motion"),
                            doc="memory model: prior of a new occupancy's motion, [P(rest), "
                                "P(moving)] (the moving share spread evenly over the motions "
                                "other than rest), or one probability per motion")
    epsilon: float = _f(0.01, check=_prob(), doc="uniform model: occupancy transition "
                                                "P(o | o') off-diagonal per step (the memory "
                                                "model's follows from memory_s)")
    motion_mix: float = _f(0.01, check=(lambda v: 0 <= v < 1, "in [0, 1["),
                           doc="share of a moving cell's motion redrawn from the prior each "
                               "step")
    prior_occupancy: float = _f(0.1, check=_prob())
    threshold: float = _f(0.75, check=_prob(), doc="P(O=1) above which a cell is reported")
    audio_ceiling: float = _f(0.45, check=_prob(),
                              doc="audition adds evidence only to cells below this P(O=1): "
                                  "a voice alone never confirms a cell, vision must")


@dataclass(frozen=True)
class InertialConfig:
    n_particles: int = _f(3072, check=(lambda v: isinstance(v, int) and v >= 16, ">= 16"))
    seed: int = _f(0)


@dataclass(frozen=True)
class StereoCalibrationConfig:
    board_cols: int = _f(9, check=(lambda v: isinstance(v, int) and v >= 3, ">= 3 inner corners"))
    board_rows: int = _f(6, check=(lambda v: isinstance(v, int) and v >= 3, ">= 3 inner corners"))
    square: float = _f(0.04, check=_positive(), key="square_m")
    views: int = _f(20, check=(lambda v: isinstance(v, int) and v >= 3, ">= 3"))


@dataclass(frozen=True)
class BinauralCalibrationConfig:
    """The sweep's plan (Pinho et al., CogSys 2008: 2 × 45 × 6 × 20)."""
    distances: list = _f([0.32, 3.2], key="distances_m",
                         check=(lambda v: isinstance(v, list) and len(v) >= 1
                                and all(isinstance(x, (int, float)) and x > 0 for x in v),
                                "a list of distances > 0 m"))
    azimuth_step: float = _f(math.radians(2.0), deg=True, check=_positive(),
                             key="azimuth_step_deg")
    azimuth_count: int = _f(45, check=(lambda v: isinstance(v, int) and v >= 1, ">= 1"))
    elevation_step: float = _f(math.radians(10.0), deg=True, check=_positive(),
                               key="elevation_step_deg")
    elevation_count: int = _f(6, check=(lambda v: isinstance(v, int) and v >= 1, ">= 1"))
    repetitions: int = _f(20, check=(lambda v: isinstance(v, int) and v >= 2, ">= 2"))
    stimulus: float = _f(1.0, check=_positive(), key="stimulus_s")
    pause: float = _f(1.0, check=(lambda v: v >= 0, ">= 0 s"), key="pause_s")
    settle: float = _f(0.3, check=(lambda v: v >= 0, ">= 0 s"), key="settle_s")
    stimulus_type: str = _f("noise", check=(lambda v: v in ("noise", "sweep"),
                                            "noise or sweep"),
                            doc="noise: broadband noise (Pinho et al.); sweep: an exponential "
                                "sine sweep (Farina 2000), which also gives each measurement's "
                                "impulse response (impep-calibrate binaural --sofa)")
    room: str = _f("", doc="the room the sweep is measured in, as the SOFA file describes "
                           "it (empty: free field; the fake: its scenario's [room])")
    hrir_window: float = _f(math.nan, key="hrir_window_s",
                            check=(lambda v: math.isnan(v) or v >= 0,
                                   "a time >= 0 s after the direct sound (0: the whole "
                                   "response; nan: decided from the room)"),
                            doc="--sofa: keep each response up to this long after its direct "
                                "sound's onset, fading out over the last 0.5 ms, so a sweep "
                                "measured in a room gives the head's free-field response; 0: "
                                "the whole response; nan (the default): up to the room's "
                                "first reflection where the room is known (the fake's "
                                "scenario), else the whole response")


@dataclass(frozen=True)
class RuntimeConfig:
    rate_hz: float = _f(10.0, check=(lambda v: 0 < v <= 100, "]0, 100] Hz"))
    depth_thread: bool = _f(True, doc="stereo depth on its own thread, overlapping the map "
                                      "update (the visual evidence one step late); false: "
                                      "the depth of the step's own frame, in the step")
    split_cores: str = _f("auto", check=(lambda v: v in ("auto", "always", "never"),
                                         "auto, always or never"),
                          doc="with depth_thread: the loop thread and the depth thread each "
                              "run their parallel kernels and OpenCV on half of the cores "
                              "(one each on two) instead of both on all of them, contending; "
                              "auto: when the loop runs as fast as it can (--speed max), "
                              "where throughput counts, not in real time, where the loop's "
                              "step is shorter on all the cores")
    late_start: float = _f(0.5, check=(lambda v: 0 <= v < 1, "[0, 1[ of a step period"),
                           doc="in real time, how late a step may start, as a fraction of "
                               "the step period, and still take its slot; a step later "
                               "than that skips to the next slot it can make (0: any "
                               "overrun skips a slot)")
    depth_wait: float = _f(0.3, check=(lambda v: 0 <= v <= 1, "[0, 1] of a step period"),
                           doc="with depth_thread, in real time: how long after its slot's "
                               "time a step may wait for the depth thread's evidence, as a "
                               "fraction of the step period; after that the step's frame is "
                               "left out and the map only turns with the head")
    ptu_outage: float = _f(10.0, check=_positive(), key="ptu_outage_s",
                           doc="seconds the live loop waits, the head still, for a PTU that "
                               "went away (no gaze command meanwhile) before it stops")


@dataclass(frozen=True)
class RigConfig:
    devices: DevicesConfig = field(default_factory=DevicesConfig)
    ptu: PtuConfig = field(default_factory=PtuConfig)
    imu: ImuConfig = field(default_factory=ImuConfig)
    head: HeadConfig = field(default_factory=HeadConfig)
    cameras: CameraConfig = field(default_factory=CameraConfig)
    audio: AudioConfig = field(default_factory=AudioConfig)
    bvm: BvmConfig = field(default_factory=BvmConfig)
    inertial: InertialConfig = field(default_factory=InertialConfig)
    stereo_calibration: StereoCalibrationConfig = field(default_factory=StereoCalibrationConfig)
    binaural_calibration: BinauralCalibrationConfig = field(
        default_factory=BinauralCalibrationConfig)
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    source: str = "<defaults>"

    def head_geometry(self):
        """The :class:`impep.geometry.HeadGeometry` this file describes."""
        import numpy as np

        from impep.geometry import HeadGeometry
        h = self.head
        return HeadGeometry(tilt_axis_to_eyes=np.array(h.tilt_axis_to_eyes, float),
                            baseline=h.baseline, mic_left=np.array(h.mic_left, float),
                            mic_right=np.array(h.mic_right, float),
                            imu_position=np.array(h.imu_position, float))


# --------------------------------------------------------------------------------------------
# Loading


def _key(f) -> str:
    return f.metadata.get("key") or f.name


def _fmt(v: Any) -> str:
    return repr(v) if isinstance(v, str) else str(v).lower() if isinstance(v, bool) else str(v)


def _section(cls: type, table: Any, origin: str, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{origin}: [{where}] must be a table, got {_fmt(table)}")
    by_key = {_key(f): f for f in fields(cls)}
    values: dict[str, Any] = {}
    for k, v in table.items():
        f = by_key.get(k)
        if f is None:
            raise ConfigError(f"{origin}: unknown key {where}.{k}; keys of [{where}] are "
                              f"{', '.join(sorted(by_key))}")
        default = f.default if f.default is not MISSING else f.default_factory()
        # type: follow the default's type; ints are accepted where floats are expected
        if isinstance(default, bool):
            ok = isinstance(v, bool)
        elif isinstance(default, int):
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif isinstance(default, float):
            # nan only where it is the default: "not set", e.g. decided from the room
            ok = (isinstance(v, (int, float)) and not isinstance(v, bool)
                  and (math.isfinite(v) or (math.isnan(default) and math.isnan(v))))
        elif isinstance(default, str):
            ok = isinstance(v, str)
        elif isinstance(default, list):
            ok = isinstance(v, list)
        else:
            ok = True
        want = type(default).__name__.replace("str", "string").replace("float", "number")
        if not ok:
            raise ConfigError(f"{origin}: {where}.{k} = {_fmt(v)} must be a {want}")
        check = f.metadata.get("check")
        if check is not None and not check[0](v):
            raise ConfigError(f"{origin}: {where}.{k} = {_fmt(v)} is not allowed; expected "
                              f"{check[1]}")
        if f.metadata.get("deg"):
            v = math.radians(v)
        elif isinstance(default, float):
            v = float(v)
        values[f.name] = v
    return cls(**values)


def _cross_checks(rig: RigConfig, origin: str) -> None:
    b = rig.bvm
    from impep.bvm.filter import motion_prior_array, motion_set   # numpy only, no numba
    try:
        motion_prior_array(b.motion_prior, motion_set(b.motions))
    except ValueError as exc:
        raise ConfigError(f"{origin}: bvm.{exc} (bvm.motions = {b.motions})") from None
    if not b.rho_max > b.rho_min:
        raise ConfigError(f"{origin}: bvm.rho_max_m = {b.rho_max} must be greater than "
                          f"bvm.rho_min_m = {b.rho_min}")
    for lo, hi, name, bound in ((b.theta_min, b.theta_max, "theta", math.pi),
                                (b.phi_min, b.phi_max, "phi", math.pi / 2)):
        if not (-bound - 1e-9 <= lo < hi <= bound + 1e-9):
            raise ConfigError(
                f"{origin}: bvm.{name}_min_deg/{name}_max_deg = {math.degrees(lo):g}/"
                f"{math.degrees(hi):g} must satisfy -{math.degrees(bound):g} <= min < max <= "
                f"{math.degrees(bound):g}")
    for span, step, name in ((b.theta_max - b.theta_min, b.dtheta, "dtheta_deg"),
                             (b.phi_max - b.phi_min, b.dphi, "dphi_deg")):
        cells = span / step
        if abs(cells - round(cells)) > 1e-6:
            raise ConfigError(f"{origin}: bvm.{name} = {math.degrees(step):g} must divide the "
                              f"range ({math.degrees(span):g} deg) into whole cells")


def load_rig(path: str | Path) -> RigConfig:
    """Read and validate a rig file. Raises :class:`ConfigError` with one line to show."""
    p = Path(path)
    origin = str(p)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{origin}: no such rig file (see rig.example.toml: "
                          f"impep-run --example-config)") from None
    except IsADirectoryError:
        raise ConfigError(f"{origin}: is a directory; give the rig file (TOML)") from None
    except OSError as exc:
        raise ConfigError(f"{origin}: cannot read the rig file: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{origin}: not a rig file (binary, not UTF-8 TOML text); see "
                          f"impep-run --example-config") from None
    return parse_rig(text, origin)


def parse_rig(text: str, origin: str = "<string>") -> RigConfig:
    """Parse rig TOML text (see :func:`load_rig`)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{origin}: not valid TOML: {exc}") from None
    sections = {f.name: f for f in fields(RigConfig) if f.name != "source"}
    values: dict[str, Any] = {}
    for name, table in doc.items():
        if name not in sections:
            raise ConfigError(f"{origin}: unknown section [{name}]; sections are "
                              f"{', '.join(sections)}")
        values[name] = _section(sections[name].default_factory, table, origin, name)
    rig = RigConfig(**values, source=origin)
    _cross_checks(rig, origin)
    return rig


def example_rig_text() -> str:
    """The documented example rig file shipped with the package."""
    return (resources.files("impep") / "rig.example.toml").read_text()


def documented_keys(text: str | None = None) -> set[str]:
    """``section.key`` names present in the example file (a test checks that every key of
    every section is documented there)."""
    doc = tomllib.loads(text if text is not None else example_rig_text())
    return {f"{s}.{k}" for s, t in doc.items() for k in t}


def all_keys() -> set[str]:
    """``section.key`` for every key the loader accepts."""
    out = set()
    for f in fields(RigConfig):
        if f.name == "source":
            continue
        cls = f.default_factory
        assert is_dataclass(cls)
        out |= {f"{f.name}.{_key(g)}" for g in fields(cls)}
    return out


def with_devices(rig: RigConfig, **urls: str) -> RigConfig:
    """A copy of ``rig`` with some device URLs replaced (``with_devices(rig, ptu=...)``)."""
    return replace(rig, devices=replace(rig.devices, **urls))
