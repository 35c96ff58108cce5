"""``impep-run --bag DIR``: every device stream as a ROS 2 bag (optional extra ``bag``).

The directory is a rosbag2 bag: ``metadata.yaml`` and one MCAP file (``impep_0.mcap``), ROS 2
message encoding ``cdr``, written with the ``mcap`` and ``mcap-ros2-support`` libraries. Each
message's log time is the device's own capture time (the clock of the run: the simulated
clock on the fake rig, the host's monotonic clock on a real one) and its header stamp the
host's arrival time, both on that clock (not the epoch). Topics (see ``docs/recording.md``):

=============================  ===================================  =============================
topic                          type                                 what
=============================  ===================================  =============================
/impep/left/image_raw          sensor_msgs/msg/Image                left camera, mono8 or bgr8
/impep/right/image_raw         sensor_msgs/msg/Image                right camera
/impep/left/camera_info        sensor_msgs/msg/CameraInfo           the stereo rig's left camera
/impep/right/camera_info       sensor_msgs/msg/CameraInfo           … right camera
/impep/imu                     sensor_msgs/msg/Imu                  each inertial sample
/impep/imu/attitude            geometry_msgs/msg/QuaternionStamped  the particle filter's mean
/impep/ptu                     sensor_msgs/msg/JointState           pan, tilt: each measurement
/impep/ptu/command             sensor_msgs/msg/JointState           each gaze command sent
/impep/audio                   impep_msgs/msg/AudioBlock            each block of both mics
/impep/cues                    impep_msgs/msg/BinauralCues          each cue vector
/impep/map/occupied            sensor_msgs/msg/PointCloud2          cells above the threshold
/tf, /tf_static                tf2_msgs/msg/TFMessage               the head's frames
=============================  ===================================  =============================

The recording never slows the loop: :meth:`BagRecorder.tap` only puts the item on a bounded
queue (dropping it, counted, when the queue is full); a writer thread converts and writes.
Chunks are finished at least every ``flush_s`` seconds and written unbuffered, so a run killed
with SIGKILL leaves a file readable up to its last complete chunk. The run's settings (the
rig file, the stereo rig, the devices' limits and rates) go in an MCAP metadata record
``impep`` at the start, so that :mod:`impep.drivers.bag` can replay the recording.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import shutil
import threading
import time
import tomllib
from collections import Counter
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from impep.geometry import HeadGeometry, Transform, head_rotation, quat_from_matrix
from impep.sched import DEVICE_NICE, HELPER_NICE, lower_priority

log = logging.getLogger("impep.bvm.live.bag")

BAG_FILE = "impep_0.mcap"
META_RECORD = "impep"          # the MCAP metadata record of the run's settings
END_RECORD = "impep.end"       # … and of what the recorder counted, at the end
FORMAT = 1
#: how long (s on the run's clock) the frame writer leaves a frame whose pixels are not there
#: yet (a simulated frame renders on first read) to the loop, which takes the newest frame
#: within a step or two: rendering it here first made the depth thread wait on this
#: low-priority thread (a priority inversion); the frames the loop skips are rendered after
PIXELS_WAIT_S = 0.3

#: tap kind -> (topic, ROS 2 type)
TOPICS: dict[str, tuple[str, str]] = {
    "left": ("/impep/left/image_raw", "sensor_msgs/msg/Image"),
    "right": ("/impep/right/image_raw", "sensor_msgs/msg/Image"),
    "left_info": ("/impep/left/camera_info", "sensor_msgs/msg/CameraInfo"),
    "right_info": ("/impep/right/camera_info", "sensor_msgs/msg/CameraInfo"),
    "imu": ("/impep/imu", "sensor_msgs/msg/Imu"),
    "attitude": ("/impep/imu/attitude", "geometry_msgs/msg/QuaternionStamped"),
    "ptu": ("/impep/ptu", "sensor_msgs/msg/JointState"),
    "ptu_command": ("/impep/ptu/command", "sensor_msgs/msg/JointState"),
    "audio": ("/impep/audio", "impep_msgs/msg/AudioBlock"),
    "cues": ("/impep/cues", "impep_msgs/msg/BinauralCues"),
    "map": ("/impep/map/occupied", "sensor_msgs/msg/PointCloud2"),
    "tf": ("/tf", "tf2_msgs/msg/TFMessage"),
    "tf_static": ("/tf_static", "tf2_msgs/msg/TFMessage"),
}

#: the head's frames on /tf and /tf_static
FRAMES = {"base": "impep_base", "PT": "impep_pt", "E": "impep_head", "map": "impep_map",
          "C1": "impep_left_camera", "C2": "impep_right_camera", "M1": "impep_left_mic",
          "M2": "impep_right_mic", "I": "impep_imu"}

#: {base} (ROS REP 103: x forward, y left, z up) <- {PT} (X left, Y up, Z forward)
R_BASE_PT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

# --------------------------------------------------------------------------------------------
# Message definitions (ROS 2 .msg text, as the ros2msg schema encoding embeds them)

_MSG = {
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/Quaternion": "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    "geometry_msgs/QuaternionStamped": "std_msgs/Header header\n"
                                       "geometry_msgs/Quaternion quaternion\n",
    "geometry_msgs/Transform": "geometry_msgs/Vector3 translation\n"
                               "geometry_msgs/Quaternion rotation\n",
    "geometry_msgs/TransformStamped": "std_msgs/Header header\nstring child_frame_id\n"
                                      "geometry_msgs/Transform transform\n",
    "tf2_msgs/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
    "sensor_msgs/Image": "std_msgs/Header header\nuint32 height\nuint32 width\n"
                         "string encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
    "sensor_msgs/RegionOfInterest": "uint32 x_offset\nuint32 y_offset\nuint32 height\n"
                                    "uint32 width\nbool do_rectify\n",
    "sensor_msgs/CameraInfo": "std_msgs/Header header\nuint32 height\nuint32 width\n"
                              "string distortion_model\nfloat64[] d\nfloat64[9] k\n"
                              "float64[9] r\nfloat64[12] p\nuint32 binning_x\n"
                              "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n",
    "sensor_msgs/Imu": "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
                       "float64[9] orientation_covariance\n"
                       "geometry_msgs/Vector3 angular_velocity\n"
                       "float64[9] angular_velocity_covariance\n"
                       "geometry_msgs/Vector3 linear_acceleration\n"
                       "float64[9] linear_acceleration_covariance\n",
    "sensor_msgs/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
                              "float64[] velocity\nfloat64[] effort\n",
    "sensor_msgs/PointField": "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
                              "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\n"
                              "uint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\n"
                              "uint32 count\n",
    "sensor_msgs/PointCloud2": "std_msgs/Header header\nuint32 height\nuint32 width\n"
                               "sensor_msgs/PointField[] fields\nbool is_bigendian\n"
                               "uint32 point_step\nuint32 row_step\nuint8[] data\n"
                               "bool is_dense\n",
    # impep's own: the two microphones' samples, as bytes (a float32[] field would be
    # serialised element by element)
    "impep_msgs/AudioBlock": (
        "# A block of the binaural microphones: frames x channels samples, interleaved.\n"
        "# header.stamp: the host's arrival time; the bag's log time: the first frame's\n"
        "# capture time.\n"
        "string ENCODING_F32LE=float32le\n"
        "std_msgs/Header header\n"
        "float64 sample_rate        # Hz\n"
        "uint32 channels            # 2: left, right\n"
        "uint32 frames              # frames in this block\n"
        "string encoding            # float32le: IEEE 754 binary32, little-endian, L R L R\n"
        "uint8[] data               # frames * channels * 4 bytes, full scale +-1\n"),
    "impep_msgs/BinauralCues": (
        "# The binaural cues of one buffer (impep.audition.BinauralCues): the ITD by\n"
        "# GCC-PHAT and the ILD per cochlear channel. Log time: the buffer's first frame.\n"
        "std_msgs/Header header\n"
        "float64 itd                # s, left minus right arrival; NaN when not active\n"
        "float64 itd_peak           # GCC-PHAT peak height, [0, 1]\n"
        "float64 level_db           # buffer level, dB re full scale\n"
        "bool active                # a source was heard\n"
        "float64[] ild              # dB per channel, left minus right\n"
        "float64[] centre_freqs     # Hz\n"
        "float64[] coherence        # interaural coherence per channel, [0, 1]\n"),
}

_SEP = "=" * 80 + "\n"


def _deps(name: str, seen: list[str]) -> None:
    for line in _MSG[name].splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line.split()[-1] or len(line.split()) < 2:
            continue
        t = line.split()[0].split("[", 1)[0]
        if "/" in t and t not in seen:
            seen.append(t)
            _deps(t, seen)


def msgdef(ros_type: str) -> str:
    """The ros2msg schema text of ``pkg/msg/Type``: its definition, then each type it uses
    after a ``MSG: pkg/Type`` line."""
    name = ros_type.replace("/msg/", "/")
    seen: list[str] = []
    _deps(name, seen)
    return _MSG[name] + "".join(f"{_SEP}MSG: {d}\n{_MSG[d]}" for d in seen)


# --------------------------------------------------------------------------------------------
# Conversions


def ns(t: float) -> int:
    """Seconds on the run's clock -> integer nanoseconds (a bag's time unit)."""
    return int(round(float(t) * 1e9))


def _stamp(t: float) -> dict:
    n = max(0, ns(t))
    return {"sec": n // 1_000_000_000, "nanosec": n % 1_000_000_000}


def _header(t: float, frame: str) -> dict:
    return {"stamp": _stamp(t), "frame_id": frame}


def _quat(R: np.ndarray) -> dict:
    w, x, y, z = quat_from_matrix(R)
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def _transform(t: float, parent: str, child: str, T: Transform) -> dict:
    tx, ty, tz = (float(v) for v in T.t)
    return {"header": _header(t, parent), "child_frame_id": child,
            "transform": {"translation": {"x": tx, "y": ty, "z": tz}, "rotation": _quat(T.R)}}


def image_msg(t_arrival: float, frame_id: str, img: np.ndarray) -> dict:
    img = np.ascontiguousarray(img, dtype=np.uint8)
    if img.ndim == 2:
        enc, ch = "mono8", 1
    elif img.ndim == 3 and img.shape[2] == 3:
        enc, ch = "bgr8", 3
    else:
        raise ValueError(f"an image must be (H, W) mono or (H, W, 3) BGR, got {img.shape}")
    h, w = img.shape[:2]
    return {"header": _header(t_arrival, frame_id), "height": h, "width": w, "encoding": enc,
            "is_bigendian": 0, "step": w * ch, "data": img.tobytes()}


def camera_info_msgs(stereo_rig) -> tuple[dict, dict]:
    """(left, right) CameraInfo of a :class:`impep.vision.StereoRig` (stamps set later):
    the raw cameras' K, D, R, P when calibrated, else the rectified pair's pinhole."""
    r = stereo_rig
    out = []
    for side in (1, 2):
        K, D, R, P = (getattr(r, f"{m}{side}") for m in "KDRP")
        if K is None:
            f, cy = float(r.focal_px), float(r.cy)
            cx = float(r.cx) + (float(r.doff) if side == 2 else 0.0)
            K = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])
            D, R = np.zeros(5), np.eye(3)
            tx = 0.0 if side == 1 else -f * float(r.baseline_m)
            P = np.array([[f, 0, cx, tx], [0, f, cy, 0], [0, 0, 1.0, 0]])
        out.append({"height": int(r.height), "width": int(r.width),
                    "distortion_model": "plumb_bob",
                    "d": [float(v) for v in np.ravel(D)],
                    "k": [float(v) for v in np.ravel(K)], "r": [float(v) for v in np.ravel(R)],
                    "p": [float(v) for v in np.ravel(P)], "binning_x": 0, "binning_y": 0,
                    "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0,
                            "do_rectify": False}})
    return out[0], out[1]


def stereo_rig_dict(stereo_rig) -> dict | None:
    """The rig's fields as JSON-able values (arrays as nested lists: float64 repr is exact)."""
    if stereo_rig is None:
        return None
    out = {}
    for f in fields(stereo_rig):
        if f.name.startswith("_"):
            continue
        v = getattr(stereo_rig, f.name)
        out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
    return out


def _points_msg(t: float, pts: np.ndarray, p: np.ndarray) -> dict:
    data = np.empty(len(p), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("p", "<f4")])
    data["x"], data["y"], data["z"], data["p"] = pts[:, 0], pts[:, 1], pts[:, 2], p
    fields_ = [{"name": n, "offset": 4 * i, "datatype": 7, "count": 1}
               for i, n in enumerate(("x", "y", "z", "p_occupied"))]
    return {"header": _header(t, FRAMES["map"]), "height": 1, "width": len(p),
            "fields": fields_, "is_bigendian": False, "point_step": 16,
            "row_step": 16 * len(p), "data": data.tobytes(), "is_dense": True}


# --------------------------------------------------------------------------------------------
# The rig file a replay runs with


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)                 # a TOML basic string is a JSON string
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"cannot write {v!r} to a rig file")


def dump_toml(doc: dict) -> str:
    """A rig file's tables (one level of tables of scalars and lists) as TOML text."""
    lines = []
    for name, table in doc.items():
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        lines.append("")
    return "\n".join(lines)


def replay_rig_text(rig, bag_dir: Path, cue_table: str | None) -> str:
    """The rig file that replays ``bag_dir``: the recorded run's own keys, as written in its
    rig file (the numbers exactly as given), with every device ``bag://DIR`` and the cue
    table the run used."""
    doc: dict[str, dict] = {}
    src = getattr(rig, "source", "<defaults>")
    if src and not src.startswith("<") and Path(src).is_file():
        doc = {k: dict(v) for k, v in tomllib.loads(Path(src).read_text()).items()}
    url = f"bag://{bag_dir.resolve()}"
    doc["devices"] = {k: v for k, v in doc.get("devices", {}).items() if k == "scenario"}
    doc["devices"].update(ptu=url, imu=url, audio=url, stereo=url)
    doc.setdefault("cameras", {})["calibration"] = ""    # the recording's own rig
    if cue_table:
        doc.setdefault("audio", {})["calibration"] = cue_table
    return ("# written by impep-run --bag: replay with impep-run --config THIS_FILE "
            "[--speed max]\n" + dump_toml(doc))


# --------------------------------------------------------------------------------------------
# The recorder


class _Unbuffered:
    """A file every write of which goes to the OS at once (mcap's Writer would put a raw
    file behind a buffer)."""

    def __init__(self, raw) -> None:
        self._raw = raw

    def write(self, data) -> int:
        view = memoryview(data)
        while view.nbytes:
            n = self._raw.write(view)
            view = view[n:]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        pass

    def close(self) -> None:
        self._raw.close()


class BagUnavailable(RuntimeError):
    """mcap or mcap-ros2-support is not installed, or the directory cannot be written."""


@dataclass
class BagCounts:
    """What the recorder took and wrote, per tap kind."""

    tapped: Counter = field(default_factory=Counter)
    written: Counter = field(default_factory=Counter)
    dropped: Counter = field(default_factory=Counter)     # queue full: never written
    failed: Counter = field(default_factory=Counter)      # could not be converted


class BagRecorder:
    """Writes a rosbag2 directory from the items the loop's readers hand to :meth:`tap`.

    Parameters
    ----------
    path : the bag directory (created; must not hold a bag already).
    clock : the run's clock (arrival times are read from it).
    rig : :class:`impep.config.RigConfig` of the run (its rig file goes into the replay file).
    stereo_rig : :class:`impep.vision.StereoRig` (CameraInfo, and the replay's true rig).
    devices : ``{"ptu": ..., "stereo": ..., "audio": ..., "imu": ...}`` opened devices whose
        limits and rates a replay needs.
    grid, threshold : the map's grid and the occupancy threshold of /impep/map/occupied.
    cue_table : path of the binaural cue table the run uses (copied beside the bag).
    queue_size, frame_queue : items (frames) waiting for the writers before taps are dropped.
        Frames have a queue and a writer thread of their own (a simulated frame is rendered
        when first read, by the writer if the loop skipped it), so that a backlog of frames
        never holds up nor pushes out the samples, blocks and steps.
    chunk_size : bytes per MCAP chunk; flush_s: a chunk is finished at least this often (s).
    """

    def __init__(self, path: str | Path, *, clock, rig=None, stereo_rig=None,
                 devices: dict | None = None, grid=None, threshold: float = 0.75,
                 cue_table: str | None = None, scenario: str | None = None,
                 duration: float | None = None, queue_size: int = 4096,
                 frame_queue: int = 64, chunk_size: int = 1 << 20,
                 flush_s: float = 1.0) -> None:
        try:
            from mcap.writer import CompressionType
            from mcap_ros2.writer import Writer
        except ImportError:
            raise BagUnavailable("--bag needs mcap and mcap-ros2-support: pip install "
                                 "'impep[bag]'") from None
        self.path = Path(path)
        if (self.path / "metadata.yaml").exists() or (self.path / BAG_FILE).exists():
            raise BagUnavailable(f"--bag {self.path}: a bag is there already; give a new "
                                 f"directory")
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            # unbuffered: each finished chunk reaches the file at once (SIGKILL loses only
            # the chunk being filled)
            self._file = _Unbuffered(open(self.path / BAG_FILE, "wb", buffering=0))
        except OSError as exc:
            raise BagUnavailable(f"--bag {self.path}: cannot write there: "
                                 f"{exc.strerror}") from None
        self.clock = clock
        self.threshold = float(threshold)
        self.counts = BagCounts()
        self.flush_s = float(flush_s)
        self._writer = Writer(self._file, chunk_size=int(chunk_size),
                              compression=CompressionType.NONE)
        self._schemas = {ros: self._writer.register_msgdef(ros, msgdef(ros))
                         for ros in {t for _, t in TOPICS.values()}}
        self._topic_counts: Counter = Counter()
        self._t_first: int | None = None
        self._t_last: int | None = None
        self._geometry = rig.head_geometry() if rig is not None else HeadGeometry()
        self._xyz = None if grid is None else np.asarray(grid.to_cartesian(), np.float32)
        self._info = camera_info_msgs(stereo_rig) if stereo_rig is not None else None
        self._last_ptu: tuple[float, float, float] | None = None
        self.t_start = float(clock.now())
        table_copy = None
        if cue_table:
            table_copy = self.path / "cue_table.npz"
            shutil.copyfile(cue_table, table_copy)
        meta = {"format": FORMAT, "clock_start": self.t_start,
                "clock_rate": None if math.isinf(clock.rate) else clock.rate,
                "scenario": scenario, "duration": duration,
                "stereo_rig": stereo_rig_dict(stereo_rig),
                "devices": _device_facts(devices or {}), "threshold": self.threshold,
                "topics": {k: v[0] for k, v in TOPICS.items()}}
        self._writer.add_metadata(META_RECORD, {"json": json.dumps(meta)})
        self._write_metadata_yaml()
        if rig is not None:
            (self.path / "replay.toml").write_text(replay_rig_text(
                rig, self.path, str(table_copy.resolve()) if table_copy else None))
        self._lock = threading.Lock()          # one MCAP writer, two writer threads
        self._write_static(self.t_start)
        self._queues = {"frames": queue.Queue(maxsize=int(frame_queue)),
                        "items": queue.Queue(maxsize=int(queue_size))}
        self._closed = False
        self._abandon = threading.Event()      # close() ran out of time: count, do not write
        self._threads = [threading.Thread(target=self._run, args=(q,), name=f"bag-{name}",
                                          daemon=True) for name, q in self._queues.items()]
        for th in self._threads:
            th.start()

    # ------------------------------------------------------------------ from any thread
    def tap(self, kind: str, item: Any, wait: bool = False) -> None:
        """Hand one item of stream ``kind`` to the writer (never blocks): ``stereo``
        (StereoFrame), ``imu`` (ImuSample), ``audio`` (AudioBlock), ``cues`` (a list of
        BinauralCues), ``attitude`` ((t, InertialEstimate)), ``ptu`` and ``ptu_command``
        ((t, pan, tilt) rad), ``map`` ((t, occupancy (n, nθ, nφ), pan)). ``wait``: block
        while the queue is full instead of dropping (never from the loop's threads)."""
        if self._closed:
            return
        self.counts.tapped[kind] += 1
        try:    # ``wait``: an offline writer (a journal converted) may block instead
            self._queues["frames" if kind == "stereo" else "items"].put(
                (kind, float(self.clock.now()), item), block=wait)
        except queue.Full:
            self.counts.dropped[kind] += 1

    # ------------------------------------------------------------------ the writer thread
    def _run(self, q: queue.Queue) -> None:
        # the writers yield the cores to the loop: they have their queue's slack, and the
        # frame writer renders the simulated frames the loop skipped (a simulated camera's cost)
        lower_priority(DEVICE_NICE if q is self._queues["frames"] else HELPER_NICE)
        last_flush = time.monotonic()
        pending = False
        while True:
            try:
                entry = q.get(timeout=0.2)
            except queue.Empty:
                if self._abandon.is_set():
                    break
                entry = None
            if entry is not None:
                if entry[0] == "__end__":
                    break
                kind, t_arrival, item = entry
                if self._abandon.is_set():
                    self.counts.dropped[kind] += 1
                    continue
                if kind == "stereo":
                    self._await_pixels(item, t_arrival)
                try:
                    self._write(kind, t_arrival, item)
                    self.counts.written[kind] += 1
                    pending = True
                except Exception as exc:    # one bad item must not end the recording
                    self.counts.failed[kind] += 1
                    if self.counts.failed[kind] == 1:
                        log.warning("bag: could not record a %s item: %s", kind, exc)
            if pending and time.monotonic() - last_flush >= self.flush_s:
                self._flush_chunk()
                last_flush, pending = time.monotonic(), False

    def _await_pixels(self, frame, t_arrival: float) -> None:
        """Wait (at most PIXELS_WAIT_S of the run's clock, or until closing) for the loop to
        read a frame's pixels first: see PIXELS_WAIT_S."""
        while (not frame.pixels_ready and not self._closed
               and self.clock.now() - t_arrival < PIXELS_WAIT_S):
            time.sleep(0.005)

    def _flush_chunk(self) -> None:
        # mcap's Writer.flush finishes the chunk being filled and writes it out
        inner = getattr(self._writer, "_writer", None)
        if inner is not None and hasattr(inner, "flush"):
            with self._lock:
                inner.flush()

    def _put(self, kind: str, msg: dict, t_log: float) -> None:
        topic, ros = TOPICS[kind]
        n = max(0, ns(t_log))
        with self._lock:
            self._writer.write_message(topic, self._schemas[ros], msg, log_time=n,
                                       publish_time=n, sequence=self._topic_counts[topic])
            self._topic_counts[topic] += 1
            self._t_first = n if self._t_first is None else min(self._t_first, n)
            self._t_last = n if self._t_last is None else max(self._t_last, n)

    def _write(self, kind: str, t_arrival: float, item: Any) -> None:
        # each message is made (a simulated frame rendered) before the writer's lock
        if kind == "stereo":
            t = float(item.t)
            for side, img in (("left", item.left), ("right", item.right)):
                self._put(side, image_msg(t_arrival, FRAMES["C1" if side == "left" else "C2"],
                                          img), t)
                if self._info is not None:
                    info = self._info[0 if side == "left" else 1]
                    self._put(f"{side}_info", {"header": _header(
                        t_arrival, FRAMES["C1" if side == "left" else "C2"]), **info}, t)
        elif kind == "imu":
            q = item.quat
            orient = ({"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}
                      if q is not None else {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0})
            oc = [0.0] * 9 if q is not None else [-1.0] + [0.0] * 8   # ROS: -1 = none
            acc, gyr = (np.asarray(v, float) for v in (item.acc, item.gyr))
            msg = {"header": _header(float(item.t), FRAMES["I"]), "orientation": orient,
                   "orientation_covariance": oc,
                   "angular_velocity": dict(zip("xyz", map(float, gyr))),
                   "angular_velocity_covariance": [0.0] * 9,
                   "linear_acceleration": dict(zip("xyz", map(float, acc))),
                   "linear_acceleration_covariance": [0.0] * 9}
            t_dev = item.t_device if item.t_device is not None else item.t
            self._put("imu", msg, float(t_dev))
        elif kind == "attitude":
            t, est = item
            w, x, y, z = (float(v) for v in est.quat)
            self._put("attitude", {"header": _header(t_arrival, FRAMES["I"]),
                                   "quaternion": {"x": x, "y": y, "z": z, "w": w}}, t)
        elif kind == "audio":
            data = np.ascontiguousarray(item.data, dtype="<f4")
            self._put("audio", {"header": _header(t_arrival, FRAMES["E"]),
                                "sample_rate": float(item.samplerate),
                                "channels": int(data.shape[1]), "frames": int(data.shape[0]),
                                "encoding": "float32le", "data": data.tobytes()},
                      float(item.t))
        elif kind == "cues":
            for c in item:
                self._put("cues", {"header": _header(t_arrival, FRAMES["E"]),
                                   "itd": float(c.tau), "itd_peak": float(c.tau_peak),
                                   "level_db": float(c.level_db), "active": bool(c.active),
                                   "ild": [float(v) for v in c.ild],
                                   "centre_freqs": [float(v) for v in c.centre_freqs],
                                   "coherence": [float(v) for v in c.coherence]}, float(c.t))
        elif kind in ("ptu", "ptu_command"):
            t, pan, tilt = (float(v) for v in item)
            vel: list[float] = []
            if kind == "ptu":
                prev = self._last_ptu
                vel = [0.0, 0.0] if prev is None or t <= prev[0] else \
                    [(pan - prev[1]) / (t - prev[0]), (tilt - prev[2]) / (t - prev[0])]
                self._last_ptu = (t, pan, tilt)
            self._put(kind, {"header": _header(t_arrival, ""), "name": ["pan", "tilt"],
                             "position": [pan, tilt], "velocity": vel, "effort": []}, t)
            if kind == "ptu":
                self._write_tf(t, pan, tilt)
        elif kind == "map":
            t, occ, pan = item
            if self._xyz is None:
                raise ValueError("the recorder was given no grid")
            mask = occ > self.threshold
            self._put("map", _points_msg(t_arrival, self._xyz[mask], occ[mask]), float(t))
        else:
            raise ValueError(f"unknown tap kind {kind!r}")

    def _write_tf(self, t: float, pan: float, tilt: float) -> None:
        g = self._geometry
        tfs = [_transform(t, FRAMES["PT"], FRAMES["E"], g.pt_from_e(pan, tilt)),
               _transform(t, FRAMES["PT"], FRAMES["map"],
                          Transform(head_rotation(pan, 0.0), np.zeros(3)))]
        self._put("tf", {"transforms": tfs}, t)

    def _write_static(self, t: float) -> None:
        g = self._geometry
        tfs = [_transform(t, FRAMES["base"], FRAMES["PT"], Transform(R_BASE_PT, np.zeros(3)))]
        for name, T in (("C1", g.e_from_c1()), ("C2", g.e_from_c2()), ("M1", g.e_from_m1()),
                        ("M2", g.e_from_m2()), ("I", g.e_from_i())):
            tfs.append(_transform(t, FRAMES["E"], FRAMES[name], T))
        self._put("tf_static", {"transforms": tfs}, t)

    # ------------------------------------------------------------------ the end
    def close(self, timeout: float = 30.0) -> BagCounts:
        """Write what is queued, finish the file (summary, index) and metadata.yaml."""
        if self._closed:
            return self.counts
        self._closed = True
        deadline = time.monotonic() + timeout
        for q in self._queues.values():   # the end marker after every queued item
            while True:
                try:
                    q.put(("__end__", 0.0, None), timeout=0.5)
                    break
                except queue.Full:
                    if time.monotonic() > deadline:
                        break
        for th in self._threads:
            th.join(max(0.0, deadline - time.monotonic()))
        if any(th.is_alive() for th in self._threads):
            # the backlog is counted as dropped and the file still finished properly
            log.warning("bag: the writers did not catch up in %g s; what is still queued is "
                        "dropped (counted)", timeout)
            self._abandon.set()
            for th in self._threads:
                th.join(10.0)
            if any(th.is_alive() for th in self._threads):
                log.warning("bag: a writer is stuck; the file is left as a recording cut "
                            "short")
                return self.counts
        c = self.counts
        self._writer.add_metadata(END_RECORD, {"json": json.dumps({
            "tapped": dict(c.tapped), "written": dict(c.written), "dropped": dict(c.dropped),
            "failed": dict(c.failed)})})
        self._writer.finish()
        self._file.close()
        self._write_metadata_yaml()
        return c

    def _write_metadata_yaml(self) -> None:
        """rosbag2's metadata.yaml (version 5), written at the start (so a recording cut
        short is a bag directory already) and again with the counts at the end."""
        t0 = self._t_first or 0
        dur = (self._t_last - t0) if self._t_last is not None else 0
        total = sum(self._topic_counts.values())
        lines = ["rosbag2_bagfile_information:", "  version: 5", "  storage_identifier: mcap",
                 "  duration:", f"    nanoseconds: {dur}", "  starting_time:",
                 f"    nanoseconds_since_epoch: {t0}", f"  message_count: {total}",
                 "  topics_with_message_count:"]
        # no QoS profiles: the MCAP channels carry none, and a reader matches the two
        for topic, ros in TOPICS.values():
            lines += ["    - topic_metadata:", f"        name: {topic}", f"        type: {ros}",
                      "        serialization_format: cdr",
                      "        offered_qos_profiles: \"\"",
                      f"      message_count: {self._topic_counts[topic]}"]
        lines += ["  compression_format: \"\"", "  compression_mode: \"\"",
                  "  relative_file_paths:", f"    - {BAG_FILE}", "  files:",
                  f"    - path: {BAG_FILE}", "      starting_time:",
                  f"        nanoseconds_since_epoch: {t0}", "      duration:",
                  f"        nanoseconds: {dur}", f"      message_count: {total}", ""]
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text("\n".join(lines))
        tmp.replace(self.path / "metadata.yaml")


def _device_facts(devices: dict) -> dict:
    """What a replay needs of each device: the PTU's limits, the rates."""
    out: dict[str, Any] = {}
    ptu = devices.get("ptu")
    if ptu is not None:
        out["ptu"] = {"limits": [list(map(float, a)) for a in ptu.limits],
                      "speed_limits": [list(map(float, a)) for a in ptu.speed_limits],
                      "clamp": bool(getattr(ptu, "clamp", True)), "port": str(ptu.port)}
    stereo = devices.get("stereo")
    if stereo is not None:
        out["stereo"] = {"fps": stereo.fps, "port": str(stereo.port)}
    audio = devices.get("audio")
    if audio is not None:
        out["audio"] = {"samplerate": float(audio.samplerate), "port": str(audio.port)}
    imu = devices.get("imu")
    if imu is not None:
        try:
            rate = float(imu.rate_hz)
        except Exception:     # a unit that cannot say: the replay counts the samples
            rate = None
        out["imu"] = {"rate_hz": rate, "port": str(imu.port)}
    return out


class TappedPanTilt:
    """The PTU as the loop sees it, with every measurement and command handed to ``tap``
    (``ptu``, ``ptu_command``: (t, pan, tilt)); everything else is the device's own."""

    def __init__(self, ptu, tap) -> None:
        self._ptu = ptu
        self._tap = tap

    def position(self) -> tuple[float, float]:
        pan, tilt = self._ptu.position()
        self._tap("ptu", (self._ptu.clock.now(), pan, tilt))
        return pan, tilt

    def move_to(self, pan: float, tilt: float, *args, **kw) -> tuple[float, float]:
        sent = self._ptu.move_to(pan, tilt, *args, **kw)
        self._tap("ptu_command", (self._ptu.clock.now(), sent[0], sent[1]))
        return sent

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ptu, name)



class _SetClock:
    """The time a converted journal's items arrive at: set by the converter."""

    rate = float("inf")

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def now(self) -> float:
        return self.t


def sweep_to_bag(journal: str | Path, path: str | Path, samplerate: float) -> BagCounts:
    """The binaural sweep's journal as a bag: per measurement, in the order measured, the
    PTU's pose (/impep/ptu) and the recording of both microphones (/impep/audio, as the
    journal keeps it: 16-bit PCM), logged at the measurement's clock time (``t_clock``).
    Measurements journaled without their recording (no ``--keep-raw``) give the pose only."""
    import sqlite3

    from impep.calibration.journal import decode_raw
    from impep.drivers.samples import AudioBlock

    db = sqlite3.connect(f"file:{Path(journal)}?mode=ro", uri=True)
    try:
        rows = db.execute("SELECT t_clock, pan, tilt, raw FROM measurements "
                          "ORDER BY t_clock, idx").fetchall()
    finally:
        db.close()
    clock = _SetClock(rows[0][0] if rows else 0.0)
    rec = BagRecorder(path, clock=clock, queue_size=64)
    for t, pan, tilt, raw in rows:
        clock.t = float(t)
        rec.tap("ptu", (t, pan, tilt), wait=True)
        if raw is not None:
            rec.tap("audio", AudioBlock(float(t), decode_raw(raw), float(samplerate)),
                    wait=True)
    return rec.close()
