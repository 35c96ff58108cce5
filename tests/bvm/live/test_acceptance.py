"""Acceptance of the live loop (gaze, objects) on the simulated rig, seeded, in simulated time.

- two_speakers (the BVM paper's Fig. 16): within 20 s the head turns to each speaker, each speaker
  is found (cells above P(O=1) > 0.75 within 5° azimuth and one distance cell of its near
  surface, checked after every step), confident cells appear only where objects are, and the
  summary lists both speakers;
- crossing: the motion estimate of the moving box points the way it moves, and the summary
  reports the box once, with its speed within 30 % of the scenario's.

Images are 320×240 (half the Guppy's) to keep CI short; the loop and the models are the same.
"""

import math

import numpy as np
import pytest

from impep.bvm.live import Runtime
from impep.bvm.live import open_rig
from impep.config import parse_rig

SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""
pytestmark = pytest.mark.slow


def run(scenario, duration, record=None, rig_text=SMALL):
    rig = parse_rig(rig_text, "acceptance.toml")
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


class SceneProbe:
    """Hooked where a recording would be: after every step, where the map's confident cells
    (P(O=1) > 0.75) are, against the scene's truth.

    A cell is "where something is" when its centre, in the neck frame, lies inside an object
    grown by MARGIN (a cell of the paper's grid is 3–5 cm wide and 10–15 cm deep at 1.5 m).
    A speaker is found when confident cells lie within 5° of its azimuth and within one
    distance cell of its near surface (seen from the map's origin)."""

    MARGIN = 0.2

    def __init__(self, world, names):
        self.world = world
        self.names = names
        self.found = {n: None for n in names}
        self.confident = 0
        self.stray = 0
        self.stray_examples = []

    def inside(self, p):
        m = self.MARGIN
        ok = np.zeros(len(p), bool)
        for o in self.world.scene.objects:
            c, half = o.position, o.size / 2
            if o.shape == "cylinder":
                radial = np.hypot(p[:, 0] - c[0], p[:, 2] - c[2]) <= half[0] + m
                ok |= radial & (np.abs(p[:, 1] - c[1]) <= half[1] + m)
            elif o.shape in ("box", "sphere"):
                ok |= np.all(np.abs(p - c) <= half + m, axis=1)
        return ok

    def log_step(self, t, frame, filt, target, pan, tilt):
        g = filt.grid
        occ = filt.occupancy()
        sel = occ > 0.75
        if not sel.any():
            return
        pose = self.world.head.geometry.pt_from_e(pan, tilt)
        pts = pose.apply(g.to_cartesian()[sel])
        ok = self.inside(pts)
        self.confident += int(sel.sum())
        self.stray += int((~ok).sum())
        if (~ok).any() and len(self.stray_examples) < 5:
            self.stray_examples.append((t, pts[~ok][:3].round(2).tolist()))
        k, i, j = np.nonzero(sel)
        th_pt = np.degrees(np.arctan2(pts[:, 0], pts[:, 2]))
        eye = pose.t
        for n in self.names:
            o = self.world.scene.object(n)
            v = o.position - eye
            az = math.degrees(math.atan2(v[0], v[2]))
            near = float(np.linalg.norm(v)) - o.size[0] / 2
            kt = int(g.rho_index(near))
            hit = (np.abs((th_pt - az + 180) % 360 - 180) <= 5.0) & (np.abs(k - kt) <= 1)
            if hit.any() and self.found[n] is None:
                self.found[n] = round(t, 2)


@pytest.fixture(scope="module")
def two_speakers():
    probe = SceneProbe(None, ("speaker_right", "speaker_left"))
    rig = parse_rig(SMALL, "acceptance.toml")
    opened = open_rig(rig, fake=True, scenario="two_speakers", rate=math.inf)
    probe.world = opened.world
    rt = Runtime(rig, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=None,
                 scenario="two_speakers", record=probe)
    try:
        summary = rt.run(20.0)
    finally:
        opened.close()
    return rt, opened.world, summary, probe


def test_the_head_turns_to_each_speaker(two_speakers):
    rt, world, s, probe = two_speakers
    for name in ("speaker_right", "speaker_left"):
        az, _, _ = truth(world, name)
        assert any(abs(g[1] - az) < 10.0 for g in s.gaze if g[0] <= 20.0), (name, s.gaze)


def test_each_speaker_is_found_and_nothing_else(two_speakers):
    rt, world, s, probe = two_speakers
    for n, t in probe.found.items():
        assert t is not None and t <= 20.0, f"{n} never found in the map: {probe.found}"
    assert probe.confident > 1000
    # where nothing is, no confident cells: a few stray cells of stereo noise at most
    assert probe.stray <= 0.005 * probe.confident, (probe.stray, probe.confident,
                                                    probe.stray_examples)
    # and the summary lists each speaker among the objects found
    for n in ("speaker_right", "speaker_left"):
        az, _, _ = truth(world, n)
        assert any(abs(o["azimuth_deg"] - az) <= 5.0 for o in s.objects), (n, s.objects)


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


def test_crossing_object_is_reported_once_with_its_speed():
    from impep.fakes.sim.world import load_scenario

    # the rig's own 640 × 480 cameras, as impep-run: the gaze path follows the map, and at
    # 320 × 240 it leaves the box after 1.5 s, too short a look for a velocity
    _, _, s = run("crossing", 12.0, rig_text="")
    mover = next(o for o in load_scenario("crossing").objects if o.name == "mover")
    v_true = float(np.linalg.norm(mover.velocity))          # the scenario's 0.25 m/s
    assert len(s.objects) == 1, s.objects
    o = s.objects[0]
    assert o["speed_m_s"] is not None, o
    assert abs(o["speed_m_s"] - v_true) <= 0.3 * v_true, (o["speed_m_s"], v_true, o)
    assert o["velocity_m_s"][0] > 0, o                      # to the left (+x in {PT})
    assert [x["id"] for x in s.objects_now] in ([], [o["id"]]), s.objects_now
