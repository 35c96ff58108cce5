"""Acceptance of the live loop (issue 8) on the simulated rig, seeded, in simulated time.

- two_speakers (the seed's Fig. 16): within 20 s the head turns to each speaker, each speaker
  is found (cells above P(O=1) > 0.75 within 5° azimuth and one distance cell of its near
  surface), and nothing is found where nothing is;
- crossing: the motion estimate of the moving box points the way it moves.

Images are 320×240 (half the Guppy's) to keep CI short; the loop and the models are the same.
"""

import math

import numpy as np
import pytest

from impep.bvm.runtime import Runtime
from impep.bvm.session import open_rig
from impep.config import parse_rig

SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""
pytestmark = pytest.mark.slow


def run(scenario, duration, record=None):
    rig = parse_rig(SMALL, "acceptance.toml")
    opened = open_rig(rig, fake=True, scenario=scenario, rate=math.inf)
    rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=None,
                 scenario=scenario, record=record)
    try:
        summary = rt.run(duration)
    finally:
        opened.close()
    return rt, opened.world, summary


def truth(world, name):
    """(azimuth deg, elevation deg, near-surface distance m) of an object, from the head's
    egocentric origin at rest (the BVM's origin, 0.1 m above the tilt axis)."""
    o = world.scene.object(name)
    eye = world.head.geometry.tilt_axis_to_eyes
    p = o.position - eye
    d = float(np.linalg.norm(p))
    return (math.degrees(math.atan2(p[0], p[2])), math.degrees(math.asin(p[1] / d)),
            d - 0.5 * float(o.size[0]))


@pytest.fixture(scope="module")
def two_speakers():
    return run("two_speakers", 20.0)


def test_the_head_turns_to_each_speaker(two_speakers):
    rt, world, s = two_speakers
    for name in ("speaker_right", "speaker_left"):
        az, _, _ = truth(world, name)
        assert any(abs(g[1] - az) < 10.0 for g in s.gaze if g[0] <= 20.0), (name, s.gaze)


def test_each_speaker_is_found_and_nothing_else(two_speakers):
    rt, world, s = two_speakers
    b = rt.grid.base                          # one distance cell is a factor b
    speakers = {n: truth(world, n) for n in ("speaker_right", "speaker_left")}
    found = {n: [] for n in speakers}
    for o in s.objects:
        match = [n for n, (az, el, d) in speakers.items()
                 if abs(o["azimuth_deg"] - az) <= 5.0
                 and abs(math.log(o["distance_m"] / d)) <= math.log(b)]
        assert match, f"an object where nothing is: {o}"
        for n in match:
            found[n].append(o)
    for n, objs in found.items():
        assert objs, f"{n} at {speakers[n]} not among the objects found: {s.objects}"


class MotionProbe:
    """Hooked where a recording would be: after every step, the occupancy-weighted motion
    distribution of the cells believed occupied (the map forgets an object about a second
    after it leaves the view, so the motion is read while the box is seen)."""

    def __init__(self):
        self.left = self.right = 0.0
        self.cells = 0

    def log_step(self, t, frame, filt, target, pan, tilt):
        occ = filt.occupancy()
        sel = occ > 0.75
        if not sel.any():
            return
        motion = filt.motion_distribution(occupied=True)[sel]      # (cells, V)
        di = filt.motions[:, 1]
        w = occ[sel][:, None] * motion
        self.left += float(w[:, di > 0].sum())
        self.right += float(w[:, di < 0].sum())
        self.cells += int(sel.sum())


def test_crossing_object_motion_points_the_way_it_moves():
    probe = MotionProbe()
    run("crossing", 6.0, record=probe)
    assert probe.cells > 200, "the crossing box was not mapped"
    # the box moves to the left (θ grows): +θ motions must dominate over −θ ones
    assert probe.left > 1.5 * probe.right, (probe.left, probe.right)
