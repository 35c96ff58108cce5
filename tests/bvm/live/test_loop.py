"""The live loop on the simulated rig: outputs, clean stops, device failures, and the
acceptance runs (gaze, objects found; seeded, simulated time as fast as the machine allows)."""

import json
import math
import threading

import numpy as np
import pytest

from impep.bvm.live import Runtime
from impep.bvm.live import open_rig
from impep.config import parse_rig
from impep.drivers.errors import DeviceNotFound

# small images keep the renderer cheap; the loop and the models are the same code
SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""


def rig(extra: str = ""):
    return parse_rig(SMALL + extra, "test-rig.toml")


def run(scenario, duration, out=None, stop_after=None, **kw):
    r = rig()
    opened = open_rig(r, fake=True, scenario=scenario, rate=math.inf)
    rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=out,
                 scenario=scenario, **kw)
    timer = None
    if stop_after is not None:
        timer = threading.Timer(stop_after, rt.stop_event.set)
        timer.start()
    try:
        summary = rt.run(duration)
    finally:
        if timer:
            timer.cancel()
        opened.close()
    return rt, opened, summary


def test_outputs_and_summary(tmp_path):
    rt, opened, s = run("lab", 1.5, out=tmp_path, snapshot_every=1.0)
    assert s.steps == 15 and s.rate_hz == pytest.approx(10.0, rel=1e-6)
    assert s.jitter_ms < 1.0                      # simulated time: the steps are exact
    assert s.late_slots == 0 and s.late_starts == 0
    assert set(s.start_lateness_ms) == {"p50", "p95", "max"}
    d = json.loads((tmp_path / "summary.json").read_text())
    for key in ("steps", "rate_hz", "stage_ms", "gaze", "objects", "stopped"):
        assert key in d
    # stereo and the vision model run on the depth thread (rig.runtime.depth_thread)
    assert set(d["stage_ms"]) >= {"depth_thread", "stereo_wait", "vision_model", "filter",
                                  "exploration"}
    # the depth thread's parts add up to its whole: reading (rendering, here) the frame,
    # the depth map and the vision model
    parts = [d["stage_ms"][f"depth_thread.{p}"]["mean"] for p in ("read", "stereo", "vision_model")]
    assert min(parts) > 0.0
    assert sum(parts) == pytest.approx(d["stage_ms"]["depth_thread"]["mean"], rel=0.02, abs=0.05)
    assert (tmp_path / "map_final.npz").exists() and (tmp_path / "map_final.png").exists()
    assert any(p.name.startswith("map_0") for p in tmp_path.glob("*.png"))
    from impep.bvm.snapshot import load_snapshot
    head, occ = load_snapshot(tmp_path / "map_final.npz")
    assert occ.shape == rt.grid.shape and head["grid"]["n"] == rt.grid.n
    # the PTU was halted at the end, every device closed
    assert opened.ptu.closed and opened.stereo.closed and opened.audio.closed
    assert "H" in opened.ptu.fake.emulator.commands_seen


def test_outputs_pictures_match_their_snapshots_and_warm_up_leaves_the_map(tmp_path,
                                                                            caplog):
    r = rig()
    opened = open_rig(r, fake=True, scenario="lab", rate=math.inf)
    try:
        rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     out=tmp_path, scenario="lab", snapshot_every=0.5)
        before = rt.filter.state.copy()
        rt.warm_up()                   # kernels loaded on a throwaway filter
        np.testing.assert_array_equal(rt.filter.state, before)
        assert rt.filter.steps == 0
        rt.run(1.6)
    finally:
        opened.close()
    snaps = sorted(tmp_path.glob("map_0*.npz"))
    assert len(snaps) >= 2 and not rt._undrawn
    # every snapshot of the run got its picture, drawn when the run ended
    assert all(p.with_suffix(".png").stat().st_size > 0 for p in snaps)
    # a snapshot that cannot be read is reported and the others are still drawn
    for p in snaps:
        p.with_suffix(".png").unlink()
    snaps[0].write_bytes(b"not a snapshot")
    rt._undrawn = list(snaps)
    with caplog.at_level("WARNING", logger="impep"):
        rt.draw_pictures()
    assert "could not draw" in caplog.text and snaps[0].name in caplog.text
    assert not snaps[0].with_suffix(".png").exists()
    assert all(p.with_suffix(".png").stat().st_size > 0 for p in snaps[1:])


def test_stop_request_ends_cleanly(tmp_path):
    rt, opened, s = run("lab", 60.0, out=tmp_path, stop_after=3.0)
    assert s.stopped == "stopped on request" and not s.failed
    assert 0 < s.steps < 600
    assert (tmp_path / "summary.json").exists()


def test_a_failing_device_stops_the_loop_with_its_name(tmp_path, monkeypatch):
    from impep.fakes import cameras

    orig = cameras.FakeStereo._grab
    calls = {"n": 0}

    def grab(self, timeout):
        calls["n"] += 1
        if calls["n"] > 8:
            raise DeviceNotFound("the bus went away", device="stereo", port="fake://",
                                 hint="check the FireWire cable")
        return orig(self, timeout)

    monkeypatch.setattr(cameras.FakeStereo, "_grab", grab)
    rt, opened, s = run("lab", 30.0, out=tmp_path)
    assert s.failed and "stereo" in s.stopped and "FireWire" in s.stopped
    assert 3 <= s.steps <= 9
    assert json.loads((tmp_path / "summary.json").read_text())["failed"] is True


def test_the_audio_ceiling_mask_moves_with_the_map():
    from impep.bvm import Grid, OccupancyFilter
    from impep.bvm.live.loop import shift_like_map

    g = Grid(10, 1.0, 2.5, math.radians(1), math.radians(2))
    f = OccupancyFilter(g)
    l1 = np.zeros(g.shape, np.float32)
    l1[3, 100:110, 40:45] = 3.0
    f.step(l1, None)
    before = f.occupancy()
    si, sj = f.rotate_head(math.radians(5.2), math.radians(-4.1))
    assert (si, sj) == (-5, 2)
    moved = shift_like_map(before.copy(), si, sj, g.wraps_theta)
    assert np.array_equal(moved > 0.5, f.occupancy() > 0.5)


def test_untilt_puts_the_depth_map_in_the_pan_only_map_frame():
    from types import SimpleNamespace

    from impep.bvm.live.depth_worker import untilt
    from impep.geometry import cartesian_to_spherical, head_rotation, spherical_to_cartesian

    rng = np.random.default_rng(1)
    th = rng.uniform(-0.4, 0.4, (6, 8)).astype(np.float32)
    ph = rng.uniform(-0.3, 0.3, (6, 8)).astype(np.float32)
    d = SimpleNamespace(theta=th, phi=ph, rho=np.ones_like(th), sigma_rho=np.ones_like(th),
                        confidence=np.ones_like(th))
    tilt = math.radians(25.0)
    out = untilt(d, tilt)
    # the same line of sight in {PT}, seen from the head at (pan 0, tilt) or from the map's
    # frame at (pan 0, tilt 0)
    want = spherical_to_cartesian(1.0, th, ph) @ head_rotation(0.0, tilt).T
    _, t2, p2 = cartesian_to_spherical(want)
    assert np.allclose(out.theta, t2, atol=1e-5) and np.allclose(out.phi, p2, atol=1e-5)
    assert out.rho is d.rho
    straight = untilt(SimpleNamespace(theta=np.zeros(1, np.float32),
                                      phi=np.zeros(1, np.float32), rho=None, sigma_rho=None,
                                      confidence=None), tilt)
    assert straight.phi[0] == pytest.approx(tilt, abs=1e-6)


def test_the_depth_thread_builds_the_map_the_in_step_depth_builds():
    # runtime.depth_thread = false computes the step's own frame in the step; the thread
    # hands the evidence over one step late. The gaze then wanders differently (the
    # exploration sees a map one frame behind), but the same object is found
    from impep.bvm.live.objects import find_objects

    found, stages = [], []
    for extra in ("", "[runtime]\ndepth_thread = false\n"):
        r = rig(extra)
        opened = open_rig(r, fake=True, scenario="lab", rate=math.inf)
        rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=None, imu=None,
                     stereo_rig=opened.stereo_rig, cue_table=None, out=None, scenario="lab")
        try:
            s = rt.run(2.0)
        finally:
            opened.close()
        assert s.steps == 20 and not s.failed
        found.append(find_objects(rt.filter.occupancy(), rt.grid, 0.75, rt._pan, 0.0)[0])
        stages.append(set(s.stage_ms))
    assert "depth_thread" in stages[0] and "stereo" not in stages[0]
    assert "stereo" in stages[1] and "depth_thread" not in stages[1]
    a, b = found
    assert abs(a.azimuth_deg - b.azimuth_deg) < 3.0
    assert abs(math.log(a.distance_m / b.distance_m)) < 0.1
    assert 0.7 < a.cells / b.cells < 1.4


def test_as_fast_as_it_can_the_loop_and_depth_threads_split_the_cores(monkeypatch):
    import numba

    from impep.bvm.live import loop as rt_mod
    seen = []
    step = rt_mod.Runtime.step

    def spy(self, *a, **k):
        seen.append((numba.get_num_threads(), self.depth_worker.threads))
        return step(self, *a, **k)

    monkeypatch.setattr(rt_mod.Runtime, "step", spy)
    before = numba.get_num_threads()
    run("lab", 0.3)                      # simulated time as fast as it can: "auto" splits
    from impep.bvm.live.depth_worker import split_cores
    loop, depth = split_cores()
    assert seen and all(s == (loop, depth) for s in seen)
    assert numba.get_num_threads() == before       # the caller's count back after the run


def test_in_real_time_a_slow_depth_thread_does_not_hold_the_step_grid(monkeypatch):
    """Stereo much slower than the step period (400 ms a frame at 10 Hz): the steps keep
    their slots and go on without the frames the busy depth thread cannot take, whose
    evidence comes at a later step; blocking on it would give ~2.5 steps a second. (The
    bounds leave room for a loaded machine: the host's pauses cost a slot now and then.)"""
    import time as _time

    from impep import vision
    real = vision.cyclopean_depth

    def slow(*a, **k):
        _time.sleep(0.4)
        return real(*a, **k)

    r = rig()
    opened = open_rig(r, fake=True, scenario="lab", rate=1.0)
    try:
        rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     scenario="lab")
        monkeypatch.setattr(vision, "cyclopean_depth", slow)
        s = rt.run(3.0)
    finally:
        opened.close()
    assert s.steps >= 20, (s.steps, s.late_slots)           # of 30 (blocking: ~8)
    assert s.frames_left_out >= s.steps // 2
    assert s.filter_steps == s.steps - s.frames_left_out == rt.filter.steps
    assert len(rt._stage["depth_thread"]) >= 3              # the evidence still arrives
    assert not s.failed


def test_late_vision_evidence_is_turned_by_every_pan_since_its_frame(monkeypatch):
    """In real time a job handed over at step 1 and ready only at step 4 carries the map's
    frame of step 1: it enters turned by the θ cells of steps 2, 3 and 4 together, and the
    next job, handed over at step 4, by step 5's alone. Steps 2 and 3, without new visual
    evidence, only turn the map: no filter step (a bare prediction would blur every cell in
    view). (A scripted depth thread: the step's bookkeeping, not the thread, is tested.)"""
    from types import SimpleNamespace

    from impep.bvm.live.loop import shift_like_map

    r = rig()
    opened = open_rig(r, fake=True, scenario="lab", rate=1.0)
    try:
        rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=None, imu=None,
                     stereo_rig=opened.stereo_rig, cue_table=None, scenario="lab")
        assert not rt.fast
        rng = np.random.default_rng(3)
        shape = rt.grid.shape
        from impep.bvm.live.depth_worker import DepthJob
        jobs = [DepthJob(None, 0.0, 0.0, loglik=(rng.normal(size=shape).astype(np.float32),
                                                 np.zeros(shape, np.float32)), compute_ms=1.0)
                for _ in range(2)]
        script = iter([(None, True), (None, False), (None, False), (jobs[0], True),
                       (jobs[1], True)])
        rt.depth_worker = SimpleNamespace(offer=lambda *a, **k: next(script))
        shifts, got = [], []
        rotate = rt.filter.rotate_head

        def spy_rotate(dpan, dtilt=0.0):
            si, sj = rotate(dpan, dtilt)
            shifts.append(si)
            return si, sj
        monkeypatch.setattr(rt.filter, "rotate_head", spy_rotate)
        step = rt.filter.step
        monkeypatch.setattr(rt.filter, "step",
                            lambda l1, l0: (got.append(np.array(l1)), step(l1, l0)))
        rt._pan, rt._tilt, rt._occupancy = 0.0, 0.0, None      # as run() starts
        d = rt.grid.dtheta
        for k, pan in enumerate([0.0, 2 * d, 3 * d, 5 * d, 6 * d]):
            rt.step(0.1 * k, SimpleNamespace(), pan, 0.0)
    finally:
        opened.close()
    assert [abs(s) for s in shifts] == [0, 2, 1, 2, 1]    # the map turned at every step
    wraps = rt.grid.wraps_theta
    assert len(got) == 3 and rt.filter.steps == 3           # steps 1, 4, 5 only
    assert not got[0].any()                                 # step 1: nothing computed yet
    np.testing.assert_array_equal(got[1], shift_like_map(jobs[0].loglik[0],
                                                         sum(shifts[1:4]), 0, wraps))
    np.testing.assert_array_equal(got[2], shift_like_map(jobs[1].loglik[0], shifts[4], 0,
                                                         wraps))
    assert rt.summary.frames_left_out == 2
