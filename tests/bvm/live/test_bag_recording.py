"""impep-run --bag: the bag is a ROS 2 bag an independent reader (rosbags) decodes to the values
recorded; a fake run replayed from its bag gives the same map; bad bags exit 2; SIGKILL keeps
what was written."""

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")
rosbags = pytest.importorskip("rosbags")

from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # noqa: E402

from impep.bvm.live.bag_recording import (_MSG, BAG_FILE, FRAMES, TOPICS,  # noqa: E402
                                          BagRecorder, TappedPanTilt)
from impep.drivers.bag import BagRecording, ReplayClock  # noqa: E402
from impep.drivers.samples import AudioBlock, ImuSample, StereoFrame  # noqa: E402

HUMBLE = get_typestore(Stores.ROS2_HUMBLE)


def read_back(path):
    """{topic: [(log time ns, message)]} by rosbags."""
    out = {}
    with AnyReader([path], default_typestore=HUMBLE) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, r.deserialize(raw, conn.msgtype)))
        types = {c.topic: c.msgtype for c in r.connections}
    return out, types


@pytest.mark.parametrize("name", [n for n in _MSG if not n.startswith("impep_msgs")])
def test_message_definitions_are_ros2s(name):
    """Each standard type's embedded definition has ROS 2 Humble's fields."""
    full = name.replace("/", "/msg/")
    text = "\n".join(line.replace("/", "/msg/") if "/" in line.split(" ")[0] else line
                     for line in _MSG[name].splitlines())
    mine = get_types_from_msg(text, full)[full]
    consts, fields = HUMBLE.fielddefs[full]
    assert [f[0] for f in mine[1]] == [f[0] for f in fields]
    assert mine[1] == fields
    assert sorted(c[:2] for c in mine[0]) == sorted(c[:2] for c in consts)


def test_every_message_decodes_to_the_values_recorded(tmp_path):
    from impep.audition.binaural import BinauralCues
    from impep.bvm import Grid
    from impep.config import RigConfig
    from impep.inertial.particle import InertialEstimate
    from impep.vision import StereoRig

    rig = RigConfig()
    grid = Grid(4, 0.5, 2.0, math.radians(10), math.radians(10))
    srig = StereoRig.from_rectified(300.0, 0.3, 40.0, 30.0, 80, 60)
    clock = ReplayClock(math.inf, 0.0)
    rec = BagRecorder(tmp_path / "b", clock=clock, rig=rig, stereo_rig=srig, grid=grid,
                      threshold=0.6)
    rng = np.random.default_rng(3)
    want = {k: [] for k in ("stereo", "imu", "audio", "cues", "ptu", "cmd", "att", "map")}
    for k in range(5):
        t = 0.1 * k
        clock.advance_to(t + 0.002)                       # arrivals 2 ms after capture
        f = StereoFrame(t, rng.integers(0, 256, (60, 80), np.uint8),
                        rng.integers(0, 256, (60, 80, 3), np.uint8), k)
        s = ImuSample(t + 0.002, rng.normal(size=3), rng.normal(size=3),
                      quat=np.array([1.0, 0, 0, 0]) if k % 2 else None, t_device=t)
        a = AudioBlock(t, rng.uniform(-1, 1, (512, 2)).astype(np.float32), 44100.0)
        c = BinauralCues(t, 3e-4 * k, rng.normal(size=4), np.array([200., 400, 800, 1600]),
                         rng.random(4), np.ones(4, bool), bool(k % 2), -30.0 + k, 0.7)
        e = InertialEstimate(np.array([0.9, 0.1, 0.3, 0.3]) / np.linalg.norm([0.9, .1, .3, .3]),
                             np.eye(3), np.zeros(3), 0.0, np.zeros(3), 1.0)
        occ = rng.random(grid.shape).astype(np.float32)
        for kind, item in (("stereo", f), ("imu", s), ("audio", a), ("cues", [c]),
                           ("ptu", (t, 0.1 * k, -0.05 * k)), ("ptu_command", (t, 0.2, 0.1)),
                           ("attitude", (t, e)), ("map", (t, occ, 0.1 * k))):
            rec.tap(kind, item)
        want["stereo"].append(f), want["imu"].append(s), want["audio"].append(a)
        want["cues"].append(c), want["att"].append(e), want["map"].append(occ)
    counts = rec.close()
    assert not counts.dropped and not counts.failed
    got, types = read_back(tmp_path / "b")
    for kind, (topic, typ) in TOPICS.items():
        assert types[topic] == typ
    ns = [round(0.1 * k * 1e9) for k in range(5)]
    for k, f in enumerate(want["stereo"]):
        for side, img, fr in (("left", f.left, FRAMES["C1"]), ("right", f.right, FRAMES["C2"])):
            t, m = got[TOPICS[side][0]][k]
            assert t == ns[k] and m.header.frame_id == fr
            assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns[k] + 2_000_000
            ch = 1 if img.ndim == 2 else 3
            assert m.encoding == ("mono8" if ch == 1 else "bgr8") and m.step == 80 * ch
            np.testing.assert_array_equal(np.asarray(m.data).reshape(img.shape), img)
            _, info = got[TOPICS[f"{side}_info"][0]][k]
            assert info.k[0] == 300.0 and info.p[3] == (0.0 if side == "left" else -90.0)
    for k, s in enumerate(want["imu"]):
        t, m = got["/impep/imu"][k]
        assert t == ns[k]
        la, av = m.linear_acceleration, m.angular_velocity
        assert [la.x, la.y, la.z] == list(s.acc) and [av.x, av.y, av.z] == list(s.gyr)
        assert (m.orientation_covariance[0] == -1) == (s.quat is None)
    for k, a in enumerate(want["audio"]):
        t, m = got["/impep/audio"][k]
        assert t == ns[k] and m.sample_rate == 44100.0 and m.channels == 2
        np.testing.assert_array_equal(np.frombuffer(bytes(m.data), "<f4").reshape(-1, 2),
                                      a.data)
    for k, c in enumerate(want["cues"]):
        _, m = got["/impep/cues"][k]
        assert m.itd == c.tau and m.active == c.active and m.level_db == c.level_db
        np.testing.assert_array_equal(m.ild, c.ild)
        np.testing.assert_array_equal(m.coherence, c.coherence)
    for k in range(5):
        _, m = got["/impep/ptu"][k]
        assert list(m.name) == ["pan", "tilt"]
        assert list(m.position) == [0.1 * k, -0.05 * k]
        if k:
            assert m.velocity == pytest.approx([1.0, -0.5])
        _, q = got["/impep/imu/attitude"][k]
        e = want["att"][k]
        assert [q.quaternion.w, q.quaternion.x, q.quaternion.y, q.quaternion.z] == list(e.quat)
        _, pc = got["/impep/map/occupied"][k]
        occ = want["map"][k]
        mask = occ > 0.6
        data = np.frombuffer(bytes(pc.data), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                                     ("p", "<f4")])
        assert pc.width == mask.sum() and [f.name for f in pc.fields][3] == "p_occupied"
        np.testing.assert_array_equal(data["p"], occ[mask])
        np.testing.assert_allclose(np.stack([data["x"], data["y"], data["z"]], -1),
                                   grid.to_cartesian()[mask], rtol=1e-6)
        _, tf = got["/tf"][k]
        head = next(x for x in tf.transforms if x.child_frame_id == FRAMES["E"])
        T = rig.head_geometry().pt_from_e(0.1 * k, -0.05 * k)
        tr = head.transform.translation
        np.testing.assert_allclose([tr.x, tr.y, tr.z], T.t, atol=1e-12)
    assert len(got["/impep/ptu/command"]) == 5
    (_, static), = got["/tf_static"]
    assert {x.child_frame_id for x in static.transforms} >= {FRAMES[n] for n in
                                                             ("PT", "C1", "C2", "I")}


def test_a_full_queue_drops_and_counts_never_blocks(tmp_path):
    clock = ReplayClock(math.inf, 0.0)
    rec = BagRecorder(tmp_path / "q", clock=clock, queue_size=2)
    t0 = time.perf_counter()
    for k in range(2000):
        rec.tap("ptu", (k * 0.01, 0.0, 0.0))
    assert time.perf_counter() - t0 < 5.0
    c = rec.close()
    assert c.written["ptu"] + c.dropped["ptu"] == 2000


class _FrameRenderedOnRead(StereoFrame):
    """A frame whose pixels are made on first read, remembering which thread made them."""

    def __init__(self, t: float) -> None:
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "index", 0)
        object.__setattr__(self, "by", None)

    @property
    def pixels_ready(self) -> bool:
        return self.by is not None

    def _pixels(self) -> np.ndarray:
        if self.by is None:
            object.__setattr__(self, "by", threading.current_thread().name)
        return np.zeros((4, 6), np.uint8)

    left = property(_pixels)
    right = property(_pixels)


def test_the_frame_writer_leaves_a_frame_to_the_loop_then_renders_the_skipped_ones(tmp_path):
    # a frame the loop reads within PIXELS_WAIT_S is rendered by the loop, not by the
    # low-priority writer (which the depth thread would then wait for); one the loop skips is
    # rendered by the writer once that time has passed on the run's clock
    from impep.bvm.live.bag_recording import PIXELS_WAIT_S
    clock = ReplayClock(math.inf, 0.0)
    rec = BagRecorder(tmp_path / "f", clock=clock)
    taken, skipped = _FrameRenderedOnRead(0.0), _FrameRenderedOnRead(0.0)
    rec.tap("stereo", taken)
    rec.tap("stereo", skipped)
    time.sleep(0.3)                     # the writer has had time to render, had it not waited
    assert taken.by is None and skipped.by is None
    taken.left                          # the loop reads it
    clock.advance_to(2 * PIXELS_WAIT_S)
    c = rec.close()
    assert taken.by == "MainThread" and skipped.by == "bag-frames"
    assert c.written["stereo"] == 2


def test_the_ptu_reports_what_it_measured_and_was_sent():
    seen = []

    class Ptu:
        clock = ReplayClock(math.inf, 1.5)

        def position(self):
            return 0.25, -0.125

        def move_to(self, pan, tilt, wait=True):
            return pan, tilt

        limits = ((-1, 1), (-0.5, 0.5))

    p = TappedPanTilt(Ptu(), lambda kind, item: seen.append((kind, item)))
    assert p.position() == (0.25, -0.125) and p.move_to(0.5, 0.0, wait=False) == (0.5, 0.0)
    assert p.limits == ((-1, 1), (-0.5, 0.5))
    assert seen == [("ptu", (1.5, 0.25, -0.125)), ("ptu_command", (1.5, 0.5, 0.0))]


# --------------------------------------------------------------------------------------------
# The whole loop


def _run(argv, capsys):
    from impep.cli.run import main
    code = main(argv)
    return code, capsys.readouterr()


TIMING = {"wall_s", "stage_ms", "start_lateness_ms", "late_starts"}


def _loop(rig, opened, bag=None, duration=None, scenario=None):
    """Run the loop as impep-run does (with --bag when ``bag``); the runtime after it."""
    from impep.bvm.live import Runtime
    from impep.cli.run import _close_bag, _open_bag
    recorder, ptu = (None, opened.ptu) if bag is None else \
        _open_bag(str(bag), rig, opened, scenario, duration)
    try:
        rt = Runtime(rig, ptu=ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                     stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=None,
                     scenario=scenario, tap=None if recorder is None else recorder.tap)
        rt.run(duration)
    finally:
        if recorder is not None:
            _close_bag(recorder)
        opened.close()
    return rt


@pytest.mark.slow
def test_fake_run_recorded_then_replayed_as_fast_as_possible_gives_the_same_map(tmp_path):
    import math as _m

    from impep.bvm.live import open_rig
    from impep.config import RigConfig, load_rig
    bag = tmp_path / "bag"
    rig = RigConfig()
    opened = open_rig(rig, fake=True, rate=_m.inf)
    first = _loop(rig, opened, bag, duration=2.0, scenario=opened.world.scenario.name)
    rec = BagRecording(bag)
    assert not rec.truncated
    end = json.loads(next(iter(_metadata(bag, "impep.end"))))
    assert not end["dropped"] and not end["failed"]
    fps = rec.meta["devices"]["stereo"]["fps"]
    frames = len(rec.topics["/impep/left/image_raw"].times)
    assert frames >= 0.9 * 2.0 * fps
    assert end["written"]["imu"] == end["tapped"]["imu"] > 0
    assert end["written"]["audio"] == end["tapped"]["audio"] > 0
    got, _ = read_back(bag)                     # the independent reader sees all of it
    assert len(got["/impep/imu"]) == end["written"]["imu"]
    assert len(got["/impep/left/image_raw"]) == frames

    replay = load_rig(bag / "replay.toml")
    opened = open_rig(replay, fake=False, rate=_m.inf)
    scenario, duration = opened.stereo.recorded_run()
    assert duration == 2.0
    again = _loop(replay, opened, duration=duration, scenario=scenario)
    # the float32 map and the whole filter state, bit for bit
    a, b = first.filter.occupancy(), again.filter.occupancy()
    assert a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(first.filter.marginals()[0], again.filter.marginals()[0])
    s1, s2 = first.summary.__dict__, again.summary.__dict__
    assert {k: v for k, v in s1.items() if k not in TIMING} == \
        {k: v for k, v in s2.items() if k not in TIMING}
    assert s1["steps"] == 20 and s1["gaze"]
    assert again.ptu.info()["diverged_commands"] == 0


@pytest.mark.slow
def test_a_recording_with_frames_missing_replays_to_its_end_as_fast_as_possible(tmp_path):
    """Every other pair never reached the bag (a loaded host drops what it cannot write):
    the replay's steps whose slot has no recorded frame go on without vision, as with the
    cameras away, instead of waiting for a frame that the clock, standing still, would
    never bring."""
    import math as _m

    from impep.bvm.live import Runtime, open_rig
    from impep.cli.run import _close_bag, _open_bag
    from impep.config import RigConfig, load_rig
    bag, rig = tmp_path / "bag", RigConfig()
    opened = open_rig(rig, fake=True, rate=_m.inf)
    recorder, ptu = _open_bag(str(bag), rig, opened, opened.world.scenario.name, 2.0)

    def tap(kind, item):
        if not (kind == "stereo" and item.index % 2):
            recorder.tap(kind, item)
    try:
        Runtime(rig, ptu=ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                tap=tap).run(2.0)
    finally:
        _close_bag(recorder)
        opened.close()
    replay = load_rig(bag / "replay.toml")
    opened = open_rig(replay, fake=False, rate=_m.inf)
    again = _loop(replay, opened, duration=2.0)
    s = again.summary
    assert s.stopped == "duration reached" and not s.failed, s.stopped
    assert s.steps == s.filter_steps == 20      # a slot without a frame: no vision in it


@pytest.mark.slow
def test_impep_run_records_and_replays(tmp_path, capsys):
    bag, out1, out2 = tmp_path / "bag", tmp_path / "rec", tmp_path / "play"
    code, cap = _run(["--fake", "--speed", "max", "--duration", "1", "--out", str(out1),
                      "--bag", str(bag)], capsys)
    assert code == 0 and "replay.toml" in cap.err, cap.err
    code, cap = _run(["--config", str(bag / "replay.toml"), "--speed", "max", "--out",
                      str(out2)], capsys)
    assert code == 0, cap.err
    a, b = np.load(out1 / "map_final.npz"), np.load(out2 / "map_final.npz")
    np.testing.assert_array_equal(a["occupancy"], b["occupancy"])
    code, cap = _run(["--config", str(bag / "replay.toml"), "--speed", "max", "--duration",
                      "3"], capsys)
    assert code == 0 and "the recording ended at t = 1.000 s" in cap.out, cap.err


def _metadata(bag, name):
    from mcap.reader import make_reader
    with open(bag / BAG_FILE, "rb") as fh:
        for m in make_reader(fh).iter_metadata():
            if m.name == name:
                yield m.metadata["json"]


# --------------------------------------------------------------------------------------------
# Bad input


def _replay_rig(tmp_path, url):
    p = tmp_path / "rig.toml"
    p.write_text("[devices]\n" + "".join(f'{k} = "{url}"\n' for k in
                                          ("ptu", "imu", "audio", "stereo")))
    return p


def _bad(tmp_path, capsys, url):
    code, cap = _run(["--config", str(_replay_rig(tmp_path, url)), "--speed", "max"], capsys)
    lines = cap.err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and "Traceback" not in cap.err, cap.err
    return lines[0]


def test_bad_bags_exit_2_with_one_line(tmp_path, capsys):
    import importlib.util
    spec = importlib.util.spec_from_file_location(
        "bag_fixture", os.path.join(os.path.dirname(__file__), "..", "..", "drivers",
                                    "test_bag.py"))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    write_bag = mod.write_bag
    assert "no bag directory" in _bad(tmp_path, capsys, f"bag://{tmp_path}/missing")
    d = tmp_path / "other"
    write_bag(d)
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer
    with open(d / BAG_FILE, "wb") as fh:
        w = Writer(fh, compression=CompressionType.NONE)
        s = w.register_msgdef("std_msgs/msg/String", "string data\n")
        w.write_message("/chatter", s, {"data": "hi"}, log_time=1)
        w.finish()
    assert "(it holds /chatter)" in _bad(tmp_path, capsys, f"bag://{d}")
    write_bag(tmp_path / "back", backwards=True)
    assert "go backwards on /impep/imu" in _bad(tmp_path, capsys, f"bag://{tmp_path}/back")
    d = tmp_path / "cut"
    write_bag(d)
    (d / BAG_FILE).write_bytes((d / BAG_FILE).read_bytes()[:30])
    assert "cut short" in _bad(tmp_path, capsys, f"bag://{d}")


@pytest.mark.slow
def test_sigkill_keeps_the_bag_up_to_its_last_complete_chunk(tmp_path):
    bag = tmp_path / "killed"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "impep.cli.run", "--fake", "--duration",
                             "120", "--bag", str(bag)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=env)
    try:
        deadline = time.monotonic() + 240
        f = bag / BAG_FILE
        while time.monotonic() < deadline and proc.poll() is None:
            if f.exists() and f.stat().st_size > 8 << 20:      # a few chunks of frames
                break
            time.sleep(0.5)
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    rec = BagRecording(bag)                    # no footer, no summary: read as far as whole
    assert rec.truncated and "not closed" in rec.notes[0]
    n_img = len(rec.topics["/impep/left/image_raw"].times)
    assert n_img >= 10 and len(rec.topics["/impep/imu"].times) > 0
    decoded = sum(1 for _ in rec.messages({"/impep/left/image_raw", "/impep/imu"}))
    assert decoded == n_img + len(rec.topics["/impep/imu"].times)
    assert (bag / "metadata.yaml").is_file() and (bag / "replay.toml").is_file()


@pytest.mark.slow
def test_binaural_sweep_records_each_measurements_pose_and_audio(tmp_path, capsys):
    import sqlite3

    from impep.calibration.journal import decode_raw
    from impep.cli.calibrate import main
    bag = tmp_path / "sweep"
    code = main(["binaural", "--fake", "--plan", "quick", "--out", str(tmp_path / "cal"),
                 "--bag", str(bag)])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    got, _ = read_back(bag)
    db = sqlite3.connect(tmp_path / "cal" / "journal.sqlite")
    rows = db.execute("SELECT t_clock, pan, tilt, raw FROM measurements ORDER BY t_clock, idx"
                      ).fetchall()
    assert len(rows) == 2 * 4 * 2 * 3
    assert [list(m.position) for _, m in got["/impep/ptu"]] == [[r[1], r[2]] for r in rows]
    assert len(got["/impep/audio"]) == len(rows)
    t, m = got["/impep/audio"][5]
    assert t == round(rows[5][0] * 1e9)
    np.testing.assert_array_equal(np.frombuffer(bytes(m.data), "<f4").reshape(-1, 2),
                                  decode_raw(rows[5][3]))


@pytest.mark.slow
def test_ctrl_c_closes_the_bag(tmp_path):
    bag = tmp_path / "stopped"
    proc = subprocess.Popen([sys.executable, "-m", "impep.cli.run", "--fake", "--duration",
                             "120", "--bag", str(bag)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240
        f = bag / BAG_FILE
        while time.monotonic() < deadline and proc.poll() is None:
            if f.exists() and f.stat().st_size > 4 << 20:
                break
            time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert proc.returncode == 0, err.decode()[-2000:]
    assert b"stopped on request" in out
    rec = BagRecording(bag)
    assert not rec.truncated and not rec.notes
    yaml = (bag / "metadata.yaml").read_text()
    n = len(rec.topics["/impep/imu"].times)
    assert n > 0 and f"message_count: {n}" in yaml
