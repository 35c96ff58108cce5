"""bag:// replay: the clock, each replayed device, and bags that cannot be replayed."""

import math
import threading

import numpy as np
import pytest

pytest.importorskip("mcap_ros2")

from impep.bvm.live.bag_recording import BAG_FILE, BagRecorder  # noqa: E402
from impep.drivers import DeviceError, DeviceTimeout, open_device  # noqa: E402
from impep.drivers.bag import BagError, BagRecording, ReplayClock, ReplaySession  # noqa: E402
from impep.drivers.samples import AudioBlock, ImuSample, StereoFrame  # noqa: E402

FS = 44100.0


def write_bag(path, seconds=1.0, block=2048, backwards=False, with_ptu=True,
              chunk_size=1 << 20):
    """A small recording: 15 fps pairs, 100 Hz IMU, audio blocks, 10 Hz PTU pose."""
    clock = ReplayClock(math.inf, 0.0)
    rec = BagRecorder(path, clock=clock, duration=seconds, chunk_size=chunk_size)
    rng = np.random.default_rng(7)
    events = []
    for k in range(int(seconds * 15) + 1):
        events.append((k / 15, "stereo", StereoFrame(k / 15, rng.integers(0, 255, (6, 8), np.uint8),
                                                     rng.integers(0, 255, (6, 8), np.uint8), k)))
    for k in range(int(seconds * 100) + 1):
        t = k / 100 if not (backwards and k == 50) else 0.2
        events.append((t, "imu", ImuSample(t + 1e-3, rng.normal(size=3), rng.normal(size=3),
                                           t_device=t)))
    n = 0
    while (n + block) / FS <= seconds:
        events.append(((n + block) / FS, "audio",
                       AudioBlock(n / FS, rng.normal(0, 0.1, (block, 2)).astype(np.float32), FS)))
        n += block
    if with_ptu:
        for k in range(int(seconds * 10) + 1):
            events.append((k / 10, "ptu", (k / 10, 0.01 * k, -0.005 * k)))
            events.append((k / 10, "ptu_command", (k / 10, 0.01 * k + 0.01, -0.005 * k)))
    for t, kind, item in sorted(events, key=lambda e: e[0]) if not backwards else events:
        clock.advance_to(t)
        rec.tap(kind, item)
    rec.close()
    return rec


@pytest.fixture
def bag(tmp_path):
    write_bag(tmp_path / "bag")
    return tmp_path / "bag"


def test_stereo_replays_every_pair_at_its_time(bag):
    session = ReplaySession(bag, rate=math.inf)
    cam = open_device("stereo", f"bag://{bag}", session=session)
    clock = session.clock
    rec = BagRecording(bag)
    frames = []
    done = threading.Event()

    def read():
        while not done.is_set():
            try:
                frames.append(cam.grab(0.5))
            except DeviceTimeout:
                continue
            except DeviceError:
                return

    th = threading.Thread(target=read)
    th.start()
    for k in range(1, 11):
        clock.advance_to(k * 0.1)           # returns once the reader has taken all up to k/10
        assert frames and frames[-1].t <= k * 0.1 + 1e-9
        assert max(f.t for f in frames) == pytest.approx(math.floor(k * 1.5 + 1e-9) / 15,
                                                         abs=1e-9)
    done.set()
    cam.close()
    th.join(2)
    assert len(frames) == len(rec.topics["/impep/left/image_raw"].times)
    assert frames[0].left.shape == (6, 8) and frames[0].left.dtype == np.uint8


def test_audio_reblocks_the_recorded_stream(bag):
    session = ReplaySession(bag, rate=math.inf)
    mic = open_device("audio", f"bag://{bag}", session=session)
    ref = list(session.recording.messages({"/impep/audio"}))
    whole = np.concatenate([np.frombuffer(m.data, "<f4").reshape(m.frames, 2)
                            for _, _, m in ref])
    session.clock.advance_to(10.0)       # no follower waits beyond: all is available
    got = [mic.read_block(1000, 0.5) for _ in range(len(whole) // 1000)]
    np.testing.assert_array_equal(np.concatenate([b.data for b in got]),
                                  whole[:len(got) * 1000])
    assert got[3].t == pytest.approx(3000 / FS, abs=1e-9)
    with pytest.raises(DeviceError, match="recording ended"):
        mic.read_block(len(whole), 0.1)
    with pytest.raises(DeviceError, match="cannot play"):
        mic.playrec(np.zeros(10))


def test_a_leading_audio_stream_is_read_ahead_and_the_clock_waits_only_for_its_past(bag):
    # as fast as possible the audio may be handed a step (0.1 s) ahead of the clock; the
    # clock's advance still waits until every block up to its new time has been worked on
    session = ReplaySession(bag, rate=math.inf, lead={"audio": 0.1})
    mic = open_device("audio", f"bag://{bag}", session=session)
    clock = session.clock
    assert clock.lead("audio") == 0.1 and clock.now() == 0.0
    a = mic.read_block(2048, 0.5)               # ends at 46 ms: within the lead
    b = mic.read_block(2048, 0.5)               # 93 ms
    assert (a.t, b.t) == (0.0, pytest.approx(2048 / FS)) and clock.now() == 0.0
    clock.catch_up_s = 0.3
    done = threading.Event()

    def advance(t):
        clock.advance_to(t)
        done.set()

    th = threading.Thread(target=advance, args=(0.1,))
    th.start()
    # the reader is busy with the block ending at 93 ms, before the new time: the clock waits
    assert not done.wait(0.1)
    c = mic.read_block(2048, 0.5)               # 139 ms, within 0.1 + 0.1 s: handed at once
    assert c.t == pytest.approx(2 * 2048 / FS)
    # now busy with a block past 0.1 s: everything up to it is done, the clock goes on
    assert done.wait(1.0)
    th.join()
    assert clock.now() == 0.1
    assert mic.read_block(2048, 0.5).t == pytest.approx(3 * 2048 / FS)     # ends at 186 ms
    with pytest.raises(DeviceTimeout):
        mic.read_block(2048, 0.2)               # ends at 232 ms: beyond the lead
    held = ReplaySession(bag, rate=math.inf)    # no lead: nothing ahead of the clock
    mic = open_device("audio", f"bag://{bag}", session=held)
    with pytest.raises(DeviceTimeout):
        mic.read_block(2048, 0.2)
    with pytest.raises(ValueError, match="lead must be >= 0"):
        held.clock.follower("x", lead=-1.0)


def test_ptu_follows_the_recording_and_counts_divergent_commands(bag):
    session = ReplaySession(bag, rate=math.inf)
    ptu = open_device("ptu", f"bag://{bag}", session=session)
    session.clock.advance_to(0.3)
    assert ptu.position() == (0.01 * 3, -0.005 * 3)          # exact at a measurement
    session.clock.advance_to(0.35)
    pan, tilt = ptu.position()
    assert pan == pytest.approx(0.035) and tilt == pytest.approx(-0.0175)
    session.clock.advance_to(0.4)
    ptu.move_to(0.05, -0.02, wait=True)                       # the recorded command
    ptu.move_to(0.5, 0.0, wait=True)                          # not the recording's
    assert ptu.position() == (0.04, -0.02)                    # the head went where it went
    assert ptu.info()["commands"] == 2 and ptu.info()["diverged_commands"] == 1


def test_imu_samples_keep_both_times(bag):
    session = ReplaySession(bag, rate=math.inf)
    imu = open_device("imu", f"bag://{bag}", session=session)
    session.clock.advance_to(0.05)
    s = [imu.read(0.5) for _ in range(6)]
    assert [x.t_device for x in s] == pytest.approx([k / 100 for k in range(6)], abs=1e-9)
    assert s[2].t == pytest.approx(0.021, abs=1e-9)
    assert imu.rate_hz == pytest.approx(100.0)


def test_a_loose_stream_does_not_hold_the_clock(bag, caplog):
    # as fast as possible the clock waits for every stream to take its items (and gives up
    # on one not read for catch_up_s, with a warning); a loose one (the live loop's IMU: its
    # estimate is only logged) lets it run on, and still gets every sample in order later
    held = ReplaySession(bag, rate=math.inf)
    imu = open_device("imu", f"bag://{bag}", session=held)
    imu.read(0.5)                               # it now waits for its next item
    held.clock.catch_up_s = 0.2
    with caplog.at_level("WARNING", logger="impep.drivers.bag"):
        held.clock.advance_to(0.5)              # nobody reads: the clock waits it out
    assert "the imu stream was not read" in caplog.text
    caplog.clear()
    loose = ReplaySession(bag, rate=math.inf, loose=("imu",))
    imu = open_device("imu", f"bag://{bag}", session=loose)
    imu.read(0.5)
    loose.clock.catch_up_s = 0.2
    with caplog.at_level("WARNING", logger="impep.drivers.bag"):
        loose.clock.advance_to(0.5)
    assert "not read" not in caplog.text
    s = [imu.read(0.5) for _ in range(50)]
    assert [x.t_device for x in s] == pytest.approx([k / 100 for k in range(1, 51)], abs=1e-9)


def test_replay_at_the_recordings_pace_takes_wall_time(bag):
    import time
    session = ReplaySession(bag, rate=4.0)
    imu = open_device("imu", f"bag://{bag}", session=session)
    t0 = time.monotonic()
    while imu.read(1.0).t_device < 0.4:
        pass
    assert time.monotonic() - t0 >= 0.4 / 4 * 0.8


# --------------------------------------------------------------------------------------------
# Bags that cannot be replayed


def test_missing_directory(tmp_path):
    with pytest.raises(BagError, match="no bag directory"):
        BagRecording(tmp_path / "nothing")


def test_not_a_bag(tmp_path):
    (tmp_path / "d").mkdir()
    with pytest.raises(BagError, match="no metadata.yaml"):
        BagRecording(tmp_path / "d")


def test_other_topics(tmp_path):
    from mcap_ros2.writer import Writer
    d = tmp_path / "other"
    write_bag(d)
    with open(d / BAG_FILE, "wb") as fh:
        w = Writer(fh, compression=__import__("mcap.writer").writer.CompressionType.NONE)
        s = w.register_msgdef("std_msgs/msg/String", "string data\n")
        w.write_message("/chatter", s, {"data": "hi"}, log_time=1)
        w.finish()
    with pytest.raises(BagError, match=r"no /impep/imu for the imu \(it holds /chatter\)"):
        open_device("imu", f"bag://{d}")


def test_truncated_file_is_read_up_to_its_last_chunk(tmp_path):
    d = tmp_path / "cut"
    write_bag(d, seconds=3.0, chunk_size=8192)
    whole = BagRecording(d)
    f = d / BAG_FILE
    data = f.read_bytes()
    f.write_bytes(data[:int(len(data) * 0.6)])
    cut = BagRecording(d)
    assert cut.truncated and "not closed" in cut.notes[0]
    n = sum(len(t.times) for t in cut.topics.values())
    assert 0 < n < sum(len(t.times) for t in whole.topics.values())
    f.write_bytes(data[:40])
    with pytest.raises(BagError, match="cut short before any message"):
        BagRecording(d)
    f.write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not a readable MCAP file"):
        BagRecording(d)


def test_backwards_time_stamps(tmp_path):
    write_bag(tmp_path / "back", backwards=True)
    with pytest.raises(BagError, match="time stamps go backwards on /impep/imu"):
        BagRecording(tmp_path / "back")


def test_a_replay_needs_every_device_from_one_bag(bag):
    from impep.config import RigConfig, with_devices
    from impep.drivers.bag import replay_options
    rig = with_devices(RigConfig(), ptu=f"bag://{bag}", imu=f"bag://{bag}",
                       audio=f"bag://{bag}", stereo="fake://")
    with pytest.raises(BagError, match="give every device"):
        replay_options(rig, math.inf)
    rig = with_devices(rig, stereo=f"bag://{bag}")
    opts = replay_options(rig, math.inf)
    assert len({id(o["session"]) for o in opts.values()}) == 1
