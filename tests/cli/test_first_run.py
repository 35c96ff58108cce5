"""The first run: kernels built before anything starts (announced, once), the simulated world
held until the loop starts, one time base (seconds since the run's start) in every output."""

from __future__ import annotations

import json
import math
import threading
import time

import pytest

from impep.bvm.live import Runtime, open_rig
from impep.config import parse_rig
from impep.fakes.sim.world import SimClock

SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""


def test_a_held_clock_stands_until_released():
    c = SimClock(rate=1.0, held=True)
    assert c.held and c.now() == 0.0
    time.sleep(0.05)
    assert c.now() == 0.0                                  # no scripted time passes
    assert c.wait_until(0.01, wall_timeout=0.05) is False  # a follower's wait is bounded
    woke = []
    t = threading.Thread(target=lambda: woke.append(c.wait_until(0.02, wall_timeout=5.0)))
    t.start()
    time.sleep(0.05)
    assert not woke
    t_release = time.monotonic()
    c.release()
    t.join(2.0)
    assert woke == [True]
    assert time.monotonic() - t_release >= 0.015           # it waited 0.02 s of clock time
    assert not c.held and 0.0 < c.now() < 1.0
    c.release()                                            # a second release: nothing
    assert c.now() < 1.0


def test_a_fast_clock_is_never_held_by_open_rig():
    r = parse_rig(SMALL, "t.toml")
    opened = open_rig(r, fake=True, scenario="lab", rate=math.inf)
    try:
        assert not opened.world.clock.held
    finally:
        opened.close()


def test_real_time_world_starts_with_the_loop_and_outputs_share_its_time_base(tmp_path):
    """The world opened in real time stands while the set-up (and a slow warm-up) runs: the
    first scripted second is the loop's first second. Snapshot names, headers, pictures'
    titles, gaze times and object times are seconds since the run's start."""
    r = parse_rig(SMALL, "t.toml")
    opened = open_rig(r, fake=True, scenario="two_speakers", rate=1.0)
    try:
        clock = opened.world.clock
        assert clock.held
        rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio,
                     imu=opened.imu, stereo_rig=opened.stereo_rig, cue_table=opened.cue_table,
                     out=tmp_path, snapshot_every=1.0, scenario="two_speakers")
        warm = rt.warm_up
        during = []

        def slow_warm_up():       # a cold kernel load: scripted time must not pass meanwhile
            warm()
            time.sleep(1.0)
            during.append(clock.now())
        rt.warm_up = slow_warm_up
        s = rt.run(2.5)
    finally:
        opened.close()
    assert during == [0.0]                    # the world stood still until the loop began
    assert not clock.held
    assert opened.audio.stats.overruns == 0   # nothing captured before the loop read it
    assert 2.3 <= s.duration_s < 2.5 + 2.0                # (a loaded machine: a late step)
    names = sorted(p.name for p in tmp_path.glob("map_0*.npz"))
    assert names, list(tmp_path.iterdir())
    from impep.bvm.snapshot import load_snapshot
    for n in names:
        t_name = float(n[len("map_"):-len("s.npz")])
        head, _ = load_snapshot(tmp_path / n)
        assert 0.5 < t_name <= s.duration_s and head["t"] == pytest.approx(t_name, abs=0.01)
    head, _ = load_snapshot(tmp_path / "map_final.npz")
    assert head["t"] == pytest.approx(s.duration_s, abs=0.05)
    assert all(0.0 <= g[0] <= s.duration_s for g in s.gaze)
    d = json.loads((tmp_path / "summary.json").read_text())
    assert d["duration_s"] == s.duration_s and d["stopped"] == "duration reached"


# ---------------------------------------------------------------------------- kernel build


def test_the_build_stamp_says_what_is_missing(tmp_path, monkeypatch):
    import impep.kernels_build as kb

    monkeypatch.setattr(kb, "_stamp_path", lambda: tmp_path / kb.STAMP)
    fresh = {"m.a": True, "m.b": True}
    monkeypatch.setattr(kb, "_dispatchers", lambda: iter([(k, k) for k in fresh]))
    monkeypatch.setattr(kb, "_index_fresh", lambda d: fresh[d])
    assert kb.missing() is None                              # never built: all of them
    (tmp_path / kb.STAMP).write_text(json.dumps(dict(kb._identity(), kernels=["m.a", "m.b"])))
    assert kb.missing() == []
    fresh["m.b"] = False                                     # its source changed
    assert kb.missing() == ["m.b"]
    (tmp_path / kb.STAMP).write_text(json.dumps(dict(kb._identity(), numba="0.1",
                                                     kernels=["m.a"])))
    assert kb.missing() is None                              # another numba: all again
    (tmp_path / kb.STAMP).write_text("{garbage")
    assert kb.missing() is None


def test_ensure_built_announces_a_build_and_is_silent_when_built(monkeypatch):
    import impep.kernels_build as kb

    lines, built = [], []
    monkeypatch.setattr(kb, "build", lambda say, rig=None: (built.append(1), 3.0)[1])
    monkeypatch.setattr(kb, "missing", lambda: None)
    kb.ensure_built(lines.append, "impep-run")
    assert built and "building the compiled kernels before the run starts" in lines[0]
    assert "kernels built in 3 s" in lines[-1]
    lines.clear()
    built.clear()
    monkeypatch.setattr(kb, "missing", lambda: [])
    kb.ensure_built(lines.append, "impep-run")
    assert not built and not lines


def test_the_build_compiles_what_a_run_calls_and_stamps_it(tmp_path, monkeypatch):
    """(Warm caches in a test session: the build then loads rather than compiles.)"""
    import impep.kernels_build as kb

    monkeypatch.setattr(kb, "_stamp_path", lambda: tmp_path / kb.STAMP)
    lines: list[str] = []
    kb.build(lines.append, rig=parse_rig(SMALL, "t.toml"))
    stamp = json.loads((tmp_path / kb.STAMP).read_text())
    kernels = set(stamp["kernels"])
    # the map's, the sensor models', the depth pipeline's and the simulators' kernels
    for k in ("impep.bvm.filter_kernels.bof_step_inplace",
              "impep.bvm.explore_kernels.frontier_utility",
              "impep.bvm.vision_kernels.vision_accumulate",
              "impep.bvm.auditory_kernels.auditory_loglik",
              "impep.audition.cochlea.cascade", "impep.inertial.kernels.run_chunk",
              "impep.fakes.sim.raycast_kernels.cast_views"):
        assert k in kernels, sorted(kernels)
    assert kb.missing() == []
