"""Replay and record: a round trip, missing and broken files."""


import numpy as np
import pytest

from impep.config import CameraConfig
from impep.drivers import DeviceNotFound, DeviceTimeout, ProtocolError
from impep.drivers.stereo.replay import open_replay, record


def test_replay_round_trip_and_a_missing_file(tmp_path):
    from impep.fakes.cameras import open_fake_stereo
    from impep.fakes.sim.world import World
    small = CameraConfig(width=96, height=64, focal_px=100.0)
    fake = open_fake_stereo(world=World.from_scenario("lab"), config=small, fps=10.0)
    record(fake, tmp_path, 4)
    fake.close()
    cam = open_replay(f"replay://{tmp_path}")
    frames = [cam.grab() for _ in range(4)]
    assert [f.t for f in frames] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert frames[0].left.shape == (64, 96) and frames[0].left.dtype == np.uint8
    with pytest.raises(DeviceTimeout, match="no more"):
        cam.grab()
    (tmp_path / "right_000001.png").unlink()
    cam = open_replay(f"replay://{tmp_path}")
    assert [cam.grab().t for _ in range(3)] == pytest.approx([0.0, 0.2, 0.3])
    assert cam.stats.extra["unpaired_left"] == 1 and cam.stats.dropped == 1
    assert cam.info()["backend"] == "replay"


def test_replay_errors(tmp_path):
    with pytest.raises(DeviceNotFound, match="no recording directory"):
        open_replay(f"replay://{tmp_path / 'nope'}")
    with pytest.raises(DeviceNotFound, match="no left_NNNNNN.png"):
        open_replay(f"replay://{tmp_path}")
    import cv2
    cv2.imwrite(str(tmp_path / "left_000000.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "right_000000.png"), np.zeros((4, 4), np.uint8))
    (tmp_path / "timestamps.csv").write_text("index,t_left,t_right\n0,zero,0\n")
    with pytest.raises(ProtocolError, match="index,t_left,t_right"):
        open_replay(f"replay://{tmp_path}")
