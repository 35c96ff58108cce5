"""The live loop through devices going away and coming back: gaps recorded with their
times, the loop going on without the sensor (no vision, no audition, no inertial), held —
no gaze command — while the PTU is away, and stopped cleanly only when the PTU has been
away longer than ``runtime.ptu_outage_s``. Simulated time, as fast as the machine allows."""

from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from impep.bvm.live import Runtime, open_rig
from impep.bvm.live.readers import InertialState, PtuGone, PtuWatch
from impep.bvm.live.summary import Gaps
from impep.config import parse_rig
from impep.drivers.errors import DeviceGone, DeviceLost

# small images and a coarse map keep a long run cheap; the loop and the drivers are the same
COARSE = """
[cameras]
width = 160
height = 120
focal_px = 175.0
[devices]
retry_max_s = 0.05
[bvm]
n = 5
dtheta_deg = 4.0
dphi_deg = 6.0
"""

KINDS = ("ptu", "imu", "stereo", "audio")


# ------------------------------------------------------------------------------ the records


def test_gaps_open_close_list_and_status():
    g = Gaps()
    assert g.status() == "" and g.away() == []
    g.open("stereo", 12.0, "the cameras left the bus")
    g.open("stereo", 12.5, "again")                 # already away: one gap
    g.open("ptu", 13.0, "unplugged")
    assert g.away() == ["stereo", "ptu"]
    assert "no vision" in g.status() and "PTU away" in g.status()
    g.close("stereo", 14.0)
    assert g.away() == ["ptu"] and g.away_since("ptu") == 13.0
    out = g.as_list(t0=10.0, t_end=20.0)
    assert out[0] == {"device": "stereo", "start_s": 2.0, "end_s": 4.0, "duration_s": 2.0,
                      "back": True, "cause": "the cameras left the bus"}
    assert out[1]["end_s"] == 10.0 and out[1]["back"] is False   # still away at the end


class _Clock:
    def __init__(self):
        self.t = 0.0

    def now(self):
        return self.t


class _Ptu:
    """A PTU whose position query fails while ``away``."""

    def __init__(self):
        self.away = False
        self.gone = False

    def position(self):
        if self.gone:
            raise DeviceGone("given up", device="ptu", cause="unplugged")
        if self.away:
            raise DeviceLost("away", device="ptu", cause="unplugged")
        return 0.1, -0.05


def test_ptu_watch_holds_while_away_and_gives_up_after_the_outage_allowed():
    clock, ptu, gaps = _Clock(), _Ptu(), Gaps()
    w = PtuWatch(ptu, gaps, clock, outage_s=2.0)
    assert w.pose() == (0.1, -0.05) and not w.away
    ptu.away, clock.t = True, 5.0
    assert w.pose() is None and w.away and gaps.away() == ["ptu"]
    clock.t = 6.5
    assert w.pose() is None
    ptu.away, clock.t = False, 6.9
    assert w.pose() == (0.1, -0.05) and not w.away
    assert gaps.as_list(0.0, 10.0)[0]["start_s"] == 5.0
    assert gaps.as_list(0.0, 10.0)[0]["end_s"] == 6.9
    ptu.away, clock.t = True, 8.0
    assert w.pose() is None
    clock.t = 10.1
    with pytest.raises(PtuGone, match="away for 2.1 s, longer than runtime.ptu_outage_s = 2"):
        w.pose()
    ptu.gone = True
    w2 = PtuWatch(ptu, Gaps(), clock, outage_s=100.0)
    with pytest.raises(PtuGone, match="gone"):
        w2.pose()


def test_inertial_filter_restarts_after_a_gap():
    calls = []

    class Filt:
        def initialise(self, acc):
            calls.append("init")

        def update(self, gyr, acc, dt):
            calls.append(round(dt, 3))
            return "estimate"

    st = InertialState(Filt())
    S = type("S", (), {})

    def sample(t):
        s = S()
        s.t, s.t_device, s.acc, s.gyr = t, t, np.array([0, 0, 9.81]), np.zeros(3)
        return s
    for t in (0.0, 0.01, 0.02, 2.02, 2.03):
        st.put(sample(t))
    assert calls == ["init", 0.01, 0.01, "init", 0.01]


# ------------------------------------------------------------------------------ the loop


def _run(plan: dict, duration: float, extra: str = ""):
    """The simulated rig, as fast as possible, with outages (t_out, t_back) per device."""
    r = parse_rig(COARSE + extra, "gaps-rig.toml")
    before = set(threading.enumerate())
    opened = open_rig(r, fake=True, scenario="lab", rate=math.inf)
    opened.ptu.fake.link.plan_outages(plan.get("ptu", []))
    opened.imu.fake.link.plan_outages(plan.get("imu", []))
    opened.stereo.off_bus.extend(plan.get("stereo", []))
    opened.audio.stream_lost.extend(plan.get("audio", []))
    lines: list[str] = []
    links = {"ptu": opened.ptu.fake.link, "imu": opened.imu.fake.link}
    rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, scenario="lab",
                 status=lines.append)
    try:
        s = rt.run(duration)
    finally:
        opened.close()
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    # the serial links' own record: when each port actually vanished and returned (a link
    # thread starved on a loaded machine applies its plan late, in simulated time)
    # every time below is from the run's start (the summary's time base)
    t0 = s.t0 = rt._t0
    s.ports = {k: [(a - t0, math.inf if b is None else b - t0) for a, b in link.history]
               for k, link in links.items()}
    return rt, s, lines, left


def _from_start(plan: dict, t0: float) -> dict:
    return {k: [(a - t0, b - t0) for a, b in v] for k, v in plan.items()}


def _gaze_while_away(gaze: list, a: float, b: float) -> list:
    """The gaze commands sent while the PTU's port was away, [a, b) s. A step at the
    instant before the unplug may still send (a + 0.01), and so may one at the instant the
    port returned: the summary rounds its times to the ms, so ``b`` gets that much slack."""
    return [g for g in gaze if a + 0.01 <= g[0] < b - 0.001]


def _check_gaps(s, plan: dict, late_start: float = 1.5, back_within: float = 2.0) -> None:
    """Every planned outage is one gap of its device: it starts when the port vanished and
    ends within ``back_within`` s (simulated) of the port returning (for a serial device,
    when its link unplugged and replugged it)."""
    plan = dict(_from_start(plan, s.t0), **{k: v for k, v in s.ports.items() if k in plan})
    want = sorted((d, a, b) for d, ws in plan.items() for a, b in ws)
    got = sorted((g["device"], g["start_s"], g["end_s"], g["back"]) for g in s.gaps)
    assert len(got) == len(want), (got, want)
    for (dev, a, b), (gdev, start, end, back) in zip(want, got):
        assert gdev == dev and back, (dev, a, b, start, end)
        assert a - 0.05 <= start <= a + late_start, (dev, a, start)
        assert b - 0.05 <= end <= b + back_within, (dev, b, end)


def test_a_two_second_unplug_of_each_device_mid_run():
    plan = {"ptu": [(3.0, 5.0)], "imu": [(6.0, 8.0)], "stereo": [(9.0, 11.0)],
            "audio": [(12.0, 14.0)]}
    rt, s, lines, left = _run(plan, 16.0)
    assert s.stopped == "duration reached" and not s.failed
    _check_gaps(s, plan)
    # held while the PTU is away: no gaze command, no step; then it resumes
    (a, b), = s.ports["ptu"]
    assert not _gaze_while_away(s.gaze, a, b)
    assert [g for g in s.gaze if g[0] >= b]
    assert s.steps >= 0.8 * (16.0 * 10 - 20)
    # the status line says what the run is without
    text = "\n".join(lines)
    for words in ("PTU away", "no inertial", "no vision", "no audition"):
        assert words in text
    assert not left, f"threads left: {left}"


def test_ptu_away_longer_than_allowed_stops_the_run_cleanly():
    plan = {"ptu": [(2.0, 1e9)]}
    rt, s, lines, left = _run(plan, 30.0, "[runtime]\nptu_outage_s = 1.5\n")
    assert s.failed and "runtime.ptu_outage_s = 1.5" in s.stopped
    assert 3.0 <= s.duration_s < 10.0
    assert s.gaps[0]["device"] == "ptu" and not s.gaps[0]["back"]
    assert not [g for g in s.gaze if g[0] >= s.ports["ptu"][0][0] + 0.01]
    assert not left


def _random_plan(n: int, duration: float, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    plan: dict = {k: [] for k in KINDS}
    while sum(map(len, plan.values())) < n:
        dev = KINDS[int(rng.integers(len(KINDS)))]
        t0, d = float(rng.uniform(3.0, duration - 5.0)), float(rng.uniform(0.5, 3.0))
        if any(a - 1.0 < t0 + d and t0 < b + 1.0 for a, b in plan[dev]):
            continue                       # one outage of a device at a time
        plan[dev].append((round(t0, 2), round(t0 + d, 2)))
    return plan


@pytest.mark.slow
def test_twenty_random_unplugs_in_a_two_minute_run():
    plan = _random_plan(20, 120.0, seed=20)
    rt, s, lines, left = _run(plan, 120.0)
    assert s.stopped == "duration reached" and not s.failed
    _check_gaps(s, plan)
    for a, b in s.ports["ptu"]:
        assert not _gaze_while_away(s.gaze, a, b)
    assert not left, f"threads left: {left}"


def test_an_outage_shorter_than_a_read_is_a_gap_too():
    """A driver back within the reader's call never raises: its own outage is the gap."""
    import time as _time

    from impep.bvm.live.readers import Reader
    from impep.drivers.interfaces import Outage

    class Dev:
        outages: list = []

    dev, gaps, items = Dev(), Gaps(), []

    def fetch():
        _time.sleep(0.002)
        if len(items) == 3:
            dev.outages.append(Outage(since=0.0, t_lost=1.0, cause="unplugged", back=0.1,
                                      t_back=1.4))
        return len(items)

    r = Reader("imu", fetch, lambda x: (items.append(x), float(x))[1], gaps=gaps,
               clock=_Clock(), source=dev)
    r.start()
    while len(items) < 10:
        _time.sleep(0.005)
    r.stop()
    r.join(2)
    assert gaps.as_list(0.0, 5.0) == [{"device": "imu", "start_s": 1.0, "end_s": 1.4,
                                       "duration_s": 0.4, "back": True, "cause": "unplugged"}]
